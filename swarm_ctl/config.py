"""Typed, validated configuration: one schema, defaults = the paper's Table 1.

Units are in the key names (``_m``, ``_m_s``, ``_deg``, ``_hz``); degrees appear only here and in
display — :meth:`ControlConfig` users convert with the ``*_rad`` properties.  Errors raised by
:func:`load_yaml` / :func:`validate` are :class:`~swarm_ctl.errors.ConfigError` naming the dotted field.

Sections (edit with small targeted changes; every section is frozen and forbids unknown keys):

* ``camera``     pinhole intrinsics (Table 1)
* ``control``    IBVS gain λ, desired range d_q, Δt, task mode, secondary tasks
* ``swarm``      predator–prey gain k, spacing d_U, neighbour range γ, minimum separation
* ``limits``     speed / rate limits applied by saturation
* ``estimator``  UKF noise and gating parameters
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from swarm_ctl.errors import ConfigError
from swarm_ctl.geometry.camera import PinholeCamera


class _Section(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class CameraConfig(_Section):
    """Pinhole intrinsics (defaults: the paper's Table 1, 80° horizontal FOV) and how it is mounted.

    ``mount``: ``fixed`` = a levelled camera at ``pitch_deg`` (earth frame, < 0 looks down), yaw =
    the vehicle heading; ``gimbal`` = PX4's gimbal manager (GIMBAL_MANAGER_SET_PITCHYAW out, the
    *measured* GIMBAL_DEVICE_ATTITUDE_STATUS in); ``auto`` = gimbal if the vehicle announces one
    within ``mount_detect_s``, else fixed. The pure simulation takes ``auto`` as a gimbal.
    """

    width_px: int = Field(640, gt=0)
    height_px: int = Field(480, gt=0)
    cu_px: float = 320.5
    cv_px: float = 240.5
    fx_px: float = Field(381.36, gt=0)
    fy_px: float = Field(381.36, gt=0)
    mount: Literal["auto", "fixed", "gimbal"] = Field("auto", description="camera mount, see the class doc")
    pitch_deg: float = Field(
        -30.0, ge=-90.0, le=0.0,
        description="pitch of a fixed camera (earth frame, < 0 looks down); −30° = the paper's 50 m / 100 m")
    mount_detect_s: float = Field(
        3.0, gt=0, le=60, description="auto: wait this long (vehicle s) for GIMBAL_* messages")
    gimbal_pitch_integrate: bool = Field(
        False, description="gimbal: the pitch target integrates the commanded rate from the previous target "
        "(re-anchored to the measured pitch when they differ by more than 3°) instead of stepping from the "
        "measured pitch, which a 10 Hz attitude status makes up to 0.1 s stale (a delayed position loop)")
    gimbal_yaw_lock: bool = Field(
        False, description="gimbal: command the camera's yaw in the earth frame (the integrated yaw rate of "
        "the law, GIMBAL_MANAGER_SET_ATTITUDE yaw lock), so the gimbal holds the heading the vehicle's "
        "own yaw wobbles about; off = yaw 0 relative to the vehicle (the camera turns with it)")

    @property
    def pitch_rad(self) -> float:
        return math.radians(self.pitch_deg)

    def model(self) -> PinholeCamera:
        return PinholeCamera(self.width_px, self.height_px, self.cu_px, self.cv_px, self.fx_px, self.fy_px)


class ControlConfig(_Section):
    """IBVS law ``q̇ = −λ (L_e J)⁺ e + q̇_ff`` (+ secondary tasks) sampled every ``dt_s``."""

    lambda_gain: float = Field(1.0, gt=0, description="λ, 1/s")
    desired_distance_m: float = Field(100.0, gt=0, description="d_q")
    dt_s: float = Field(0.1, gt=0, le=1.0, description="Δt")
    mode: Literal["nullspace", "paper"] = Field(
        "nullspace",
        description="'paper': plain sum V_c = −λL⁺e + V_q + u_s; 'nullspace': secondary tasks projected")
    altitude_m: float = Field(50.0, gt=0, description="altitude held by the secondary task (m above home)")
    altitude_gain: float = Field(0.5, ge=0, description="1/s, secondary altitude-hold task")
    gimbal_yaw: bool = Field(
        False, description="the gimbal also actuates yaw (else yaw comes from the vehicle)")
    acquire_gain: float = Field(2.0, gt=0, description="1/s, look-at P gain while the target is not in view")
    acquire_approach: bool = Field(
        True, description="fly towards the d_q ring while the target is not in view (paper config: off)")
    lambda_zero: float | None = Field(
        None, gt=0,
        description="adaptive gain λ(0) (ViSP vpAdaptiveGain; λ(∞) = lambda_gain); None = constant λ")
    lambda_slope: float = Field(10.0, gt=0, description="adaptive gain slope λ'(0) (1/s per unit error)")
    centring_gain: float | None = Field(
        None, gt=0, le=20,
        description="λ₁, 1/s: gain of the centring rows (x1, x2) only; None = lambda_gain. The camera rates "
        "that centre have no lag, the depth/range row (lambda_gain) goes through the velocity loop")
    gimbal_centring_gain: float | None = Field(
        None, gt=0, le=20,
        description="λ₁ with a gimbal camera, 1/s; wins over centring_gain there (missions: 3; null = "
        "centring_gain for every mount): the gimbal's pitch (and with "
        "camera.gimbal_yaw_lock its yaw) centres without the vehicle's yaw-loop lag; a fixed camera "
        "centres through that loop (PX4: ≈ 0.3 s), where λ₁ = 3 rings (docs/RESULTS.md)")
    gimbal_lambda_gain: float | None = Field(
        None, gt=0, le=20, description="λ of the depth row with a gimbal camera, 1/s; wins over lambda_gain "
        "there (missions: 2; null = lambda_gain for every mount)")
    altitude_decoupled: bool = Field(
        False, description="the altitude-hold task's vertical speed is clipped to the vertical limits "
        "and kept whole when the depth level is scaled down (β₂ then scales only its horizontal/rate "
        "part); off: a saturated climb scales the whole depth level, starving the range correction")
    depth_brake_accel_m_s2: float | None = Field(
        None, gt=0, le=50, description="a_d: the range correction's speed ≤ sqrt(2 a_d |range − d_q|) "
        "+ a_max Δt, the speed from which a_d stops at d_q; None = limits.max_accel_xy_m_s2 / 2 (the other "
        "half is left to the feed-forward — but a spread accelerating at the same time shares it too)")
    depth_reference: Literal["slant", "ring"] = Field(
        "slant", description="the range the depth row regulates to: slant = d_q at the current height; "
        "ring = the slant range that puts the vehicle on the final ring, sqrt(ρ*² + Δh²) with "
        "ρ* = sqrt(d_q² − (h* − h_q)²) (= d_q at the held altitude h*), so a vehicle that reaches its "
        "range while still climbing is not carried past the ring by the climb. With an altitude-hold "
        "row only (gimbal); a fixed camera's height follows from its range")
    depth_budget: Literal["spread_reserve", "shared", "depth_first"] = Field(
        "spread_reserve", description="how the depth correction (braking-shaped) and the bearing spread "
        "share the horizontal speed limit: spread_reserve = the depth level leaves the spread "
        "sqrt(v_max² − v_sp²) first; shared = both scaled by one common fraction, then depth, then "
        "spread fill the rest; depth_first = the depth correction first, the spread fills what is left. "
        "With an altitude-hold row only (gimbal); a fixed camera keeps spread_reserve")
    velocity_error_gain: float = Field(
        0.0, ge=0, le=5, description="k_v: horizontal setpoint v + k_v (v − v_measured), against a lagging "
        "velocity loop (PX4); the camera rates then also compensate v_measured − v (agent only)")
    rate_compensation: Literal["command", "measured"] = Field(
        "command", description="the translation whose image motion the camera rates cancel, beyond the "
        "one the law solved for: 'command' = the saturated setpoint; 'measured' = the vehicle's measured "
        "velocity (agent only), for an autopilot that flies metres per second behind its setpoint (PX4 "
        "against drag): the command's line-of-sight rotation is then not the one the camera sees "
        "(velocity_error_gain > 0 implies 'measured')")
    setpoint_smoothing_s: float = Field(
        0.0, ge=0, le=5, description="τ, s: first-order low-pass of the horizontal velocity setpoint while "
        "tracking (0 = off; against PX4's tilt-to-heading coupling, swarm_ctl.control.saturation)")
    yaw_setpoint: Literal["rate", "angle"] = Field(
        "rate", description="what the agent sends for yaw (agent only): 'rate' = yaw rate (type_mask "
        "0x05C7); 'angle' = the integrated rate as the yaw angle plus the rate as feed-forward "
        "(0x01C7), so the autopilot's attitude loop holds the commanded heading (swarm_ctl.control.yaw)")
    yaw_setpoint_max_lead_deg: float = Field(
        10.0, gt=0, le=90, description="'angle': the yaw setpoint stays within this of the measured heading")


class SwarmConfig(_Section):
    """Predator–prey term ``u_i = Σ_j k((r_i − r_j)/‖r_ij‖² − (r_i − r_j)/d_U²)`` over ‖r_ij‖ < γ,
    plus the bearing-spread task (swarm_ctl.control.swarm.spread_velocity)::

        u_spread,i = clip(ρ_i k_φ c_i, ±v_spread) t̂_i      (optionally ≤ sqrt(a_b ρ_i |c_i|) in size)

    (c_i the bearing from UAV i to its slot among N evenly spaced slots fitted by least squares to
    the bearings seen from the target; ρ_i the horizontal range; t̂_i the tangent of increasing
    bearing).  ``spread_gain = 0`` is the paper's formation (``swarm_ctl.sim.paper_core_config``).
    """

    k_gain: float = Field(10.0, ge=0, description="k")
    spacing_m: float = Field(200.0, gt=0, description="d_U")
    range_m: float = Field(1000.0, gt=0, description="γ, neighbour range")
    min_separation_m: float = Field(15.0, ge=0, description="hard repulsion inside this distance")
    horizontal_only: bool = Field(True, description="apply the swarm term in the horizontal plane only")
    spread_gain: float = Field(
        1.0, ge=0, description="k_φ, 1/s: even-bearing spread about the target (0 = off, the paper)")
    spread_max_speed_m_s: float = Field(
        10.0, gt=0, description="v_spread, bound on the spread's tangential speed")
    spread_brake_accel_m_s2: float | None = Field(
        None, gt=0, le=50,
        description="a_b: the spread's speed is also at most sqrt(a_b·ρ|c|) (brakes to rest at its slot at "
        "a_b/2 instead of overshooting it); None = no braking shape")

    @model_validator(mode="after")
    def _check(self) -> SwarmConfig:
        if self.min_separation_m >= self.spacing_m:
            raise ValueError("min_separation_m must be smaller than spacing_m")
        return self


class LimitsConfig(_Section):
    """Saturation limits (direction-preserving). PX4 defaults where PX4 has one."""

    max_speed_xy_m_s: float = Field(12.0, gt=0, description="MPC_XY_VEL_MAX")
    max_speed_up_m_s: float = Field(3.0, gt=0, description="MPC_Z_VEL_MAX_UP")
    max_speed_down_m_s: float = Field(1.5, gt=0, description="MPC_Z_VEL_MAX_DN")
    max_accel_xy_m_s2: float = Field(
        5.0, gt=0, description="MPC_ACC_HOR_MAX (PX4 default 5 m/s²; MPC_ACC_HOR, the auto-mode value, is 3)")
    max_yaw_rate_deg_s: float = Field(60.0, gt=0, description="MPC_YAWRAUTO_MAX")
    max_gimbal_rate_deg_s: float = Field(90.0, gt=0)
    gimbal_pitch_min_deg: float = Field(-90.0, ge=-180, le=0)
    gimbal_pitch_max_deg: float = Field(30.0, ge=0, le=180)

    @property
    def max_yaw_rate_rad_s(self) -> float:
        return math.radians(self.max_yaw_rate_deg_s)

    @property
    def max_gimbal_rate_rad_s(self) -> float:
        return math.radians(self.max_gimbal_rate_deg_s)


class EstimatorConfig(_Section):
    """Target UKF (NED) motion model, noise and gating parameters."""

    motion_model: Literal["cv", "ca"] = Field(
        "cv", description="'cv' = constant velocity [p, v] driven by white acceleration (accel_noise_m_s2); "
        "'ca' = constant acceleration [p, v, a] driven by white jerk (jerk_noise_m_s3), which follows a "
        "smoothly curving target without the CV model's lag and passes less detection noise into the "
        "velocity (swarm_ctl.estimation.motion)")
    pixel_noise_px: float = Field(2.0, gt=0, description="1-σ detection noise")
    accel_noise_m_s2: float = Field(
        3.0, gt=0, description="'cv': white-acceleration process noise density (also propagates the "
        "[p, v] estimates neighbours share)")
    jerk_noise_m_s3: float = Field(
        0.2, gt=0, description="'ca': white-jerk process noise density; 0.2 suits a car (on a "
        "figure-eight or a circle at 7–8 m/s less velocity error than 0.5 with half its jitter, 10 % more "
        "in a sudden turn-in; docs/EST.md)")
    init_accel_sigma_m_s2: float = Field(
        2.0, gt=0, description="'ca': 1-σ of the acceleration at initialisation")
    gate_chi2: float = Field(13.8, gt=0, description="Mahalanobis² gate (13.8 = 99.9% for 2 dof)")
    stale_after_s: float = Field(0.5, gt=0, description="detections older than this are rejected")
    ground_prior: bool = Field(True, description="target on the ground plane (down = ground_down_m)")
    ground_down_m: float = 0.0
    ground_sigma_m: float = Field(0.5, gt=0)
    detection_height_m: float = Field(
        0.0, ge=0, le=50,
        description="height of the detected point (box centre) above the target's ground point")
    init_pos_sigma_m: float = Field(20.0, gt=0)
    init_vel_sigma_m_s: float = Field(5.0, gt=0)


class CoreConfig(_Section):
    """The pure core's configuration (every section defaults to the paper)."""

    camera: CameraConfig = CameraConfig()
    control: ControlConfig = ControlConfig()
    swarm: SwarmConfig = SwarmConfig()
    limits: LimitsConfig = LimitsConfig()
    estimator: EstimatorConfig = EstimatorConfig()


def _field_path(loc: tuple[Any, ...]) -> str:
    return ".".join(str(p) for p in loc) or "<root>"


def validate(model: type[BaseModel], data: Any, source: str = "") -> BaseModel:
    """Validate ``data`` against ``model``; the first error becomes a ConfigError naming its field."""
    try:
        return model.model_validate(data if data is not None else {})
    except ValidationError as exc:
        err = exc.errors()[0]
        where = f"{source}: " if source else ""
        raise ConfigError(where + _field_path(tuple(err["loc"])), err["msg"]) from None


def load_yaml(path: str | Path, model: type[BaseModel] = CoreConfig) -> BaseModel:
    """Read a YAML file and validate it against ``model`` (errors name file and field)."""
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except FileNotFoundError:
        raise ConfigError(str(p), "file not found") from None
    except yaml.YAMLError as exc:
        raise ConfigError(str(p), f"not valid YAML: {exc}") from None
    if data is not None and not isinstance(data, dict):
        raise ConfigError(str(p), "top level must be a mapping")
    return validate(model, data, source=str(p))


# --- mission (agent) configuration: owned by the agent helper -------------------------------------

#: Endpoint URL schemes understood by the link layer (MAVSDK style).
ENDPOINT_SCHEMES = ("udpin", "udpout", "udp", "tcpin", "tcpout", "tcp", "serial")


class VehicleEndpointConfig(_Section):
    """One vehicle: MAVLink endpoint URL (``udpin://0.0.0.0:14540``) and its autopilot system id."""

    url: str = Field(description="MAVSDK-style endpoint, e.g. udpin://0.0.0.0:14540")
    system_id: int = Field(ge=1, le=255, description="MAVLink system id of the autopilot")
    name: str | None = Field(None, description="label in logs and status (default vehicle<sysid>)")

    @model_validator(mode="after")
    def _check_url(self) -> VehicleEndpointConfig:
        scheme, sep, rest = self.url.partition("://")
        if not sep or scheme not in ENDPOINT_SCHEMES or not rest:
            raise ValueError(f"url must look like <scheme>://<address> with scheme in {ENDPOINT_SCHEMES}, "
                             f"got {self.url!r}")
        if scheme != "serial":
            host, colon, port = rest.rpartition(":")
            if not colon or not port.isdigit() or not 0 < int(port) < 65536:
                raise ValueError(f"url must end with :<port 1..65535>, got {self.url!r}")
        return self

    @property
    def label(self) -> str:
        return self.name or f"vehicle{self.system_id}"


def sitl_vehicles(count: int, base_port: int = 14540, host: str = "127.0.0.1") -> list[VehicleEndpointConfig]:
    """PX4-SITL multi-vehicle layout: instance i listens on ``udpin://host:base_port+i``, system id i+1."""
    if count < 1 or count > 254:
        raise ConfigError("vehicles", f"count must be in 1..254, got {count}")
    return [VehicleEndpointConfig(url=f"udpin://{host}:{base_port + i}", system_id=i + 1)
            for i in range(count)]


FailsafeAction = Literal["land", "rtl", "hold"]


class FailsafeConfig(_Section):
    """Failsafe timeouts and actions (each event logs one line; see swarm_ctl.agent.safety)."""

    link_lost_s: float = Field(1.5, gt=0, description="no vehicle telemetry this long = link lost")
    link_lost_abort_s: float = Field(30.0, gt=0, description="link lost longer than this ends the mission")
    target_lost_s: float = Field(3.0, gt=0, description="no detection (own or shared) for this long")
    target_lost_action: Literal["hold", "orbit"] = Field(
        "orbit", description="hold / orbit the last *confirmed* target position at d_q")
    orbit_speed_m_s: float = Field(3.0, gt=0, description="tangential speed while orbiting the last estimate")
    target_coast_s: float = Field(
        1.0, gt=0, description="the estimate is predicted through a detection gap this long, then frozen at "
                               "the last confirmed position (velocity 0, position covariance grown)")
    target_lost_end_s: float | None = Field(
        120.0, gt=0,
        description="no confirmed detection this long -> end_action (null: hold/orbit until stopped)")
    neighbour_lost_s: float = Field(3.0, gt=0, description="a neighbour silent this long is dropped")
    neighbour_lost_action: Literal["continue", "hold"] = Field(
        "continue", description="continue (the swarm term re-spaces the others) or hold")
    low_battery_pct: float = Field(20.0, ge=0, le=100, description="battery remaining below this -> action")
    low_battery_action: FailsafeAction = Field("rtl", description="action on low battery")

    @model_validator(mode="after")
    def _check(self) -> FailsafeConfig:
        if self.target_coast_s > self.target_lost_s:
            raise ValueError("target_coast_s must not exceed target_lost_s (never chase an unconfirmed "
                             "estimate longer than the target-lost timeout)")
        if self.target_lost_end_s is not None and self.target_lost_end_s <= self.target_lost_s:
            raise ValueError("target_lost_end_s must be greater than target_lost_s")
        return self


class GeofenceConfig(_Section):
    """Cylinder about home: horizontal radius and an altitude band (m above home)."""

    radius_m: float = Field(1500.0, gt=0)
    min_altitude_m: float = Field(5.0, ge=0)
    max_altitude_m: float = Field(150.0, gt=0)
    margin_m: float = Field(10.0, ge=0, description="outward velocity is removed inside this margin")
    return_speed_m_s: float = Field(2.0, gt=0, description="speed back inside once outside the fence")

    @model_validator(mode="after")
    def _check(self) -> GeofenceConfig:
        if self.min_altitude_m >= self.max_altitude_m:
            raise ValueError("min_altitude_m must be smaller than max_altitude_m")
        return self


class BusSigningConfig(_Section):
    """MAVLink 2 signing of every swarm-bus message with the mission's secret key.

    The key itself never goes into the mission file: name a key file (``swarm-ctl keygen PATH``
    writes one, owner-only) or an environment variable holding 64 hex digits. Without either the
    bus is unsigned (anyone who can reach the group/port can steer the swarm; logged at start).
    """

    key_file: str | None = Field(None, description="path of the key file (64 hex digits, mode 0600)")
    key_env: str | None = Field(None, pattern=r"^[A-Za-z_][A-Za-z0-9_]*$",
                                description="name of an environment variable holding the key")
    replay_window_s: float = Field(
        5.0, gt=0, le=3600,
        description="frames whose signing timestamp is further than this from our clock are rejected")

    @model_validator(mode="before")
    @classmethod
    def _no_inline_key(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for k in ("key", "secret", "secret_key", "key_hex"):
                if k in data:
                    raise ValueError(f"'{k}': the key never goes in the mission file; name a key_file "
                                     "or a key_env variable instead")
        return data

    @model_validator(mode="after")
    def _one_source(self) -> BusSigningConfig:
        if self.key_file is not None and self.key_env is not None:
            raise ValueError("give key_file or key_env, not both")
        return self

    @property
    def enabled(self) -> bool:
        return self.key_file is not None or self.key_env is not None


class SwarmBusConfig(_Section):
    """Neighbour bus: MAVLink over UDP multicast (default, loopback) or broadcast."""

    mode: Literal["multicast", "broadcast"] = "multicast"
    group: str = Field("239.255.145.1", description="multicast group (mode multicast)")
    port: int = Field(14660, gt=0, lt=65536)
    interface: str = Field("127.0.0.1", description="local interface address (loopback by default)")
    broadcast_address: str = Field("127.255.255.255", description="destination in mode broadcast")
    ttl: int = Field(1, ge=0, le=255)
    rate_hz: float = Field(10.0, gt=0, le=100)
    share_detections: bool = Field(
        True, description="share each own detection as a ray (CAMERA_TRACKING_GEO_STATUS) and update the "
        "own estimate with the neighbours' rays: the cameras see the target from different sides")
    stale_after_s: float | None = Field(None, gt=0, description="default: failsafe.neighbour_lost_s")
    component_id: int = Field(191, ge=1, le=255, description="source component of bus messages")
    signing: BusSigningConfig = BusSigningConfig()


class DetectionConfig(_Section):
    """Where detections come from."""

    source: Literal["tracking_status", "image", "none"] = "tracking_status"
    camera_component_id: int = Field(100, ge=1, le=255, description="MAV_COMP_ID_CAMERA")
    frame_url: str | None = Field(None, description="frame stream of the renderer")
    detector: str = Field("colour", description="'colour' or 'module:Class' implementing ImageDetector")
    hsv_low: tuple[int, int, int] = Field((170, 120, 100), description="OpenCV HSV; low hue > high wraps")
    hsv_high: tuple[int, int, int] = (10, 255, 255)
    min_area_px: int = Field(4, ge=1)


class DeadlinesConfig(_Section):
    """Per-phase deadlines of the lifecycle (seconds of vehicle time)."""

    connect_s: float = Field(10.0, gt=0)
    position_s: float = Field(20.0, gt=0)
    arm_s: float = Field(15.0, gt=0)
    takeoff_s: float = Field(90.0, gt=0)
    offboard_s: float = Field(15.0, gt=0)
    stop_s: float = Field(180.0, gt=0, description="end action until landed/disarmed (or holding)")
    offboard_prestream_s: float = Field(1.2, gt=0, description="setpoints streamed before asking OFFBOARD")


#: Where a mission's defaults differ from the pure core's (the paper's), per section and field.  They
#: apply to every field a mission file leaves out, also inside a section it gives in part (a mission
#: with ``estimator: {accel_noise_m_s2: 1}`` keeps detection_height_m 0.75).
MISSION_SECTION_DEFAULTS: dict[str, dict[str, Any]] = {
    # a mission's detector reports a box centre: a car's (1.5 m high) is ≈ 0.75 m above its ground point
    "estimator": {"detection_height_m": 0.75,
                  # a car follows curves, smoothly: the CA model follows them without the CV model's lag and
                  # feeds forward a velocity with ≈ 3× less detection noise (issue 10, docs/EST.md)
                  "motion_model": "ca"},
    # issue 10, measured on the follow benchmark (emulator and real PX4 SITL, docs/RESULTS.md): a
    # vehicle flies real limits and lags — the pure core keeps the paper's law
    "control": {"altitude_decoupled": True, "depth_budget": "shared", "depth_reference": "ring",
                "gimbal_centring_gain": 3.0, "gimbal_lambda_gain": 2.0,
                # PX4 flies ≈ 2 m/s behind its setpoint against drag: the camera turns with what it flies
                "rate_compensation": "measured"},
    "camera": {"gimbal_pitch_integrate": True, "gimbal_yaw_lock": True},
    "swarm": {"spread_brake_accel_m_s2": 2.5},
}


class MissionConfig(CoreConfig):
    """A mission: the core config (gains etc., paper defaults) plus vehicles, lifecycle and safety.

    Sections default as in the core except for :data:`MISSION_SECTION_DEFAULTS`."""

    vehicles: list[VehicleEndpointConfig] = Field(min_length=1)
    estimator: EstimatorConfig = EstimatorConfig(**MISSION_SECTION_DEFAULTS["estimator"])
    control: ControlConfig = ControlConfig(**MISSION_SECTION_DEFAULTS["control"])
    camera: CameraConfig = CameraConfig(**MISSION_SECTION_DEFAULTS["camera"])
    swarm: SwarmConfig = SwarmConfig(**MISSION_SECTION_DEFAULTS["swarm"])
    altitude_m: float | None = Field(None, gt=0, description="default control.altitude_m")
    end_action: FailsafeAction = "land"
    failsafe: FailsafeConfig = FailsafeConfig()
    geofence: GeofenceConfig = GeofenceConfig()
    bus: SwarmBusConfig = SwarmBusConfig()
    detection: DetectionConfig = DetectionConfig()
    deadlines: DeadlinesConfig = DeadlinesConfig()
    log_dir: str = Field("runs/mission", description="per-step JSON lines go to <log_dir>/<vehicle>.jsonl")
    runtime_dir: str | None = Field(None, description="control socket + PID file (default $XDG_RUNTIME_DIR)")
    link: Literal["pymavlink", "mavsdk"] = "pymavlink"
    link_signing: Literal["off", "required"] = Field(
        "off", description="sign the vehicle links (SETUP_SIGNING with a key derived from the mission key) "
                           "and refuse a vehicle that does not sign; needs bus.signing")
    accept_airborne: bool = Field(True, description="an already-flying vehicle skips arm/take-off")
    takeoff_prestream: bool = Field(
        True, description="stream setpoints (run the control loop) from the take-off command on, so that "
        "OFFBOARD is requested as soon as takeoff_handover_m is reached instead of streaming "
        "deadlines.offboard_prestream_s after it (PX4 ignores setpoints outside OFFBOARD)")
    takeoff_mode: Literal["offboard", "navigator"] = Field(
        "offboard", description="offboard: arm, switch to OFFBOARD on the ground and climb on the agent's "
        "own setpoints, straight up at limits.max_speed_up_m_s to takeoff_handover_m, then the law flies "
        "out to the ring while climbing; navigator: PX4's take-off (NAV_TAKEOFF at MPC_TKO_SPEED) to "
        "takeoff_handover_m, then OFFBOARD (if OFFBOARD is refused PX4 finishes the climb and holds). "
        "Measured on PX4 SITL: offboard reaches 50 m ≈ 5 s sooner (docs/AGENT.md)")
    takeoff_handover_m: float = Field(
        6.0, gt=0, description="height above home where the take-off's straight climb ends and the law "
        "takes over (takeoff_mode: navigator — OFFBOARD takes over from PX4's take-off here); the climb "
        "to altitude_m continues (up to limits.max_speed_up_m_s) while flying out to the ring. >= the "
        "mission altitude: climb all the way first")
    telemetry_rate_hz: float = Field(50.0, gt=0, description="requested LOCAL_POSITION_NED / ATTITUDE rate")

    @model_validator(mode="before")
    @classmethod
    def _mission_section_defaults(cls, data: Any) -> Any:
        # a section given in part keeps the mission's defaults for the fields it leaves out
        if isinstance(data, dict):
            for section, defaults in MISSION_SECTION_DEFAULTS.items():
                given = data.get(section)
                if isinstance(given, dict):
                    data = {**data, section: {**defaults, **given}}
        return data

    @field_validator("vehicles")
    @classmethod
    def _unique_vehicles(cls, vehicles: list[VehicleEndpointConfig]) -> list[VehicleEndpointConfig]:
        ids = [v.system_id for v in vehicles]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"duplicate system_id {dup}")
        urls = [v.url for v in vehicles]
        dup_u = sorted({u for u in urls if urls.count(u) > 1})
        if dup_u:
            raise ValueError(f"duplicate url {dup_u}")
        return vehicles

    @model_validator(mode="after")
    def _check_mission(self) -> MissionConfig:
        if self.link_signing == "required":
            if not self.bus.signing.enabled:
                raise ValueError("link_signing: required needs the mission key (bus.signing.key_file or "
                                 "bus.signing.key_env)")
            if self.link != "pymavlink":
                raise ValueError("link_signing: required is supported by the pymavlink link only")
        alt = self.mission_altitude_m
        if self.takeoff_handover_m < min(alt, self.geofence.min_altitude_m):
            raise ValueError(f"takeoff_handover_m: {self.takeoff_handover_m} is below the geofence's "
                             f"min_altitude_m {self.geofence.min_altitude_m}")
        if not self.geofence.min_altitude_m <= alt <= self.geofence.max_altitude_m:
            raise ValueError(f"altitude_m: {alt} outside geofence band "
                             f"[{self.geofence.min_altitude_m}, {self.geofence.max_altitude_m}]")
        return self

    @property
    def mission_altitude_m(self) -> float:
        return self.altitude_m if self.altitude_m is not None else self.control.altitude_m

    @property
    def bus_stale_after_s(self) -> float:
        stale = self.bus.stale_after_s
        return stale if stale is not None else self.failsafe.neighbour_lost_s

    def core(self) -> CoreConfig:
        """The pure core's part (control altitude follows the mission altitude)."""
        control = self.control.model_copy(update={"altitude_m": self.mission_altitude_m})
        return CoreConfig(camera=self.camera, control=control, swarm=self.swarm, limits=self.limits,
                          estimator=self.estimator)

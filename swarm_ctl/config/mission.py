"""A mission's configuration (the agent's): vehicles, failsafes, geofence, swarm bus, detection,
deadlines, and :class:`MissionConfig` = the core's sections (with :data:`MISSION_SECTION_DEFAULTS`)
plus those.
"""

from __future__ import annotations

import ipaddress
from typing import Any, Literal

from pydantic import Field, ValidationInfo, field_validator, model_validator

from swarm_ctl.config.base import Section
from swarm_ctl.config.core import (
    CameraConfig,
    ControlConfig,
    CoreConfig,
    EstimatorConfig,
    LimitsConfig,
    SwarmConfig,
)
from swarm_ctl.errors import ConfigError, LinkError
from swarm_ctl.wire.url import parse_url

#: Endpoint URL schemes understood by the link layer (MAVSDK style).
ENDPOINT_SCHEMES = ("udpin", "udpout", "udp", "tcpin", "tcpout", "tcp", "serial")  # swarm_ctl.wire.url


class VehicleEndpointConfig(Section):
    """One vehicle: MAVLink endpoint URL (``udpin://0.0.0.0:14540``) and its autopilot system id."""

    url: str = Field(description="MAVSDK-style endpoint, e.g. udpin://0.0.0.0:14540; "
                     "udpout://HOST:PORT?bind=P sends from local port P (a restarted agent is the peer "
                     "PX4 already answers)")
    system_id: int = Field(ge=1, le=255, description="MAVLink system id of the autopilot")
    name: str | None = Field(None, description="label in logs and status (default vehicle<sysid>)")
    video_url: str | None = Field(
        None, description="this vehicle's camera as a standard video stream (udp:// MPEG-TS, rtsp://, an "
        "SDP file, a file, /dev/videoN) for detection.source: image; else the frame transport")
    link_budget_bytes_s: float | None = Field(
        None, gt=0, description="bytes/s the link carries from the vehicle (a 57600-baud radio: 5760): the "
        "agent asks for stream rates that fit it and says when they cannot; None = no limit")

    @field_validator("url")
    @classmethod
    def _check_url(cls, url: str) -> str:
        """Any endpoint a transport opens (:mod:`swarm_ctl.wire.url`: udpin, udpout, tcpin, tcpout,
        serial), with a concrete port: a mission must say where each vehicle is."""
        try:
            u = parse_url(url)
        except LinkError as exc:
            raise ValueError(str(exc)) from None
        if getattr(u, "port", 1) == 0:
            raise ValueError(f"{url!r}: a vehicle's port must be 1..65535, not 0")
        return url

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


class FailsafeConfig(Section):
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
    ground_lost_s: float | None = Field(
        None, gt=0, description="once a ground station was heard on the bus (its HEARTBEAT or a command), "
        "silence this long -> ground_lost_action; null (default): keep flying the mission without a ground")
    ground_lost_action: FailsafeAction | None = Field(
        None, description="action when the ground is lost (null: the mission's end_action)")

    @model_validator(mode="after")
    def _check(self) -> FailsafeConfig:
        if self.target_coast_s > self.target_lost_s:
            raise ValueError("target_coast_s must not exceed target_lost_s (never chase an unconfirmed "
                             "estimate longer than the target-lost timeout)")
        if self.target_lost_end_s is not None and self.target_lost_end_s <= self.target_lost_s:
            raise ValueError("target_lost_end_s must be greater than target_lost_s")
        return self


class GeofenceConfig(Section):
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


class BusSigningConfig(Section):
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


class SwarmBusConfig(Section):
    """Neighbour bus: MAVLink over UDP multicast (default, loopback) or broadcast."""

    mode: Literal["multicast", "broadcast"] = "multicast"
    group: str = Field("239.255.145.1", description="multicast group (mode multicast)")
    port: int = Field(14660, gt=0, lt=65536)
    interface: str = Field("127.0.0.1", description="local interface address (loopback by default)")
    broadcast_address: str = Field("127.255.255.255", description="destination in mode broadcast")
    ttl: int = Field(1, ge=0, le=255)
    rate_hz: float = Field(10.0, gt=0, le=100, description="own position (GLOBAL_POSITION_INT) per second")
    target_rate_hz: float | None = Field(
        None, gt=0, le=100, description="target estimate (FOLLOW_TARGET) at most this often; default: with "
        "every position")
    ray_rate_hz: float | None = Field(
        None, gt=0, le=100, description="own detection rays (CAMERA_TRACKING_GEO_STATUS) at most this often; "
        "default: every fresh detection, which also sends a position (up to 2 × rate_hz publications)")
    share_detections: bool = Field(
        True, description="share each own detection as a ray (CAMERA_TRACKING_GEO_STATUS) and update the "
        "own estimate with the neighbours' rays: the cameras see the target from different sides")
    stale_after_s: float | None = Field(None, gt=0, description="default: failsafe.neighbour_lost_s")
    component_id: int = Field(191, ge=1, le=255, description="source component of bus messages")
    signing: BusSigningConfig = BusSigningConfig()
    allow_unsigned: bool = Field(
        False, validate_default=True,
        description="run the bus unsigned on an interface other than loopback (refused unless true)")

    @field_validator("allow_unsigned")
    @classmethod
    def _secure_off_loopback(cls, allow: bool, info: ValidationInfo) -> bool:
        """Off loopback an unsigned bus lets anyone on that network steer the swarm: refused unless
        the mission file says ``allow_unsigned: true``."""
        d = info.data
        signing = d.get("signing")
        if allow or signing is None or signing.enabled:
            return allow
        where = d.get("interface") if d.get("mode") == "multicast" else d.get("broadcast_address")
        if where is None or _is_loopback(where):
            return allow
        raise ValueError(f"the bus is on {where} (not loopback) and unsigned: anyone on that network "
                         "could steer the swarm. Name the mission key (bus.signing.key_file or key_env; "
                         "`swarm-ctl keygen PATH` writes one), or set bus.allow_unsigned: true")


def _is_loopback(address: str) -> bool:
    """A loopback address (127.0.0.0/8, ::1); anything else — a NIC's address, 0.0.0.0, a broadcast
    address of a LAN, an unparsable string — counts as off loopback."""
    try:
        return ipaddress.ip_address(address).is_loopback
    except ValueError:
        return False


class DetectionConfig(Section):
    """Where detections come from."""

    source: Literal["tracking_status", "image", "none"] = "tracking_status"
    camera_component_id: int = Field(100, ge=1, le=255, description="MAV_COMP_ID_CAMERA")
    frame_url: str | None = Field(None, description="frame stream of the renderer")
    detector: str = Field("colour", description="'colour' or 'module:Class' implementing ImageDetector")
    hsv_low: tuple[int, int, int] = Field((170, 120, 100), description="OpenCV HSV; low hue > high wraps")
    hsv_high: tuple[int, int, int] = (10, 255, 255)
    min_area_px: int = Field(4, ge=1)
    video_time: Literal["pts", "arrival"] = Field(
        "pts", description="a video frame's time: its presentation time (cameras that stamp capture time "
        "in the vehicle's clock, as the emulator) or its arrival minus video_latency_s")
    video_latency_s: float = Field(0.0, ge=0, le=5,
                                   description="capture-to-arrival delay (video_time: arrival)")


class DeadlinesConfig(Section):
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
                  # feeds forward a velocity with ≈ 3× less detection noise (issue 10, docs/EST.md). 'imm'
                  # follows braking, corners and doubling back better (issue 18) but its velocity is less
                  # smooth: on real PX4 the fixed camera's centring p95 went 0.041 -> 0.07 (docs/RESULTS.md)
                  "motion_model": "ca"},
    # issue 10, measured on the follow benchmark (emulator and real PX4 SITL, docs/RESULTS.md): a
    # vehicle flies real limits and lags — the pure core keeps the paper's law
    # issue 18: from a bunched start the ring spreads near the target, where the arcs are short
    "control": {"altitude_decoupled": True, "depth_budget": "shared", "depth_reference": "ring",
                "depth_keeps_spread_arc": True,
                "gimbal_centring_gain": 3.0, "gimbal_lambda_gain": 2.0,
                # PX4 flies ≈ 2 m/s behind its setpoint against drag: the camera turns with what it flies
                "rate_compensation": "measured",
                # issue 18: PX4 reaches the last third of a new speed only over ≈ 6 s, while its velocity
                # integrator builds the thrust against SIH's drag; the drag fed forward as the setpoint's
                # acceleration removes that tail (real PX4: street grid range p95 2.79 m with the velocity
                # trim that closed it from outside -> 2.38 m, follow benchmark 1.44 -> 1.10 m; centring
                # p95 0.022 -> 0.024 and 0.0124 -> 0.0131). Low-passed 0.5 s: the vehicle follows the
                # setpoint's noise as faithfully as its trend. Not for the fixed camera: on real PX4 its
                # heading wobble doubles with it (centring p95 0.042 -> 0.058-0.071, docs/RESULTS.md)
                "drag_feedforward_1_s": 0.5, "drag_feedforward_filter_s": 0.5,
                # no lead (control.lead_feedforward_gain 0): it holds the emulator's range through
                # manoeuvres (course suite stop-and-go 4.6 -> 3.6 m at κ 0.35) but widens real PX4's
                # heading wobble (follow benchmark, gimbal: centring p95 0.013 -> 0.016, range unchanged;
                # docs/RESULTS.md section 7)
                "drag_feedforward_mounts": ("gimbal",)},
    "camera": {"gimbal_pitch_integrate": True, "gimbal_yaw_lock": True},
    "swarm": {"spread_brake_accel_m_s2": 2.5},
    # issue 18: PX4 limits the vehicle's acceleration itself (5–8 m/s² measured, docs/PX4.md) and lags the
    # setpoint by ≈ 0.65 s; a setpoint slewed at 5 m/s² is lagged twice (course suite, docs/RESULTS.md)
    "limits": {"setpoint_accel_xy_m_s2": 20.0},
}


class MissionConfig(CoreConfig):
    """A mission: the core config (gains etc., paper defaults) plus vehicles, lifecycle and safety.

    Sections default as in the core except for :data:`MISSION_SECTION_DEFAULTS`."""

    vehicles: list[VehicleEndpointConfig] = Field(min_length=1)
    estimator: EstimatorConfig = EstimatorConfig(**MISSION_SECTION_DEFAULTS["estimator"])
    control: ControlConfig = ControlConfig(**MISSION_SECTION_DEFAULTS["control"])
    camera: CameraConfig = CameraConfig(**MISSION_SECTION_DEFAULTS["camera"])
    swarm: SwarmConfig = SwarmConfig(**MISSION_SECTION_DEFAULTS["swarm"])
    limits: LimitsConfig = LimitsConfig(**MISSION_SECTION_DEFAULTS["limits"])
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
    start: Literal["immediate", "ground"] | None = Field(
        None, description="immediate: fly as soon as the vehicle is ready; ground: connect, report on the "
        "bus and wait for a ground station's MAV_CMD_MISSION_START (an armed, airborne vehicle is taken "
        "over at once). null: the command's default (`mission start` immediate, `agent run` ground)")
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
        return vehicles

    def check_one_process(self) -> None:
        """The vehicles flown by one process need distinct endpoints (one process cannot open one
        endpoint twice). A field mission file may give every drone the same URL (each companion
        computer's own serial port), flown one vehicle per machine by ``swarm-ctl agent run``."""
        urls = [v.url for v in self.vehicles]
        dup = sorted({u for u in urls if urls.count(u) > 1})
        if dup:
            raise ConfigError("vehicles", f"duplicate url {dup}: one process cannot open an endpoint "
                                          "twice (on separate companion computers run `swarm-ctl agent run "
                                          "--vehicle N`)")
        binds: dict[int, int] = {}
        for i, v in enumerate(self.vehicles):
            port = getattr(parse_url(v.url), "bind_port", None)
            if port is not None and port in binds:
                raise ConfigError(f"vehicles.{i}.url", f"bind port {port} is already "
                                                       f"vehicles.{binds[port]}.url's")
            if port is not None:
                binds[port] = i

    @model_validator(mode="after")
    def _check_mission(self) -> MissionConfig:
        if self.link_signing == "required":
            if not self.bus.signing.enabled:
                raise ValueError("link_signing: required needs the mission key (bus.signing.key_file or "
                                 "bus.signing.key_env)")
            if self.link != "pymavlink":
                raise ValueError("link_signing: required is supported by the pymavlink link only")
        if self.link == "mavsdk":
            for i, v in enumerate(self.vehicles):
                if getattr(parse_url(v.url), "bind_port", None) is not None:
                    raise ValueError(f"vehicles.{i}.url: MAVSDK cannot bind a udpout link's local port "
                                     f"({v.url}); with link: mavsdk listen where PX4 sends instead "
                                     "(udpin://127.0.0.1:14540+i: the same address after a restart)")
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

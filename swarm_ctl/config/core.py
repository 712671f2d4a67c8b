"""The pure core's configuration (defaults = the paper's Table 1): camera, control, swarm, limits,
estimator, and :class:`CoreConfig` holding them.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, model_validator

from swarm_ctl.config.base import Section
from swarm_ctl.geometry.camera import PinholeCamera

#: the camera mounts a control feature acts on (swarm_ctl.control.mount.acts_on_mount)
Mounts = tuple[Literal["gimbal", "fixed"], ...]


class CameraConfig(Section):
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


class ControlConfig(Section):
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
    depth_keeps_spread_arc: bool = Field(
        False, description="inside the ring, the range correction's outward speed is at most "
        "v_spread/|c| (the spread's speed over its bearing error), so the arc to the spread's slot never "
        "grows: a vehicle that starts close to the target and on the wrong bearing spreads there, where "
        "the arc is short, instead of on the ring (swarm_ctl.control.composition.arc_keeping_fraction). "
        "With an altitude-hold row only (gimbal)")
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
    velocity_trim_gain_1_s: float = Field(
        0.0, ge=0, le=5, description="k_b, 1/s: the velocity trim (swarm_ctl.control.velocity_trim), a "
        "bounded leaky integral of the horizontal velocity the vehicle falls short of, added to the "
        "setpoint while tracking, against the slow tail of PX4's velocity loop (0 = off)")
    velocity_trim_mounts: Mounts = Field(
        ("gimbal", "fixed"), description="the camera mounts the velocity trim acts on (on real PX4 the "
        "fixed camera's heading wobble grows with it, docs/RESULTS.md)")
    velocity_trim_leak_s: float = Field(3.0, gt=0, le=30, description="τ_b, s: the trim's leak")
    velocity_trim_filter_s: float = Field(
        0.0, ge=0, le=10, description="τ_f, s: first-order low-pass of the shortfall the trim integrates "
        "(0 = none), so the trim does not carry the setpoint's tilt-oscillation band (0.25–0.9 Hz)")
    velocity_trim_max_m_s: float = Field(
        1.5, ge=0, le=5, description="b_max, m/s: the most the trim adds to the horizontal setpoint")
    drag_feedforward_1_s: float = Field(
        0.0, ge=0, le=5, description="d, m/s² per m/s: the airframe's linear drag, sent with every "
        "velocity setpoint as its horizontal acceleration feed-forward a_ff = d·v_sp (PX4 adds it to its "
        "velocity loop's output; swarm_ctl.control.accel_feedforward). Fly level at a steady speed v and "
        "read the tilt θ: d = g·tan θ / v (PX4 SITL's SIH airframe: 1.0). 0 = none (agent only)")
    drag_feedforward_mounts: Mounts = Field(
        ("gimbal", "fixed"), description="the camera mounts the acceleration feed-forward (drag and lead) "
        "is sent for (missions: gimbal only — on real PX4 a fixed camera's heading wobble grows with it, "
        "docs/RESULTS.md)")
    drag_feedforward_max_m_s2: float = Field(
        9.8, gt=0, le=20, description="a_max, m/s²: the most feed-forward sent (PX4's tilt limit "
        "MPC_TILTMAX_AIR 45° gives g·tan 45° ≈ 9.8)")
    drag_feedforward_filter_s: float = Field(
        0.0, ge=0, le=10, description="τ, s: first-order low-pass of the setpoint the feed-forward is "
        "made from (0 = none), to keep the setpoint's fast jitter out of the thrust")
    lead_feedforward_gain: float = Field(
        0.0, ge=0, le=2, description="κ: the velocity setpoint's own rate of change, κ·dv_sp/dt, added to "
        "the acceleration feed-forward (swarm_ctl.control.accel_feedforward), so PX4's velocity loop "
        "does not trail a manoeuvre by its ≈ 0.6 s lag; for the mounts in drag_feedforward_mounts, within "
        "drag_feedforward_max_m_s2 with the drag. 0 = none (agent only)")
    lead_feedforward_filter_s: float = Field(
        0.3, ge=0, le=5, description="τ_a, s: first-order low-pass of the setpoint the lead is the "
        "derivative of (0 = none), against the step-to-step jitter of the target's velocity estimate")
    lead_feedforward_max_m_s2: float = Field(
        3.0, gt=0, le=20, description="a_lead, m/s²: the most lead sent (what a tracked car does); the "
        "autopilot holds the last setpoint's acceleration until the next, so a stalled stream must not "
        "leave a large one behind")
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


class SwarmConfig(Section):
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


class LimitsConfig(Section):
    """Saturation limits (direction-preserving). PX4 defaults where PX4 has one."""

    max_speed_xy_m_s: float = Field(12.0, gt=0, description="MPC_XY_VEL_MAX")
    max_speed_up_m_s: float = Field(3.0, gt=0, description="MPC_Z_VEL_MAX_UP")
    max_speed_down_m_s: float = Field(1.5, gt=0, description="MPC_Z_VEL_MAX_DN")
    max_accel_xy_m_s2: float = Field(
        5.0, gt=0, description="the vehicle's horizontal acceleration limit, MPC_ACC_HOR_MAX (PX4 default "
        "5 m/s²; MPC_ACC_HOR, the auto-mode value, is 3): the braking shapes and the no-approach radius")
    setpoint_accel_xy_m_s2: float | None = Field(
        None, gt=0, description="slew limit of the horizontal velocity setpoint sent (m/s²); None = "
        "max_accel_xy_m_s2. PX4 limits the vehicle's own acceleration (its tilt against the drag: 6-8 "
        "m/s² measured) and its velocity loop lags the setpoint by ≈ 0.65 s: a setpoint slewed at 5 m/s² "
        "is lagged twice "
        "(missions: 20, swarm_ctl.control.saturation)")
    max_yaw_rate_deg_s: float = Field(60.0, gt=0, description="MPC_YAWRAUTO_MAX")
    max_gimbal_rate_deg_s: float = Field(90.0, gt=0)
    gimbal_pitch_min_deg: float = Field(-90.0, ge=-180, le=0)
    gimbal_pitch_max_deg: float = Field(30.0, ge=0, le=180)

    @property
    def setpoint_slew_m_s2(self) -> float:
        """The horizontal setpoint's slew limit: ``setpoint_accel_xy_m_s2``, else ``max_accel_xy_m_s2``."""
        s = self.setpoint_accel_xy_m_s2
        return self.max_accel_xy_m_s2 if s is None else s

    @property
    def max_yaw_rate_rad_s(self) -> float:
        return math.radians(self.max_yaw_rate_deg_s)

    @property
    def max_gimbal_rate_rad_s(self) -> float:
        return math.radians(self.max_gimbal_rate_deg_s)


class EstimatorConfig(Section):
    """Target UKF (NED) motion model, noise and gating parameters."""

    motion_model: Literal["cv", "ca", "imm"] = Field(
        "cv", description="'cv' = constant velocity [p, v] driven by white acceleration (accel_noise_m_s2); "
        "'ca' = constant acceleration [p, v, a] driven by white jerk (jerk_noise_m_s3), which follows a "
        "smoothly curving target without the CV model's lag and passes less detection noise into the "
        "velocity (swarm_ctl.estimation.motion); 'imm' = two CA models mixed by how well each predicts the "
        "detections (swarm_ctl.estimation.imm): smooth (jerk_noise_m_s3) and manoeuvring "
        "(imm_agile_jerk_noise_m_s3), for a target that brakes, turns corners or doubles back")
    pixel_noise_px: float = Field(2.0, gt=0, description="1-σ detection noise")
    accel_noise_m_s2: float = Field(
        3.0, gt=0, description="'cv': white-acceleration process noise density (also propagates the "
        "[p, v] estimates neighbours share)")
    jerk_noise_m_s3: float = Field(
        0.2, gt=0, description="'ca': white-jerk process noise density; 0.2 suits a car (on a "
        "figure-eight or a circle at 7–8 m/s less velocity error than 0.5 with half its jitter, 10 % more "
        "in a sudden turn-in; docs/EST.md)")
    imm_agile_jerk_noise_m_s3: float = Field(
        3.0, gt=0, description="'imm': white-jerk noise density of the manoeuvring model (3: a car braking "
        "at 0.3 g; tools/bench_estimator.py)")
    imm_switch_rate_hz: float = Field(
        0.2, gt=0, le=10, description="'imm': rate at which the target is taken to switch between the models")
    init_accel_sigma_m_s2: float = Field(
        2.0, gt=0, description="'ca': 1-σ of the acceleration at initialisation")
    gate_chi2: float = Field(13.8, gt=0, description="Mahalanobis² gate (13.8 = 99.9% for 2 dof)")
    stale_after_s: float = Field(0.5, gt=0, description="detections older than this are rejected")
    retrodiction_window_s: float = Field(
        0.5, ge=0, le=5, description="a detection older than the estimate (a video frame's latency, a "
        "neighbour's ray over the bus) is applied at the time it was taken: the filter keeps this much of "
        "its past and re-applies what came after it (swarm_ctl.estimation.history); 0 = apply it at the "
        "estimate's time")
    retrodiction_min_s: float = Field(
        0.02, ge=0, le=1, description="detections at most this much older than the estimate are applied "
        "at the estimate's time, stacked into one update (at 12 m/s 0.24 m, a fraction of 3 px at "
        "100 m): no re-filtering for the milliseconds a ray or a frame takes on a LAN")
    ground_prior: bool = Field(True, description="target on the ground plane (down = ground_down_m)")
    ground_down_m: float = 0.0
    ground_sigma_m: float = Field(0.5, gt=0)
    detection_height_m: float = Field(
        0.0, ge=0, le=50,
        description="height of the detected point (box centre) above the target's ground point")
    init_pos_sigma_m: float = Field(20.0, gt=0)
    init_vel_sigma_m_s: float = Field(5.0, gt=0)


class CoreConfig(Section):
    """The pure core's configuration (every section defaults to the paper)."""

    camera: CameraConfig = CameraConfig()
    control: ControlConfig = ControlConfig()
    swarm: SwarmConfig = SwarmConfig()
    limits: LimitsConfig = LimitsConfig()
    estimator: EstimatorConfig = EstimatorConfig()

"""Image-based visual servoing of one ground point through a multirotor + gimbal robot Jacobian.

Feature and error (paper §IV-B)::

    s  = [x1, x2, x3] = [X/Z, Y/Z, 1/Z]      p_C = [X, Y, Z] target in the camera frame (m)
    s* = [0, 0, 1/d_q]                        centred, at depth d_q
    e  = s − s*

Camera twist ``V_c = [v; ω]`` (camera frame C: x right, y down, z optical; m/s and rad/s).  For a
target moving with ``V_q = [R_CN v_q; 0]`` (no target rotation)::

    ṡ = L_s (V_c − V_q),

          ⎡ −x3   0   x1·x3   x1·x2    −(1 + x1²)   x2 ⎤
    L_s = ⎢  0   −x3  x2·x3   1 + x2²  −x1·x2      −x1 ⎥
          ⎣  0    0   x3²     x2·x3    −x1·x3       0  ⎦

Robot (what a PX4 multirotor with a stabilised pitch — optionally pitch+yaw — gimbal actuates)::

    q̇ = [v_N, v_E, v_D (m/s), ψ̇ (vehicle yaw rate), θ̇ (gimbal pitch rate) (, ψ̇_g gimbal yaw rate)]
    R_NC = Rz(ψ + ψ_g) · Ry(θ) · R_GC                 (frames.rot_ned_from_camera)
    V_c = J q̇,   J = ⎡ R_CN   0          0                   (0)       ⎤   (6 × n, ViSP's cVe·eJe)
                     ⎣ 0      R_CN e_D   R_CN Rz(ψ+ψ_g) e_y   (R_CN e_D) ⎦

``e_D = [0, 0, 1]`` (yaw is a rotation about NED down), ``e_y = [0, 1, 0]`` (the gimbal pitch axis
after yaw).  In the camera frame these columns are simply ``R_CN e_D = [0, cos θ, −sin θ]`` and
``R_CN Rz e_y = [1, 0, 0]`` (the pitch axis is the camera's x axis).  The camera is co-located with
the vehicle (the paper's point model).

Control law (``mode='nullspace'``, default) — feed-forward plus a weighted task-priority stack::

    q̇ = q̇_ff + q̇_1 + β₂ q̇_2 + β_sp q̇_sp + β₃ q̇_3 + q̇_sep
    q̇_ff = [v_q, 0, 0 (, 0)]     J q̇_ff = V_q exactly, so ė = L_e J (q̇ − q̇_ff)
    level 1  centring:  L_{1:2} J q̇_1 = −λ₁ e_{1:2}
    level 2  depth (+ altitude hold), in the null space of level 1:
             L_3 J q̇ = −λ₂ e_3,   v_D = k_h (−h* − p_D)
    spread   bearing spread (swarm.spread_velocity, ``swarm.spread_gain`` > 0), projected:
             q̇_sp = P [u_spread, 0, 0 (, 0)]; the depth level's horizontal budget leaves it room,
             ‖(q̇_ff + q̇_1 + β₂ q̇_2)_xy‖ ≤ max(sqrt(v_max² − ‖q̇_sp,xy‖²), ‖(q̇_ff + q̇_1)_xy‖)
             (tangential and radial motion are nearly orthogonal), then β_sp fills what is left
    level 3  swarm term, projected: q̇_3 = P [u_s, 0, 0 (, 0)],  P = null-space projector of 1 and 2
    q̇_sep   hard separation (not projected: safety overrides centring); finally the velocity
             relative to the target's may not close on a neighbour within
             2 d_min + ‖v_prev − v_q‖²/(2 a_max) (swarm.remove_approach)

Unsaturated (β = 1) every level is met exactly, so ``ė = −λ e`` — the paper's exponential decay —
exactly as with the one-level law ``q̇ = q̇_ff − λ (L_e J)⁺_W e + (I − (L_e J)⁺_W L_e J) q̇₂``.
The split matters under saturation: the depth correction (often hundreds of m/s when far away,
because ``x3 = 1/Z``) is scaled down (β₂ ≤ 1, also limited to a braking speed
``sqrt(a_max |‖p_q/c‖ − d_q|) + a_max Δt``, and inside the ring with
``control.depth_keeps_spread_arc`` to ``v_spread/|c|``, composition.arc_keeping_fraction) without
touching the centring, which keeps the target in view.

Weighting: ``A⁺_W = D (A D)⁺`` with ``D = diag(v_xy,max, v_xy,max, v_z,max, ψ̇_max, θ̇_max (, ψ̇_g,max))``
— the least-norm solution in *fractions of each actuator's limit*, which makes m/s and rad/s
commensurable: the target is centred with the cheap rotations (1 rad/s moves the image by ~1,
1 m/s by only 1/Z) and the depth is regulated with translation; the vertical limit (the smaller of
up/down) discourages altitude changes.  The projector uses the same weighting, so ``L_e J P = 0``.

Gain: constant λ (the paper), or ViSP's adaptive gain (:func:`~swarm_ctl.control.gains.adaptive_gain`,
``λ(∞) = λ``) per level on the dimensionless errors ``‖e_{1:2}‖∞`` and ``|d_q e_3| = |d_q/Z − 1|``.

``mode='paper'``: the paper's plain sum ``V_c = −λ L_e⁺ e + V_q + [R_CN u_s; 0]`` mapped by
least squares ``q̇ = J⁺ V_c`` (J's linear block is invertible; the camera's roll about its optical
axis is not actuated, so ω is matched in the least-squares sense).  No altitude hold.

Degenerate cases give a defined, finite command with a ``reason`` (never NaN): no detection and the
estimate outside the image or behind the camera -> look-at pointing (:func:`acquisition_rates`) plus
feed-forward (and, with ``control.acquire_approach``,
:func:`~swarm_ctl.control.composition.approach_velocity` towards the d_q ring); depth below
:data:`MIN_CONTROL_DEPTH_M` -> ``too_close``; ``σ_min/σ_max`` of the weighted centring Jacobian below
:data:`~swarm_ctl.control.task_priority.RANK_TOL` -> ``rank_loss``; no / non-finite estimate ->
``no_estimate`` (hover).

Layout: this module states the whole law and holds :func:`compute_command`, whose steps run top to
bottom through the small helpers below it; the IBVS maths it is stated in (features, ``L_s``, ``J``,
actuator scale, acquisition pointing) is :mod:`swarm_ctl.control.ibvs_model`, the terms it
composes under the limits are in :mod:`swarm_ctl.control.composition`, the weighted pseudo-inverse
and task priority in :mod:`swarm_ctl.control.task_priority`, the gains in :mod:`swarm_ctl.control.gains`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from swarm_ctl.config import CameraConfig, CoreConfig
from swarm_ctl.control.checks import checked_array, checked_number, finite_or_none
from swarm_ctl.control.composition import (
    add_depth_and_spread,
    add_swarm_level,
    altitude_reference_velocity,
    approach_velocity,
    arc_keeping_fraction,
    braking_fraction,
    depth_task,
    lag_compensated_rates,
    no_approach_velocity,
    paper_qdot,
    projected_qdot,
    ring_range_m,
    saturated_qdot,
    spread_in_nullspace,
    vertical_whole,
)
from swarm_ctl.control.gains import adaptive_gain, centring_lambda, depth_lambda
from swarm_ctl.control.ibvs_model import (
    _J,
    _L,
    _acquire,
    _rot_ned_from_camera,
    actuator_scale,
    n_dof,
)
from swarm_ctl.control.swarm import spread_and_error, swarm_and_separation
from swarm_ctl.control.task_priority import task_priority
from swarm_ctl.errors import DegenerateGeometry, GeometryError
from swarm_ctl.geometry.camera import MIN_DEPTH_M

log = logging.getLogger(__name__)

#: Below this depth (m) the 1/Z feature explodes: the controller only points and feeds forward.
MIN_CONTROL_DEPTH_M = 1.0

REASON_TRACK = "track"                      # detection used
REASON_TRACK_ESTIMATE = "track_estimate"    # no detection: projection of the estimate used
REASON_ACQUIRE = "acquire"                  # estimate outside the image: look-at pointing
REASON_BEHIND = "behind_camera"             # estimate behind the camera: look-at pointing
REASON_TOO_CLOSE = "too_close"
REASON_RANK_LOSS = "rank_loss"
REASON_NO_ESTIMATE = "no_estimate"
REASONS = (REASON_TRACK, REASON_TRACK_ESTIMATE, REASON_ACQUIRE, REASON_BEHIND, REASON_TOO_CLOSE,
           REASON_RANK_LOSS, REASON_NO_ESTIMATE)


@dataclass(frozen=True, slots=True, eq=False)
class Command:
    """One actuator command (all finite).

    ``vel_ned_m_s`` (3,) NED velocity; ``yaw_rate_rad_s`` vehicle yaw rate (about NED down, positive
    from north towards east); ``gimbal_pitch_rate_rad_s`` (positive raises the camera);
    ``gimbal_yaw_rate_rad_s`` (0 unless ``control.gimbal_yaw``); ``reason`` one of :data:`REASONS`;
    ``e`` (3,) the feature error ``s − s*`` used (zeros when none); ``source``
    ``'detection' | 'estimate' | 'none'``.
    """

    vel_ned_m_s: np.ndarray
    yaw_rate_rad_s: float
    gimbal_pitch_rate_rad_s: float
    gimbal_yaw_rate_rad_s: float
    reason: str
    e: np.ndarray
    source: str = "none"

    @property
    def qdot(self) -> np.ndarray:
        """``[v_N, v_E, v_D, ψ̇, θ̇, ψ̇_g]`` (6,)."""
        return np.array([*self.vel_ned_m_s, self.yaw_rate_rad_s, self.gimbal_pitch_rate_rad_s,
                         self.gimbal_yaw_rate_rad_s])


# --- the steps of compute_command (in the order it calls them) ------------------------------------
@dataclass(frozen=True, slots=True, eq=False)
class _Step:
    """The checked inputs of one control step: own state (``p`` NED m, ``yaw``, gimbal ``pitch`` and
    ``gyaw`` rad), the data (``uv`` detection px, ``tq``/``tv`` target estimate; None if missing or
    non-finite), the finite neighbour rows ``nb`` (k, 3), ``prev`` / ``v_meas`` velocities (or None),
    the mount (``fixed``) and the actuated DOF ``n``."""

    p: np.ndarray
    yaw: float
    pitch: float
    gyaw: float
    uv: np.ndarray | None
    tq: np.ndarray | None
    tv: np.ndarray | None
    nb: np.ndarray
    prev: np.ndarray | None
    v_meas: np.ndarray | None
    fixed: bool
    n: int


def _step_inputs(pos_ned_m, yaw_rad, gimbal_pitch_rad, gimbal_yaw_rad, feature_uv_px, target_pos_ned_m,
                 target_vel_ned_m_s, neighbours_ned_m, prev_vel_ned_m_s, vel_meas_ned_m_s,
                 fixed_camera: bool | None, cfg: CoreConfig) -> _Step:
    """Check :func:`compute_command`'s inputs: :class:`GeometryError` for wrong shapes or a non-finite
    own state; non-finite data -> None (non-finite neighbour rows dropped).  A fixed camera
    (default ``cfg.camera.mount == 'fixed'``) has no gimbal yaw; ``n`` = :func:`n_dof`."""
    p = checked_array("pos_ned_m", pos_ned_m, (3,))
    yaw = checked_number("yaw_rad", yaw_rad)
    pitch = checked_number("gimbal_pitch_rad", gimbal_pitch_rad)
    gyaw = checked_number("gimbal_yaw_rad", gimbal_yaw_rad)
    uv = finite_or_none("feature_uv_px", feature_uv_px, (2,))
    tq = finite_or_none("target_pos_ned_m", target_pos_ned_m, (3,))
    tv = finite_or_none("target_vel_ned_m_s", target_vel_ned_m_s, (3,))
    nb = np.asarray(neighbours_ned_m if neighbours_ned_m is not None else (), dtype=float)
    if nb.size == 0:
        nb = np.zeros((0, 3))
    elif nb.ndim != 2 or nb.shape[1] != 3:
        raise GeometryError(f"neighbours_ned_m must have shape (k, 3), got {nb.shape}")
    elif not np.isfinite(nb).all():
        nb = nb[np.isfinite(nb).all(axis=1)]
    prev = None if prev_vel_ned_m_s is None else checked_array("prev_vel_ned_m_s", prev_vel_ned_m_s, (3,))
    v_meas = None if vel_meas_ned_m_s is None else checked_array("vel_meas_ned_m_s", vel_meas_ned_m_s, (3,))
    fixed = cfg.camera.mount == "fixed" if fixed_camera is None else bool(fixed_camera)
    if fixed:
        gyaw = 0.0
    n = n_dof(fixed_camera=fixed, gimbal_yaw=cfg.control.gimbal_yaw)
    return _Step(p, yaw, pitch, gyaw, uv, tq, tv, nb, prev, v_meas, fixed, n)


def _command(q: np.ndarray, reason: str, e: np.ndarray, source: str, st: _Step, cfg: CoreConfig,
             A12: np.ndarray | None = None, v_assumed: np.ndarray | None = None) -> Command:
    """The finished :class:`Command`: ``q̇`` saturated (:func:`~swarm_ctl.control.composition.saturated_qdot`),
    and with ``A12 = L_{1:2} J`` the camera rates compensated for the velocity the vehicle will fly
    (the saturated command, or ``v_meas``) instead of the one they were solved for (``v_assumed``,
    default ``q̇[:3]``): ``ω_c = −(L_{1:2} J_ω)⁺_W L_{1:2} J_v Δv``
    (:func:`~swarm_ctl.control.composition.lag_compensated_rates`)."""
    lim, dt = cfg.limits, cfg.control.dt_s
    v, yr, pr, gr = saturated_qdot(q, st.n, lim, st.pitch, dt, st.prev)
    if A12 is not None:
        # the rates were solved for the translation v_assumed; the vehicle flies v (saturated) or v_meas
        dv = (st.v_meas if st.v_meas is not None else v) - (q[:3] if v_assumed is None else v_assumed)
        yr, pr, gr = lag_compensated_rates(yr, pr, gr, A12, dv, lim, st.n, st.pitch, dt)
    return Command(v, yr, pr, gr, reason, e, source)


def _hover_qdot(sep: np.ndarray, n: int) -> np.ndarray:
    """No estimate: hover, keeping separation, ``q̇ = [u_sep, 0, 0 (, 0)]``."""
    q = np.zeros(n)
    q[:3] = sep
    return q


def _pointing(reason: str, st: _Step, cam_yaw: float, v_ff: np.ndarray, u_s: np.ndarray, sep: np.ndarray,
              u_sp: np.ndarray, v_alt: float, cfg: CoreConfig) -> Command:
    """Look-at pointing with feed-forward, swarm, separation, spread and altitude terms::

        q̇ = [v_q + u_s + u_sep + u_sp + v_alt e_D (+ approach_velocity), ψ̇*, θ̇* (, 0)]

    (``ψ̇*, θ̇*`` of :func:`acquisition_rates`; the approach while acquiring with
    ``control.acquire_approach`` except when too close), the translation kept from closing on a
    neighbour (:func:`~swarm_ctl.control.composition.no_approach_velocity`)."""
    ctl, lim, n = cfg.control, cfg.limits, st.n
    yr, pr = _acquire(st.p, st.tq, cam_yaw, st.pitch, ctl.acquire_gain, lim)
    q = np.zeros(n)
    q[:3] = v_ff + u_s + sep + u_sp
    q[2] += v_alt
    if ctl.acquire_approach and reason != REASON_TOO_CLOSE:
        q[:3] += approach_velocity(st.p, st.tq, ctl.desired_distance_m, lim)
    if st.nb.shape[0]:
        q[:3] = no_approach_velocity(q[:3], v_ff, st.p, st.nb, st.prev, cfg)
    q[3] = yr
    if n >= 5:
        q[4] = pr
    return _command(q, reason, np.zeros(3), "none", st, cfg)


def _select_feature(uv: np.ndarray | None, p_cam: np.ndarray, range_m: float,
                    cam: CameraConfig) -> tuple[float, float, float, str] | str:
    """The feature ``(x1, x2, x3, source)`` to servo on, or the pointing reason when there is none.

    ``source='detection'``: ``(x1, x2) = ((u − c_u)/f_x, (v − c_v)/f_y)``, ``x3 = ‖[x1, x2, 1]‖ / range``
    (depth from the estimate's range along the detected ray); ``'estimate'``: the projection of the
    estimate ``s = [X/Z, Y/Z, 1/Z]`` if it falls inside the image (else ``acquire``; ``Z <
    MIN_DEPTH_M`` -> ``behind_camera``).  Range below :data:`MIN_CONTROL_DEPTH_M`, or ``x3`` above
    its inverse -> ``too_close``.
    """
    Xc, Yc, Zc = float(p_cam[0]), float(p_cam[1]), float(p_cam[2])
    if range_m < MIN_CONTROL_DEPTH_M:
        return REASON_TOO_CLOSE
    if uv is not None:
        x1 = (float(uv[0]) - cam.cu_px) / cam.fx_px
        x2 = (float(uv[1]) - cam.cv_px) / cam.fy_px
        x3 = math.sqrt(x1 * x1 + x2 * x2 + 1.0) / range_m  # Z = range / ‖[x1, x2, 1]‖
        source = "detection"
    elif Zc < MIN_DEPTH_M:
        return REASON_BEHIND
    else:
        x1, x2, x3 = Xc / Zc, Yc / Zc, 1.0 / Zc
        u_px, v_px = cam.cu_px + cam.fx_px * x1, cam.cv_px + cam.fy_px * x2
        if not (0.0 <= u_px <= cam.width_px and 0.0 <= v_px <= cam.height_px):
            return REASON_ACQUIRE
        source = "estimate"
    if x3 > 1.0 / MIN_CONTROL_DEPTH_M:
        return REASON_TOO_CLOSE
    return x1, x2, x3, source


# --- the one high-level entry ---------------------------------------------------------------------
def compute_command(pos_ned_m, yaw_rad: float, gimbal_pitch_rad: float, feature_uv_px,
                    target_pos_ned_m, target_vel_ned_m_s, neighbours_ned_m, cfg: CoreConfig, *,
                    gimbal_yaw_rad: float = 0.0, prev_vel_ned_m_s=None,
                    vel_meas_ned_m_s=None, fixed_camera: bool | None = None) -> Command:
    """One control step for one vehicle (pure; used by the pure sim, the agent and the benchmark).

    Inputs: own ``pos_ned_m`` (3,), vehicle ``yaw_rad``, gimbal ``gimbal_pitch_rad`` (earth frame,
    < 0 looks down) and ``gimbal_yaw_rad`` (relative to the heading; 0 without a yaw axis);
    ``feature_uv_px`` (2,) the detection's pixel centre or ``None``; the target estimate
    ``target_pos_ned_m`` (3,) and ``target_vel_ned_m_s`` (3,) (``None`` if there is none);
    ``neighbours_ned_m`` (k, 3) positions of the neighbours within range (k may be 0; non-finite
    rows are dropped); ``prev_vel_ned_m_s`` (3,) the previous velocity command, to limit the
    acceleration over ``cfg.control.dt_s``; ``vel_meas_ned_m_s`` (3,) the vehicle's measured
    velocity, if its velocity loop lags (PX4).  The camera rates compensate the centring image motion
    of the difference between the translation they were solved for (``q̇[:3]`` before saturation)
    and the one the vehicle will fly (the saturated command, or ``vel_meas_ned_m_s``):
    ``ω_c = −(L_{1:2} J_ω)⁺_W L_{1:2} J_v Δv`` (rotation-only, skipped when that 2-row Jacobian is
    ill-conditioned, e.g. a yaw-only camera looking straight down).

    Feature used: the detection if finite (depth from the estimate's range along the detected ray);
    otherwise the projection of the estimate if it falls inside the image; otherwise look-at
    pointing (reason ``acquire`` / ``behind_camera``) with feed-forward, swarm term and altitude
    hold.  The result is saturated (:mod:`swarm_ctl.control.saturation`).

    ``fixed_camera`` (default: ``cfg.camera.mount == 'fixed'``): the camera is levelled at the fixed
    pitch ``gimbal_pitch_rad`` with yaw = heading; the robot Jacobian then has only
    ``[v_N, v_E, v_D, ψ̇]`` (no gimbal rates in the result), the vertical image error and the depth
    are regulated by translation, the altitude follows from the geometry (no altitude-hold task;
    while acquiring, the vehicle climbs/descends to ``d_q·sin(−θ)`` above the target).

    Raises :class:`GeometryError` for wrong shapes or a non-finite own state (caller bugs);
    non-finite *data* (detection, estimate, neighbour rows) is treated as missing.
    """
    st = _step_inputs(pos_ned_m, yaw_rad, gimbal_pitch_rad, gimbal_yaw_rad, feature_uv_px,
                      target_pos_ned_m, target_vel_ned_m_s, neighbours_ned_m, prev_vel_ned_m_s,
                      vel_meas_ned_m_s, fixed_camera, cfg)
    ctl, lim = cfg.control, cfg.limits
    p, tq, nb, n, fixed = st.p, st.tq, st.nb, st.n, st.fixed
    u_s, sep = swarm_and_separation(p, nb, cfg.swarm, lim.max_speed_xy_m_s)
    if tq is None:
        return _command(_hover_qdot(sep, n), REASON_NO_ESTIMATE, np.zeros(3), "none", st, cfg)
    v_ff = st.tv if st.tv is not None else np.zeros(3)
    u_sp, c_sp = spread_and_error(p, tq, nb, cfg.swarm)
    v_alt = altitude_reference_velocity(float(p[2]), float(tq[2]), st.pitch, ctl, fixed)

    # the target in the camera frame, and the feature to servo on (else: look-at pointing)
    cam_yaw = st.yaw + st.gyaw
    R_CN = _rot_ned_from_camera(cam_yaw, st.pitch).T
    d_n = tq - p
    p_cam = R_CN @ d_n
    rng = math.sqrt(float(d_n @ d_n))
    feature = _select_feature(st.uv, p_cam, rng, cfg.camera)
    if isinstance(feature, str):
        return _pointing(feature, st, cam_yaw, v_ff, u_s, sep, u_sp, v_alt, cfg)
    x1, x2, x3, source = feature
    reason = REASON_TRACK if source == "detection" else REASON_TRACK_ESTIMATE

    # e = s − s*, with s* at the final ring's range while climbing (depth_reference 'ring')
    d_q = ctl.desired_distance_m
    alt_row = ctl.altitude_gain > 0 and not fixed  # a fixed camera's altitude follows from centring + depth
    d_ref = d_q
    if alt_row and ctl.depth_reference == "ring" and ctl.mode != "paper":
        d_ref = ring_range_m(float(d_n[2]), ctl.altitude_m + float(tq[2]), d_q)
    e = np.array([x1, x2, x3 - 1.0 / d_ref])
    L = _L(x1, x2, x3)
    J = _J(R_CN, st.pitch, n)
    if ctl.mode == "paper":
        lam_c = centring_lambda(ctl, fixed)
        lambdas = np.array([lam_c, lam_c, depth_lambda(ctl, fixed)])
        q = paper_qdot(L, J, R_CN, e, lambdas, v_ff, u_s, u_sp, sep)
        return _command(q, reason, e, source, st, cfg, (L @ J)[:2])

    # priority 1: centring (x1, x2); 2: depth x3 (+ altitude hold); 3: swarm term (null space)
    A = L @ J
    lam1 = adaptive_gain(max(abs(x1), abs(x2)), centring_lambda(ctl, fixed), ctl.lambda_zero,
                         ctl.lambda_slope)
    lam2 = adaptive_gain(abs(float(e[2])) * d_q, depth_lambda(ctl, fixed), ctl.lambda_zero, ctl.lambda_slope)
    decouple = alt_row and ctl.altitude_decoupled
    if decouple:  # a feasible climb: the depth level is not scaled down by the vertical limit
        v_alt = min(max(v_alt, -lim.max_speed_up_m_s), lim.max_speed_down_m_s)
    A2, b2 = depth_task(A, e, lam2, v_alt, v_ff, alt_row, n)
    try:
        (q1, q2), P = task_priority([(A[:2], -lam1 * e[:2]), (A2, b2)],
                                    actuator_scale(lim, gimbal_yaw=ctl.gimbal_yaw, fixed_camera=fixed))
    except DegenerateGeometry:
        return _pointing(REASON_RANK_LOSS, st, cam_yaw, v_ff, u_s, sep, u_sp, v_alt, cfg)
    q3 = projected_qdot(P, u_s, n)

    # q̇ = q̇_ff + q̇_1 + β₂ q̇_2 + β_sp q̇_sp + β₃ q̇_3 + q̇_sep, β scaled down (lower levels first) to
    # respect the limits; the spread in the null space of levels 1–2, with room left by the depth level
    q = np.zeros(n)
    q[:3] = v_ff + sep
    q += q1
    q_sp, r_depth = spread_in_nullspace(P, u_sp, q, lim, n)
    beta_brake = braking_fraction(q2, rng, d_ref, lim, ctl)
    if ctl.depth_keeps_spread_arc and alt_row and q_sp is not None:
        beta_brake = min(beta_brake, arc_keeping_fraction(q2, rng, d_ref, u_sp, c_sp))
    if decouple:
        q, q2 = vertical_whole(q, q2)
    q, beta2 = add_depth_and_spread(q, q2, q_sp, beta_brake, r_depth, ctl, alt_row, lim)
    q = add_swarm_level(q, q3, beta2, lim)
    v_assumed = q[:3].copy()
    if nb.shape[0]:
        q[:3] = no_approach_velocity(q[:3], v_ff, p, nb, st.prev, cfg)
    return _command(q, reason, e, source, st, cfg, A[:2], v_assumed)

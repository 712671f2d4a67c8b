"""The command's terms beyond the IBVS maths, and their composition under the actuator limits.

:func:`swarm_ctl.control.ibvs.compute_command` calls these in order (pure numpy, no input checks —
the controller's hot path):

* the reference velocities: :func:`altitude_reference_velocity` (altitude hold, or a fixed camera's
  height above the target), :func:`approach_velocity` (towards the d_q ring while acquiring);
* the paper's plain sum (:func:`paper_qdot`) or the task-priority levels: the depth task
  (:func:`depth_task`), null-space terms (:func:`projected_qdot`, :func:`spread_in_nullspace`), the
  braking shape (:func:`braking_fraction`), the spread's arc (:func:`arc_keeping_fraction`) and the
  limit budget (:func:`add_depth_and_spread`,
  :func:`add_swarm_level`, each through :func:`max_fraction`);
* the safety and the finish: :func:`no_approach_velocity` (never close on a neighbour),
  :func:`saturated_qdot` and :func:`lag_compensated_rates` (camera rates for the velocity the
  vehicle will really fly).
"""

from __future__ import annotations

import math

import numpy as np

from swarm_ctl.config import ControlConfig, CoreConfig, LimitsConfig
from swarm_ctl.control.saturation import saturate_unchecked
from swarm_ctl.control.swarm import remove_approach


# --- reference velocities ---------------------------------------------------------------------------
def approach_velocity(pos_ned_m: np.ndarray, target_ned_m: np.ndarray, desired_distance_m: float,
                      limits: LimitsConfig) -> np.ndarray:
    """Horizontal approach to the d_q ring while the target is not in view (``control.acquire_approach``)::

        ρ* = sqrt(max(d_q² − Δd², 0)),   ε = ‖Δ_NE‖ − ρ*,   Δ = p_q − p
        v = sign(ε) · min(sqrt(a_max |ε|), v_xy,max) · Δ_NE / ‖Δ_NE‖

    (the depth task's braking shape: half the acceleration limit brakes to rest at ρ*).  Zeros
    straight above the target (‖Δ_NE‖ < 1e-6 m).  No input checks (the controller's hot path).
    """
    dn, de = float(target_ned_m[0] - pos_ned_m[0]), float(target_ned_m[1] - pos_ned_m[1])
    dd = float(target_ned_m[2] - pos_ned_m[2])
    r = math.hypot(dn, de)
    if r < 1e-6:
        return np.zeros(3)
    eps = r - math.sqrt(max(desired_distance_m**2 - dd * dd, 0.0))
    v = math.copysign(min(math.sqrt(limits.max_accel_xy_m_s2 * abs(eps)), limits.max_speed_xy_m_s), eps)
    return np.array([v * dn / r, v * de / r, 0.0])


def ring_range_m(height_m: float, held_height_m: float, desired_distance_m: float) -> float:
    """Slant range that puts the camera on the final ring at its current height (``control.depth_reference
    = 'ring'``)::

        ρ* = sqrt(d_q² − h*²),   d* = sqrt(ρ*² + Δh²)

    ``height_m`` Δh and ``held_height_m`` h* are heights above the target (m).  At h* it is d_q; while
    climbing it is less, so the range correction flies to ρ* instead of past it.  ``d_q`` where the
    held height is not below d_q (no ring) or the camera is higher than the ring's own height.
    """
    if held_height_m >= desired_distance_m or abs(height_m) >= held_height_m:
        return desired_distance_m
    return math.sqrt(desired_distance_m**2 - held_height_m**2 + height_m * height_m)


def altitude_hold_velocity(pos_down_m: float, altitude_m: float, gain_1_s: float) -> float:
    """``v_D = k_h · (−h* − p_D)`` (m/s, NED down) towards altitude ``h*`` above the origin."""
    return gain_1_s * (-altitude_m - pos_down_m)


def altitude_reference_velocity(pos_down_m: float, target_down_m: float, gimbal_pitch_rad: float,
                                control: ControlConfig, fixed_camera: bool) -> float:
    """The vertical velocity the altitude task asks for (m/s, NED down)::

        gimbal:        v_D = k_h (−h* − p_D)                      (altitude_hold_velocity)
        fixed camera:  v_D = k_h (p_q,D + d_q sin θ − p_D)        (centres the target at range d_q
                                                                   only from d_q·sin(−θ) above it)
    """
    if fixed_camera:
        # a fixed camera centres the target at range d_q only from d_q·sin(−θ) above it
        d_q = control.desired_distance_m
        return control.altitude_gain * (target_down_m + d_q * math.sin(gimbal_pitch_rad) - pos_down_m)
    return altitude_hold_velocity(pos_down_m, control.altitude_m, control.altitude_gain)


# --- the paper's law and the task-priority levels ---------------------------------------------------
def paper_qdot(L: np.ndarray, J: np.ndarray, R_CN: np.ndarray, e: np.ndarray, lambdas: np.ndarray,
               v_ff: np.ndarray, u_s: np.ndarray, u_sp: np.ndarray, sep: np.ndarray) -> np.ndarray:
    """``mode='paper'``: ``V_c = −L⁺ (Λ e) + [R_CN (v_q + u_s + u_sp); 0]``, ``q̇ = J⁺ V_c`` (least
    squares), then ``q̇[:3] += u_sep``; ``Λ = diag(lambdas)``."""
    V = -(np.linalg.pinv(L) @ (lambdas * e))
    V[:3] += R_CN @ (v_ff + u_s + u_sp)
    q = np.linalg.lstsq(J, V, rcond=None)[0]
    q[:3] += sep
    return q


def depth_task(A: np.ndarray, e: np.ndarray, lam2: float, v_alt: float, v_ff: np.ndarray, alt_row: bool,
               n: int) -> tuple[np.ndarray, np.ndarray]:
    """Level 2 ``(A_2, b_2)``: the depth row ``L_3 J q̇ = −λ₂ e_3`` with, where the altitude is held
    (``alt_row``), the altitude row ``v_D = v_alt`` relative to the feed-forward::

        A_2 = [L_3 J; e_Dᵀ],   b_2 = [−λ₂ e_3, v_alt − v_q,D]       (else A_2 = L_3 J, b_2 = −λ₂ e_3)
    """
    if alt_row:
        A2 = np.zeros((2, n))
        A2[0] = A[2]
        A2[1, 2] = 1.0
        return A2, np.array([-lam2 * e[2], v_alt - v_ff[2]])
    return A[2:3], np.array([-lam2 * e[2]])


def projected_qdot(P: np.ndarray, u_ned: np.ndarray, n: int) -> np.ndarray:
    """A velocity term in the null space of the higher levels: ``q̇ = P [u, 0, 0 (, 0)]``."""
    y = np.zeros(n)
    y[:3] = u_ned
    return P @ y


def spread_in_nullspace(P: np.ndarray, u_sp: np.ndarray, q: np.ndarray, lim: LimitsConfig,
                        n: int) -> tuple[np.ndarray | None, float | None]:
    """The bearing spread in the null space of levels 1–2, ``q̇_sp = P [u_sp, 0, 0 (, 0)]``, and the
    horizontal budget it leaves the depth level (the two are nearly orthogonal: radial vs tangential)::

        r_depth = max(sqrt(v_max² − ‖q̇_sp,xy‖²), ‖q_xy‖)       (q = q̇_ff + q̇_sep + q̇_1)

    ``(None, None)`` without a spread term.
    """
    if u_sp[0] != 0.0 or u_sp[1] != 0.0:
        q_sp = projected_qdot(P, u_sp, n)
        vmax = lim.max_speed_xy_m_s
        r_depth = math.sqrt(max(vmax * vmax - float(q_sp[0] ** 2 + q_sp[1] ** 2), 0.0))
        return q_sp, max(r_depth, math.hypot(float(q[0]), float(q[1])))
    return None, None


def braking_fraction(q2: np.ndarray, range_m: float, desired_range_m: float, lim: LimitsConfig,
                     control: ControlConfig) -> float:
    """β of the depth correction's braking shape: its horizontal speed ``‖q̇_2,xy‖`` at most::

        v_brake = sqrt(2 a_brake |‖p_q/c‖ − d*|) + a_max Δt,    a_brake = a_max/2 (or depth_brake_accel_m_s2)

    so the vehicle can stop at d* under the acceleration limit (half of it is left to the
    feed-forward); ``β = min(1, v_brake / ‖q̇_2,xy‖)``.
    """
    v2 = math.hypot(float(q2[0]), float(q2[1]))
    a_max = lim.max_accel_xy_m_s2
    a_brake = 0.5 * a_max if control.depth_brake_accel_m_s2 is None else control.depth_brake_accel_m_s2
    v_brake = math.sqrt(2.0 * a_brake * abs(range_m - desired_range_m)) + a_max * control.dt_s
    return 1.0 if v2 <= v_brake else v_brake / v2


def arc_keeping_fraction(q2: np.ndarray, range_m: float, desired_range_m: float, u_spread: np.ndarray,
                         bearing_error_rad: float) -> float:
    """β of the depth correction inside the ring (``control.depth_keeps_spread_arc``) so that the arc to
    the spread's slot, ``s = ρ |c|``, never grows: moving outward at ``v_r`` lengthens it by ``|c| v_r``
    while the spread shortens it by ``v_t``::

        ṡ = |c| v_r − v_t ≤ 0   ⇒   ‖q̇_2,xy‖ β ≤ v_t / |c|,   β = min(1, v_t / (|c| ‖q̇_2,xy‖))

    ``v_t = ‖u_spread,xy‖`` the spread's speed (``u_spread`` its velocity, m/s), ``c`` its bearing
    error (rad).  1 outside the ring
    (moving inward shortens the arc), without a bearing error, or without a depth correction.  On the
    ring the spread's own law keeps ``v_t/|c| ≥ min(ρ k_φ, sqrt(a_b ρ/|c|))`` — tens of m/s, no limit
    — so it binds only on a large bearing error: a bunched start spreads near the target, where the
    arcs are short (course suite, docs/RESULTS.md)."""
    c = abs(bearing_error_rad)
    v2 = math.hypot(float(q2[0]), float(q2[1]))
    if range_m >= desired_range_m or c < 1e-9 or v2 <= 0.0:
        return 1.0
    return min(1.0, math.hypot(float(u_spread[0]), float(u_spread[1])) / (c * v2))


def vertical_whole(q: np.ndarray, q2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``altitude_decoupled``: the depth level's vertical (the altitude row) is added whole and β₂ acts
    on the rest: ``q_D += q̇_2,D``, ``q̇_2,D = 0`` (so ``q_D = (q̇_ff + q̇_1 + q̇_2)_D = v_alt``)."""
    q = q.copy()
    q[2] += float(q2[2])
    q2 = q2.copy()
    q2[2] = 0.0
    return q, q2


def add_depth_and_spread(q: np.ndarray, q2: np.ndarray, q_sp: np.ndarray | None, beta_brake: float,
                         r_depth: float | None, control: ControlConfig, alt_row: bool,
                         lim: LimitsConfig) -> tuple[np.ndarray, float]:
    """``q + β₂ q̇_2 + β_sp q̇_sp`` within the limits; returns it and β₂.

    ``depth_budget='shared'`` (with the altitude row and a spread): one common fraction s of both,
    then the depth, then the spread fill what is left::

        d = β_brake q̇_2,   s = max_fraction(q, d + q̇_sp),   f = max_fraction(q + s (d + q̇_sp), (1 − s) d)
        β₂ = β_brake (s + f (1 − s))

    otherwise ``β₂ = min(β_brake, max_fraction(q, q̇_2, r))`` — ``r`` the horizontal budget
    ``r_depth`` left to the spread, except ``depth_first`` where the depth correction is horizontal
    (the altitude row holds v_D); a fixed camera's depth moves along its line of sight and needs the
    vertical, so the spread keeps its reserve — then the spread fills what is left.
    """
    q = q.copy()
    if q_sp is not None and control.depth_budget == "shared" and alt_row:
        # one common fraction s for both, then the depth, then the spread fill what is left
        d = beta_brake * q2
        s_common = max_fraction(q, d + q_sp, lim)
        q += s_common * (d + q_sp)
        f = max_fraction(q, (1.0 - s_common) * d, lim)
        q += f * (1.0 - s_common) * d
        beta2 = beta_brake * (s_common + f * (1.0 - s_common))
        q += max_fraction(q, (1.0 - s_common) * q_sp, lim) * (1.0 - s_common) * q_sp
    else:
        # depth_first where the depth correction is horizontal (the altitude row holds v_D); a fixed
        # camera's depth moves along its line of sight and needs the vertical: the spread keeps its reserve
        r = None if control.depth_budget == "depth_first" and alt_row else r_depth
        beta2 = min(beta_brake, max_fraction(q, q2, lim, r))
        q += beta2 * q2
        if q_sp is not None:
            q += max_fraction(q, q_sp, lim) * q_sp
    return q, beta2


def add_swarm_level(q: np.ndarray, q3: np.ndarray, beta2: float, lim: LimitsConfig) -> np.ndarray:
    """Level 3 only where level 2 was met whole (β₂ ≥ 1): ``q + β₃ q̇_3``, ``β₃ = max_fraction(q, q̇_3)``."""
    if beta2 >= 1.0:
        return q + max_fraction(q, q3, lim) * q3
    return q


# --- the limit budget, lag compensation and the no-approach radius ----------------------------------
def max_fraction(a: np.ndarray, b: np.ndarray, lim: LimitsConfig, r_xy: float | None = None) -> float:
    """Largest β ∈ [0, 1] such that the command ``a + β b`` (n,) respects the speed and rate limits;
    0 if ``a`` itself does not.  (Acceleration is limited afterwards by the rate limiter.)
    ``r_xy`` replaces the horizontal speed limit (a budget with room reserved for another term)."""
    beta = 1.0
    # horizontal speed disc ‖a_xy + β b_xy‖ ≤ r:  |b|² β² + 2 (a·b) β + |a|² − r² ≤ 0
    r = lim.max_speed_xy_m_s if r_xy is None else r_xy
    a0, a1, b0, b1 = float(a[0]), float(a[1]), float(b[0]), float(b[1])
    g = a0 * a0 + a1 * a1 - r * r
    if g > 1e-9 * r * r:
        return 0.0
    bb = b0 * b0 + b1 * b1
    if bb > 0:
        pb = a0 * b0 + a1 * b1
        beta = min(beta, (-pb + math.sqrt(max(pb * pb - bb * g, 0.0))) / bb)
    # linear bounds lo ≤ a_i + β b_i ≤ hi
    ymax, gmax = lim.max_yaw_rate_rad_s, lim.max_gimbal_rate_rad_s
    bounds = [(2, -lim.max_speed_up_m_s, lim.max_speed_down_m_s), (3, -ymax, ymax)]
    if a.size > 4:
        bounds.append((4, -gmax, gmax))
    if a.size > 5:
        bounds.append((5, -gmax, gmax))
    for i, lo, hi in bounds:
        ai, bi = float(a[i]), float(b[i])
        if ai < lo - 1e-12 or ai > hi + 1e-12:
            return 0.0
        if bi > 0:
            beta = min(beta, (hi - ai) / bi)
        elif bi < 0:
            beta = min(beta, (lo - ai) / bi)
    return min(max(beta, 0.0), 1.0)


def lag_compensation_rates(A12: np.ndarray, dv_ned: np.ndarray, lim: LimitsConfig,
                           n: int) -> np.ndarray | None:
    """Rates ``ω = −(A_ω)⁺_W A_v Δv`` that cancel the centring-image motion of a velocity change Δv
    (saturation or a lagging velocity loop).

    ``A12`` (2, n) is ``L_{1:2} J``; ``A_v`` its NED-velocity columns, ``A_ω`` its rate columns.  None
    when ``A_ω`` is ill-conditioned (σ_min/σ_max < 0.05), e.g. a yaw-only camera looking straight down.
    A fixed camera (n = 4, yaw only) cancels what it can in the least-squares sense,
    ``ω = −A_ωᵀ A_v Δv / ‖A_ω‖²`` (the horizontal image motion).
    """
    Av, Aw = A12[:, :3], A12[:, 3:]
    if n == 4:
        a = Aw[:, 0]
        aa = float(a @ a)
        return None if aa < 1e-12 else np.array([-float(a @ (Av @ dv_ned)) / aa])
    rates = [lim.max_yaw_rate_rad_s, lim.max_gimbal_rate_rad_s]
    D = np.array(rates + [lim.max_gimbal_rate_rad_s] if n == 6 else rates)
    AwD = Aw * D[None, :]
    G = AwD @ AwD.T
    a, b, c = float(G[0, 0]), float(G[0, 1]), float(G[1, 1])
    half = math.hypot(0.5 * (a - c), b)
    l1, l2 = 0.5 * (a + c) + half, 0.5 * (a + c) - half
    if not (l1 > 0.0 and l2 > 0.05**2 * l1):
        return None
    Ginv = np.array([[c, -b], [-b, a]]) / (a * c - b * b)
    return -(D[:, None] * (AwD.T @ Ginv)) @ (Av @ dv_ned)


def no_approach_buffer_m(prev_vel: np.ndarray | None, v_ff: np.ndarray, cfg: CoreConfig) -> float:
    """No-approach radius ``2 d_min + s²/(2 a_max)``, ``s = ‖v_prev − v_ff‖`` (own speed relative to
    the common target motion): the vehicle can still brake to a stop before ``d_min``."""
    d = 2.0 * cfg.swarm.min_separation_m
    if prev_vel is None:
        return d
    r = prev_vel - v_ff
    return d + float(r @ r) / (2.0 * cfg.limits.max_accel_xy_m_s2)


def no_approach_velocity(v: np.ndarray, v_ff: np.ndarray, pos_ned_m: np.ndarray, neighbours_ned_m: np.ndarray,
                         prev_vel: np.ndarray | None, cfg: CoreConfig) -> np.ndarray:
    """Never towards a close neighbour, relative to the swarm's common motion (the feed-forward)::

        v' = v_q + remove_approach(v − v_q, radius = no_approach_buffer_m)      (swarm.remove_approach)
    """
    radius_m = no_approach_buffer_m(prev_vel, v_ff, cfg)
    return v_ff + remove_approach(v - v_ff, pos_ned_m, neighbours_ned_m, radius_m,
                                  horizontal=cfg.swarm.horizontal_only)


# --- the finish: saturation and lag compensation -----------------------------------------------------
def saturated_qdot(q: np.ndarray, n: int, lim: LimitsConfig, gimbal_pitch_rad: float, dt_s: float,
                   prev_vel: np.ndarray | None) -> tuple[np.ndarray, float, float, float]:
    """``(v, ψ̇, θ̇, ψ̇_g)`` of ``q̇`` (n,) saturated (speeds, rates, gimbal range, acceleration over Δt;
    :func:`~swarm_ctl.control.saturation.saturate_unchecked`); absent axes are 0."""
    return saturate_unchecked(q[:3], float(q[3]), float(q[4]) if n >= 5 else 0.0,
                              float(q[5]) if n == 6 else 0.0, lim, gimbal_pitch_rad, dt_s, prev_vel)


def lag_compensated_rates(yaw_rate: float, pitch_rate: float, gyaw_rate: float, A12: np.ndarray,
                          dv_ned: np.ndarray, lim: LimitsConfig, n: int, gimbal_pitch_rad: float,
                          dt_s: float) -> tuple[float, float, float]:
    """The rates plus ``ω = −(A_ω)⁺_W A_v Δv`` (:func:`lag_compensation_rates`), ``Δv`` = the velocity
    the vehicle will fly minus the one the rates were solved for; clipped again to the rate limits
    and the gimbal's pitch range over Δt.  Unchanged when ``Δv ≈ 0`` or ``A_ω`` is ill-conditioned."""
    w = lag_compensation_rates(A12, dv_ned, lim, n) if float(dv_ned @ dv_ned) > 1e-18 else None
    if w is None:
        return yaw_rate, pitch_rate, gyaw_rate
    ymax, gmax = lim.max_yaw_rate_rad_s, lim.max_gimbal_rate_rad_s
    yr = min(max(yaw_rate + float(w[0]), -ymax), ymax)
    pr, gr = pitch_rate, gyaw_rate
    if n >= 5:
        p_lo, p_hi = math.radians(lim.gimbal_pitch_min_deg), math.radians(lim.gimbal_pitch_max_deg)
        pr = min(max(pr + float(w[1]), -gmax), gmax, max((p_hi - gimbal_pitch_rad) / dt_s, 0.0))
        pr = max(pr, min((p_lo - gimbal_pitch_rad) / dt_s, 0.0))
    if n == 6:
        gr = min(max(gr + float(w[2]), -gmax), gmax)
    return yr, pr, gr

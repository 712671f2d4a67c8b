"""Horizontal flight of a PX4 multicopter: PX4's velocity controller on a SIH-like airframe.

Pure numpy functions over N vehicles (arrays ``(N, 2)`` in the NED horizontal plane, metres,
seconds, radians); :class:`~sim_bridge.world.dynamics.Fleet` holds the state and calls them in
order each physics step:

1. :func:`velocity_control` — PX4's ``PositionControl`` velocity PID, its tilt limit and its
   tracking anti-windup (MPC_XY_VEL_P/I/D_ACC, MPC_TILTMAX_AIR);
2. a transport delay of the acceleration setpoint (the vehicle's latency; held by the fleet);
3. :func:`attitude_step` — the tilt follows the setpoint's tilt through PX4's attitude P loop
   (MC_ROLL_P) with its rate limit (MC_ROLLRATE_MAX) and a first-order rate loop / motor lag;
4. :func:`airframe_step` — the airframe: thrust along the tilt against linear drag (SIH:
   SIH_KDV / SIH_MASS = 1.0 /s), so the level top speed is ``g·tan(tilt_max)/d`` (≈ 10 m/s);
5. :func:`heading_change_of_tilt` — what a tilt change does to the heading: PX4's attitude loop
   tilts along the shortest arc (roll and pitch first), which at 20–40° of tilt turns the heading;
   the yaw loop (``sim_bridge.world.dynamics``) corrects it only slowly.

Calibrated on PX4 SITL (SIH quadx, PX4 defaults) by replaying the recorded calibration flights
(``sim_bridge/conformance/data/``): only the latency and the rate-loop lag are fitted, every other
number is PX4's or SIH's parameter (docs/SIM.md "Vehicle model").
"""

from __future__ import annotations

import math

import numpy as np

G_M_S2 = 9.80665


def _norm(x: np.ndarray) -> np.ndarray:
    return np.hypot(x[:, 0], x[:, 1])


def cap_norm(x: np.ndarray, limit) -> np.ndarray:
    """Each row of ``x`` (N, 2) scaled down to ``‖x_i‖ ≤ limit`` (a number or (N,)), direction kept."""
    n = _norm(x)
    return x * np.where(n > limit, limit / np.maximum(n, 1e-12), 1.0)[:, None]


def velocity_control(
    vel_sp_m_s: np.ndarray,
    vel_m_s: np.ndarray,
    vel_int_m_s2: np.ndarray,
    vel_dot_m_s2: np.ndarray,
    acc_ff_m_s2: np.ndarray,
    *,
    p_1_s: float,
    i_1_s2: float,
    d: float,
    acc_max_m_s2,
    dt_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """PX4's horizontal velocity PID with its tilt limit and tracking anti-windup.

    ``a_sp = a_ff + P (v_sp − v) + I − D v̇``, limited to ``‖a_sp‖ ≤ a_max = g·tan(tilt_max)``
    (a_lim); the integrator ``I ← I + K_i (e − (2/P)(a_sp − a_lim)) dt`` (PX4's anti-reset windup,
    gain 2/P). ``acc_max_m_s2`` a number or one per vehicle (N,). Returns ``(a_lim, I_new)``.
    """
    err = vel_sp_m_s - vel_m_s
    acc = acc_ff_m_s2 + p_1_s * err + vel_int_m_s2 - d * vel_dot_m_s2
    lim = cap_norm(acc, acc_max_m_s2)
    err_i = err - (2.0 / p_1_s) * (acc - lim) if p_1_s > 0 else err
    return lim, vel_int_m_s2 + i_1_s2 * err_i * dt_s


def tilt_of_acc(acc_m_s2: np.ndarray) -> np.ndarray:
    """The tilt vector (rad, pointing along the horizontal thrust) that makes ``acc`` level:
    ``θ = atan(‖a‖/g) · a/‖a‖``."""
    n = _norm(acc_m_s2)
    k = np.where(n > 1e-12, np.arctan(n / G_M_S2) / np.maximum(n, 1e-12), 1.0 / G_M_S2)
    return acc_m_s2 * k[:, None]


def acc_of_tilt(tilt_rad: np.ndarray) -> np.ndarray:
    """The horizontal thrust acceleration of a level-holding tilt: ``a = g·tan‖θ‖ · θ/‖θ‖``."""
    n = np.minimum(_norm(tilt_rad), math.radians(89.0))
    k = np.where(n > 1e-12, G_M_S2 * np.tan(n) / np.maximum(n, 1e-12), G_M_S2)
    return tilt_rad * k[:, None]


def attitude_step(
    tilt_rad: np.ndarray,
    tilt_rate_rad_s: np.ndarray,
    tilt_sp_rad: np.ndarray,
    *,
    att_p_1_s: float,
    rate_max_rad_s: float,
    rate_tau_s: float,
    dt_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The tilt's response to a tilt setpoint: PX4's attitude P loop with its rate limit, then a
    first-order rate loop / motor lag.

    ``ω_sp = K (θ_sp − θ)`` (K taken exactly over the step: ``(1 − e^(−K dt))/dt``), ``‖ω_sp‖ ≤
    ω_max``; ``ω̇ = (ω_sp − ω)/τ_ω``; ``θ ← θ + ω dt``. Returns ``(θ_new, ω_new)``.
    """
    k = (1.0 - math.exp(-att_p_1_s * dt_s)) / dt_s
    w_sp = cap_norm(k * (tilt_sp_rad - tilt_rad), rate_max_rad_s)
    w = tilt_rate_rad_s + (w_sp - tilt_rate_rad_s) * (1.0 - math.exp(-dt_s / rate_tau_s))
    return tilt_rad + w * dt_s, w


def airframe_step(vel_m_s: np.ndarray, acc_thrust_m_s2: np.ndarray, *, drag_1_s: float,
                  dt_s: float) -> np.ndarray:
    """Level flight against linear drag, exact over the step with the thrust held:
    ``v̇ = a − d v`` → ``v ← v e^(−d dt) + (a/d)(1 − e^(−d dt))`` (``d = 0``: ``v + a dt``)."""
    if drag_1_s <= 0.0:
        return vel_m_s + acc_thrust_m_s2 * dt_s
    e = math.exp(-drag_1_s * dt_s)
    return vel_m_s * e + acc_thrust_m_s2 * ((1.0 - e) / drag_1_s)


def _axis(tilt_rad: np.ndarray) -> tuple:
    """The unit thrust axis (NED; pointing up and along the tilt) of a tilt vector (N, 2), as a
    component triple of (N,) arrays: ``u = (sin‖θ‖ · θ/‖θ‖, −cos‖θ‖)``."""
    n = _norm(tilt_rad)
    k = np.where(n > 1e-12, np.sin(n) / np.maximum(n, 1e-12), 1.0)
    return tilt_rad[:, 0] * k, tilt_rad[:, 1] * k, -np.cos(n)


def _cross(a: tuple, b: tuple) -> tuple:
    """Row-wise ``a × b`` of vectors given as component triples of (N,) arrays (cheaper than np.cross)."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _heading_change(c_yaw: np.ndarray, s_yaw: np.ndarray, u1: tuple, u2: tuple) -> np.ndarray:
    """:func:`heading_change_of_tilt` from the heading's cos/sin and the two thrust axes (triples)."""
    x = _cross((-s_yaw, c_yaw, 0.0), (-u1[0], -u1[1], -u1[2]))  # y_C × z_b, not normalised
    k = _cross(u1, u2)
    c = u1[0] * u2[0] + u1[1] * u2[1] + u1[2] * u2[2]
    kx = _cross(k, x)
    f = (k[0] * x[0] + k[1] * x[1] + k[2] * x[2]) / np.maximum(1.0 + c, 1e-12)
    x2_n = x[0] * c + kx[0] + k[0] * f
    x2_e = x[1] * c + kx[1] + k[1] * f
    # the rotated x's heading relative to ψ: atan2(x' · (−sin ψ, cos ψ), x' · (cos ψ, sin ψ))
    return np.arctan2(x2_e * c_yaw - x2_n * s_yaw, x2_n * c_yaw + x2_e * s_yaw)


def heading_change_of_tilt(yaw_rad: np.ndarray, tilt_from_rad: np.ndarray,
                           tilt_to_rad: np.ndarray) -> np.ndarray:
    """The heading change (rad, (N,)) when the attitude of heading ψ and thrust axis ``u₁ = u(θ_from)``
    rotates along the shortest arc to ``u₂ = u(θ_to)`` (roll and pitch rates only, no body yaw rate).

    The attitude is PX4's body-z-to-attitude construction: body z = −u, body x = y_C × z_b / ‖·‖ with
    ``y_C = (−sin ψ, cos ψ, 0)`` (its horizontal projection points along ψ). The arc is the rotation
    about ``k = u₁ × u₂`` by the angle between them (Rodrigues, unnormalised:
    ``x' = x c + k × x + k (k·x)/(1 + c)``, ``c = u₁·u₂``); the result is
    ``wrap(atan2(x'_E, x'_N) − ψ)``. To first order it is the Euler kinematics with no body yaw rate,
    ``ψ̇ = q sin φ / cos θ``: zero in a pure pitch or a pure roll, first order when a rolled vehicle
    pitches (rolled 30°, 0.01 rad of pitch turns the heading by 0.005 rad).
    """
    return _heading_change(np.cos(yaw_rad), np.sin(yaw_rad), _axis(tilt_from_rad), _axis(tilt_to_rad))


def heading_changes_along(yaw_rad: np.ndarray, tilt_a_rad: np.ndarray, tilt_b_rad: np.ndarray,
                          tilt_c_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`heading_change_of_tilt` of a → b and of b → c, each axis computed once (the fleet's
    step: the tilt's change over the step, and the arc still to go to the setpoint)."""
    c_yaw, s_yaw = np.cos(yaw_rad), np.sin(yaw_rad)
    ub = _axis(tilt_b_rad)
    return (_heading_change(c_yaw, s_yaw, _axis(tilt_a_rad), ub),
            _heading_change(c_yaw, s_yaw, ub, _axis(tilt_c_rad)))


def slew(prev: np.ndarray, target: np.ndarray, max_step: np.ndarray) -> np.ndarray:
    """``prev`` moved towards ``target`` by at most ``max_step`` (per row, Euclidean)."""
    return prev + cap_norm(target - prev, max_step)

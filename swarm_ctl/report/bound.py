"""The physical bound of a course: how well a vehicle *could* hold its slot beside the target.

A vehicle that keeps a fixed slot ``p_q(t) + o`` beside the target must fly the target's own
velocity and acceleration.  A multirotor's horizontal thrust is bounded by its tilt limit,
``a_T ≤ g·tan(tilt_max)`` (PX4's MPC_TILTMAX_AIR, 45°: 9.8 m/s²), and spent against its drag
``d·v`` (SIH's airframe: d = SIH_KDV / SIH_MASS = 1.0 /s), so its level top speed is
``min(MPC_XY_VEL_MAX, a_T/d)`` (9.8 m/s; PX4 SITL flies 9.96) and what is left to accelerate with
shrinks with speed.  Where the target asks for more — a thrust ``‖a_q + d v_q‖ > a_T`` or a speed
beyond the top speed — no controller can hold the slot, and the slot error is the floor of the
range error a course allows.  :func:`slot_follower_error_m` measures that floor with a point mass
under those limits tracking the slot with full knowledge of the target (position, velocity and
acceleration, no estimation, no delay)::

    a_T = sat_{a_T,max}( a_q + k_v (v_q − v) + k_p (p_q − p) + d v ),   k_p = ω², k_v = 2ω   (ζ = 1)
    v ← sat_{v_max}(v + (a_T − d v) Δt),   p ← p + v Δt

It is exact (zero error) on a course within the limits, and the error it reports where the
limits bind is what a simple ideal follower reaches — an achievable level, so an upper estimate of
the true floor, not a proof of optimality.  The offset ``o`` does not matter (a rigid translation),
so one follower serves every vehicle.  Pure numpy, no I/O.
"""

from __future__ import annotations

import numpy as np

from swarm_ctl.errors import GeometryError

#: PX4 defaults: MPC_XY_VEL_MAX (m/s) and the horizontal thrust of MPC_TILTMAX_AIR's 45° (g·tan 45°,
#: m/s²), the limits an offboard velocity setpoint meets (docs/PX4.md); SIH's airframe drag (/s)
PX4_MAX_SPEED_XY_M_S = 12.0
PX4_MAX_THRUST_XY_M_S2 = 9.80665
SIH_DRAG_1_S = 1.0


def _sat(x: np.ndarray, limit: float) -> np.ndarray:
    """``x · min(1, limit/‖x‖)`` (the vector's norm capped at ``limit``)."""
    n = float(np.linalg.norm(x))
    return x if n <= limit or n == 0.0 else x * (limit / n)


def target_kinematics(t_s, pos_ned_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Horizontal ``(p, v, a)`` (T, 2) of a sampled target path by central differences (np.gradient)."""
    t = np.asarray(t_s, float)
    p = np.asarray(pos_ned_m, float)[:, :2]
    if t.ndim != 1 or t.size < 3 or p.shape[0] != t.size or not np.all(np.diff(t) > 0):
        raise GeometryError("the target path needs ≥ 3 samples at increasing times")
    v = np.gradient(p, t, axis=0)
    a = np.gradient(v, t, axis=0)
    return p, v, a


def slot_follower_error_m(
    t_s,
    pos_ned_m,
    max_speed_m_s: float = PX4_MAX_SPEED_XY_M_S,
    max_thrust_m_s2: float = PX4_MAX_THRUST_XY_M_S2,
    drag_1_s: float = SIH_DRAG_1_S,
    omega_rad_s: float = 2.0,
) -> np.ndarray:
    """Horizontal slot error ``‖p − p_q‖`` (T,) of the limited point mass (module docstring).

    ``t_s`` (T,) increasing, ``pos_ned_m`` (T, 3) the target's path; the follower starts on the
    slot with the target's velocity (capped at the top speed).
    """
    if not (max_speed_m_s > 0 and max_thrust_m_s2 > 0 and omega_rad_s > 0 and drag_1_s >= 0):
        raise GeometryError("speed, thrust and omega must be > 0, the drag >= 0")
    t = np.asarray(t_s, float)
    pq, vq, aq = target_kinematics(t, pos_ned_m)
    kp, kv = omega_rad_s**2, 2.0 * omega_rad_s
    v_top = top_speed_m_s(max_speed_m_s, max_thrust_m_s2, drag_1_s)
    p, v = pq[0].copy(), _sat(vq[0].copy(), v_top)
    err = np.zeros(t.size)
    for k in range(t.size - 1):
        dt = t[k + 1] - t[k]
        thrust = _sat(aq[k] + kv * (vq[k] - v) + kp * (pq[k] - p) + drag_1_s * v, max_thrust_m_s2)
        v = _sat(v + (thrust - drag_1_s * v) * dt, max_speed_m_s)
        p = p + v * dt
        err[k + 1] = float(np.linalg.norm(p - pq[k + 1]))
    return err


def top_speed_m_s(max_speed_m_s: float = PX4_MAX_SPEED_XY_M_S,
                  max_thrust_m_s2: float = PX4_MAX_THRUST_XY_M_S2,
                  drag_1_s: float = SIH_DRAG_1_S) -> float:
    """The level top speed ``min(v_max, a_T,max / d)`` (no drag: ``v_max``)."""
    return max_speed_m_s if drag_1_s <= 0 else min(max_speed_m_s, max_thrust_m_s2 / drag_1_s)


def exceeds_limits(
    t_s, pos_ned_m, max_speed_m_s: float = PX4_MAX_SPEED_XY_M_S,
    max_thrust_m_s2: float = PX4_MAX_THRUST_XY_M_S2, drag_1_s: float = SIH_DRAG_1_S,
) -> tuple[bool, float, float]:
    """``(exceeds, peak speed m/s, peak acceleration m/s²)`` of the target's horizontal path; it exceeds
    the limits where it is faster than the top speed or needs a thrust ``‖a + d v‖`` beyond the
    vehicle's (1 % slack: the path's differences are numerical)."""
    _, v, a = target_kinematics(t_s, pos_ned_m)
    vmax = float(np.linalg.norm(v, axis=1).max())
    amax = float(np.linalg.norm(a, axis=1).max())
    need = float(np.linalg.norm(a + drag_1_s * v, axis=1).max())
    v_top = top_speed_m_s(max_speed_m_s, max_thrust_m_s2, drag_1_s)
    over = vmax > 1.01 * v_top or need > 1.01 * max_thrust_m_s2
    return over, vmax, amax


__all__ = [
    "PX4_MAX_SPEED_XY_M_S",
    "PX4_MAX_THRUST_XY_M_S2",
    "SIH_DRAG_1_S",
    "exceeds_limits",
    "slot_follower_error_m",
    "target_kinematics",
    "top_speed_m_s",
]

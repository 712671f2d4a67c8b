"""The physical bound of a course: how well a vehicle *could* hold its slot beside the target.

A vehicle that keeps a fixed slot ``p_q(t) + o`` beside the target must fly the target's own
velocity and acceleration.  Where the target asks for more than the vehicle has — faster than its
``v_max`` (PX4's MPC_XY_VEL_MAX, 12 m/s) or harder than its ``a_max`` (MPC_ACC_HOR_MAX, 5 m/s²) —
no controller can hold the slot, and the slot error is the floor of the range error a course
allows.  :func:`slot_follower_error_m` measures that floor with a point mass under those limits
tracking the slot with full knowledge of the target (position, velocity and acceleration, no
estimation, no delay)::

    a = sat_{a_max}( a_q + k_v (v_q − v) + k_p (p_q − p) ),   k_p = ω², k_v = 2ω   (ζ = 1)
    v ← sat_{v_max}(v + a Δt),   p ← p + v Δt

It is exact (zero error) on a course within the limits, and the error it reports where the
limits bind is what a simple ideal follower reaches — an achievable level, so an upper estimate of
the true floor, not a proof of optimality.  The offset ``o`` does not matter (a rigid translation),
so one follower serves every vehicle.  Pure numpy, no I/O.
"""

from __future__ import annotations

import numpy as np

from swarm_ctl.errors import GeometryError

#: PX4 defaults: MPC_XY_VEL_MAX (m/s) and MPC_ACC_HOR_MAX (m/s²), the limits an offboard velocity
#: setpoint meets (docs/PX4.md)
PX4_MAX_SPEED_XY_M_S = 12.0
PX4_MAX_ACCEL_XY_M_S2 = 5.0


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
    max_accel_m_s2: float = PX4_MAX_ACCEL_XY_M_S2,
    omega_rad_s: float = 2.0,
) -> np.ndarray:
    """Horizontal slot error ``‖p − p_q‖`` (T,) of the limited point mass (module docstring).

    ``t_s`` (T,) increasing, ``pos_ned_m`` (T, 3) the target's path; the follower starts on the
    slot with the target's velocity (capped).
    """
    if not (max_speed_m_s > 0 and max_accel_m_s2 > 0 and omega_rad_s > 0):
        raise GeometryError("speed, acceleration and omega must be > 0")
    t = np.asarray(t_s, float)
    pq, vq, aq = target_kinematics(t, pos_ned_m)
    kp, kv = omega_rad_s**2, 2.0 * omega_rad_s
    p, v = pq[0].copy(), _sat(vq[0].copy(), max_speed_m_s)
    err = np.zeros(t.size)
    for k in range(t.size - 1):
        dt = t[k + 1] - t[k]
        a = _sat(aq[k] + kv * (vq[k] - v) + kp * (pq[k] - p), max_accel_m_s2)
        v = _sat(v + a * dt, max_speed_m_s)
        p = p + v * dt
        err[k + 1] = float(np.linalg.norm(p - pq[k + 1]))
    return err


def exceeds_limits(
    t_s, pos_ned_m, max_speed_m_s: float = PX4_MAX_SPEED_XY_M_S,
    max_accel_m_s2: float = PX4_MAX_ACCEL_XY_M_S2,
) -> tuple[bool, float, float]:
    """``(exceeds, peak speed m/s, peak acceleration m/s²)`` of the target's horizontal path."""
    _, v, a = target_kinematics(t_s, pos_ned_m)
    vmax = float(np.linalg.norm(v, axis=1).max())
    amax = float(np.linalg.norm(a, axis=1).max())
    return (vmax > max_speed_m_s or amax > max_accel_m_s2), vmax, amax


__all__ = [
    "PX4_MAX_ACCEL_XY_M_S2",
    "PX4_MAX_SPEED_XY_M_S",
    "exceeds_limits",
    "slot_follower_error_m",
    "target_kinematics",
]

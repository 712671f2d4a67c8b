"""Direction-preserving saturation and acceleration limiting of the actuated command.

The command is ``q̇ = [v_N, v_E, v_D (m/s), yaw_rate (rad/s), gimbal_pitch_rate (rad/s),
gimbal_yaw_rate (rad/s)]`` (NED; down positive, so ``v_D < 0`` climbs).

* horizontal speed: ``v_xy ← v_xy · min(1, v_xy_max / ‖v_xy‖)`` — the horizontal direction is kept;
* vertical speed: ``v_D ∈ [−v_up_max, +v_down_max]`` (PX4's MPC_Z_VEL_MAX_UP / _DN differ);
* yaw and gimbal rates: clipped symmetrically (sign kept);
* gimbal pitch rate additionally limited so the pitch stays inside ``[pitch_min, pitch_max]``
  after one step ``dt``;
* acceleration: ``Δv_xy ← Δv_xy · min(1, a_sp Δt / ‖Δv_xy‖)`` against the previous command
  (a rate limiter; the vertical axis is not acceleration-limited because PX4 has no separate
  parameter in :class:`~swarm_ctl.config.LimitsConfig`).  ``a_sp`` is the setpoint's slew limit
  (``LimitsConfig.setpoint_slew_m_s2``), not the vehicle's acceleration limit: PX4 limits the
  vehicle's acceleration itself (5–8 m/s² measured, docs/PX4.md) and its velocity loop lags the
  setpoint by ≈ 0.65 s, so a setpoint slewed at MPC_ACC_HOR_MAX arrives late twice — a mission
  slews at 20 m/s² (on the course suite's stop-and-go, range p95 5.1 → 2.6 m, docs/RESULTS.md).

Every function rejects non-finite input and bad shapes with :class:`~swarm_ctl.errors.GeometryError`
(a ``ValueError``); none ever returns NaN.
"""

from __future__ import annotations

import math

import numpy as np

from swarm_ctl.config import LimitsConfig
from swarm_ctl.errors import GeometryError


def _vec3(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape[-1:] != (3,):
        raise GeometryError(f"{name} must have shape (..., 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name} must be finite, got {value!r}")
    return arr


def _scalar(name: str, value, *, positive: bool = False, nonneg: bool = False) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise GeometryError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(x):
        raise GeometryError(f"{name} must be finite, got {value!r}")
    if positive and x <= 0:
        raise GeometryError(f"{name} must be > 0, got {x}")
    if nonneg and x < 0:
        raise GeometryError(f"{name} must be >= 0, got {x}")
    return x


def saturate_velocity(vel_ned_m_s, max_speed_xy_m_s: float, max_speed_up_m_s: float,
                      max_speed_down_m_s: float) -> np.ndarray:
    """Saturate an NED velocity (..., 3): horizontal norm ≤ ``max_speed_xy_m_s`` (direction kept),
    ``−max_speed_up_m_s ≤ v_D ≤ max_speed_down_m_s``.
    """
    v = _vec3("vel_ned_m_s", vel_ned_m_s).copy()
    vmax = _scalar("max_speed_xy_m_s", max_speed_xy_m_s, nonneg=True)
    up = _scalar("max_speed_up_m_s", max_speed_up_m_s, nonneg=True)
    down = _scalar("max_speed_down_m_s", max_speed_down_m_s, nonneg=True)
    # v_xy <- v_xy * min(1, vmax/|v_xy|)
    n = np.hypot(v[..., 0], v[..., 1])
    scale = np.where(n > vmax, vmax / np.maximum(n, max(vmax, 1e-300)), 1.0)
    v[..., 0] *= scale
    v[..., 1] *= scale
    v[..., 2] = np.clip(v[..., 2], -up, down)
    return v


def clip_rate(rate_rad_s, max_rate_rad_s: float):
    """``clip(rate, −max, +max)`` for a scalar or array (sign kept). Rejects NaN."""
    r = np.asarray(rate_rad_s, dtype=float)
    if not np.all(np.isfinite(r)):
        raise GeometryError(f"rate must be finite, got {rate_rad_s!r}")
    m = _scalar("max_rate_rad_s", max_rate_rad_s, nonneg=True)
    out = np.clip(r, -m, m)
    return float(out) if out.ndim == 0 else out


def limit_gimbal_pitch_rate(pitch_rad, rate_rad_s, pitch_min_rad: float, pitch_max_rad: float, dt_s: float):
    """Limit the pitch rate so that ``pitch + rate·dt`` stays inside ``[pitch_min, pitch_max]``.

    A pitch already outside the range may only move back towards it.
    """
    p = np.asarray(pitch_rad, dtype=float)
    r = np.asarray(rate_rad_s, dtype=float)
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(r))):
        raise GeometryError("pitch_rad and rate_rad_s must be finite")
    lo = _scalar("pitch_min_rad", pitch_min_rad)
    hi = _scalar("pitch_max_rad", pitch_max_rad)
    dt = _scalar("dt_s", dt_s, positive=True)
    if lo > hi:
        raise GeometryError(f"pitch_min_rad ({lo}) must be <= pitch_max_rad ({hi})")
    # (lo − p)/dt ≤ rate ≤ (hi − p)/dt, relaxed to include 0 so an out-of-range pitch may return
    rmin = np.minimum((lo - p) / dt, 0.0)
    rmax = np.maximum((hi - p) / dt, 0.0)
    out = np.clip(r, rmin, rmax)
    return float(out) if out.ndim == 0 else out


def limit_acceleration(vel_ned_m_s, prev_vel_ned_m_s, max_accel_xy_m_s2: float, dt_s: float) -> np.ndarray:
    """Rate limiter: ``Δv_xy ← Δv_xy · min(1, a_max·dt / ‖Δv_xy‖)``, ``Δv = v − v_prev`` (..., 3).

    The vertical component passes unchanged. If both velocities satisfy the speed limits, so does
    the result (the limited velocity lies on the segment between them, which is convex).
    """
    v = _vec3("vel_ned_m_s", vel_ned_m_s)
    v0 = _vec3("prev_vel_ned_m_s", prev_vel_ned_m_s)
    a = _scalar("max_accel_xy_m_s2", max_accel_xy_m_s2, nonneg=True)
    dt = _scalar("dt_s", dt_s, positive=True)
    dv = v - v0
    n = np.hypot(dv[..., 0], dv[..., 1])
    step = a * dt
    scale = np.where(n > step, step / np.maximum(n, max(step, 1e-300)), 1.0)
    out = v.copy()
    out[..., 0] = v0[..., 0] + dv[..., 0] * scale
    out[..., 1] = v0[..., 1] + dv[..., 1] * scale
    return out


def saturate_command(vel_ned_m_s, yaw_rate_rad_s: float, gimbal_pitch_rate_rad_s: float,
                     gimbal_yaw_rate_rad_s: float, limits: LimitsConfig, *,
                     gimbal_pitch_rad: float | None = None, dt_s: float | None = None,
                     prev_vel_ned_m_s=None) -> tuple[np.ndarray, float, float, float]:
    """Apply every limit of ``limits`` to one command; returns ``(vel, yaw_rate, pitch_rate, gyaw_rate)``.

    Speed saturation first, then (if ``prev_vel_ned_m_s`` and ``dt_s`` are given) the acceleration
    limiter against the (speed-saturated) previous command, then (if ``gimbal_pitch_rad`` and ``dt_s``
    are given) the gimbal pitch range.
    """
    v = _vec3("vel_ned_m_s", vel_ned_m_s)
    if v.shape != (3,):
        raise GeometryError(f"vel_ned_m_s must have shape (3,), got {v.shape}")
    rates = [_scalar(n, x) for n, x in (("yaw_rate_rad_s", yaw_rate_rad_s),
                                        ("gimbal_pitch_rate_rad_s", gimbal_pitch_rate_rad_s),
                                        ("gimbal_yaw_rate_rad_s", gimbal_yaw_rate_rad_s))]
    prev = None
    if prev_vel_ned_m_s is not None:
        prev = _vec3("prev_vel_ned_m_s", prev_vel_ned_m_s)
        if prev.shape != (3,):
            raise GeometryError(f"prev_vel_ned_m_s must have shape (3,), got {prev.shape}")
    pitch = None if gimbal_pitch_rad is None else _scalar("gimbal_pitch_rad", gimbal_pitch_rad)
    dt = None if dt_s is None else _scalar("dt_s", dt_s, positive=True)
    return saturate_unchecked(v, rates[0], rates[1], rates[2], limits, pitch, dt, prev)


def saturate_unchecked(v: np.ndarray, yaw_rate: float, pitch_rate: float, gyaw_rate: float,
                       limits: LimitsConfig, pitch: float | None, dt: float | None,
                       prev: np.ndarray | None) -> tuple[np.ndarray, float, float, float]:
    """:func:`saturate_command` without input checks (finite floats and (3,) arrays assumed) — the
    controller's hot path."""
    vmax, up, down = limits.max_speed_xy_m_s, limits.max_speed_up_m_s, limits.max_speed_down_m_s

    def speed(vn: float, ve: float, vd: float) -> tuple[float, float, float]:
        n = math.hypot(vn, ve)
        if n > vmax:
            vn, ve = vn * vmax / n, ve * vmax / n
        return vn, ve, min(max(vd, -up), down)

    vn, ve, vd = speed(float(v[0]), float(v[1]), float(v[2]))
    if prev is not None and dt is not None:
        pn, pe, _ = speed(float(prev[0]), float(prev[1]), float(prev[2]))
        dn, de = vn - pn, ve - pe
        n = math.hypot(dn, de)
        step = limits.setpoint_slew_m_s2 * dt
        if n > step:
            vn, ve = pn + dn * step / n, pe + de * step / n
    ymax, gmax = limits.max_yaw_rate_rad_s, limits.max_gimbal_rate_rad_s
    yaw = min(max(yaw_rate, -ymax), ymax)
    pr = min(max(pitch_rate, -gmax), gmax)
    gr = min(max(gyaw_rate, -gmax), gmax)
    if pitch is not None and dt is not None:
        lo, hi = math.radians(limits.gimbal_pitch_min_deg), math.radians(limits.gimbal_pitch_max_deg)
        pr = min(max(pr, min((lo - pitch) / dt, 0.0)), max((hi - pitch) / dt, 0.0))
    return np.array([vn, ve, vd]), float(yaw), float(pr), float(gr)


def smoothed_velocity(vel_ned_m_s, prev_vel_ned_m_s, dt_s: float, tau_s: float) -> np.ndarray:
    """First-order low-pass of the horizontal setpoint: ``v_xy ← v_prev,xy + Δt/(τ+Δt)·(v_xy − v_prev,xy)``.

    Against real PX4 (SIH): velocity-setpoint jitter at 0.25–0.9 Hz (estimate noise fed forward)
    makes the vehicle's roll/pitch oscillate at 30–40° of tilt, which turns the (Euler) heading —
    and with it the camera — by ψ̇ ≈ θ̇ tanφ / cosθ (measured corr 0.87). ``v_D`` passes unchanged.
    """
    v = np.array(vel_ned_m_s, float)
    a = dt_s / (tau_s + dt_s)
    prev = np.asarray(prev_vel_ned_m_s, float)
    v[:2] = prev[:2] + a * (v[:2] - prev[:2])
    return v


def with_horizontal(vel_ned_m_s: np.ndarray, xy_m_s: np.ndarray, max_speed_xy_m_s: float) -> np.ndarray:
    """A copy of ``vel_ned_m_s`` (3,) with its horizontal part replaced by ``xy_m_s`` (2,) capped at
    ``max_speed_xy_m_s``: ``v_xy = xy · min(1, v_max/‖xy‖)`` (direction kept); ``v_D`` unchanged.
    Unchecked: the callers check their inputs."""
    v = np.array(vel_ned_m_s, dtype=float)
    n = math.hypot(float(xy_m_s[0]), float(xy_m_s[1]))
    v[:2] = xy_m_s * min(1.0, max_speed_xy_m_s / n) if n > 0 else xy_m_s
    return v


def lag_compensated_velocity(vel_cmd_ned_m_s, vel_meas_ned_m_s, gain: float,
                             max_speed_xy_m_s: float) -> np.ndarray:
    """Horizontal velocity-error feedback for a lagging velocity loop (PX4's, seen from outside)::

        v_sp,xy = v_xy + k_v (v_xy − v_meas,xy),   ‖v_sp,xy‖ ≤ v_xy_max  (direction kept),  v_sp,z = v_z

    A first-order loop ``v̇ = (v_sp − v)/τ`` then follows ``v`` with the time constant ``τ/(1 + k_v)``;
    the setpoint returns to ``v`` as the vehicle catches up (no integrator, nothing to wind up).
    """
    v = _vec3("vel_cmd_ned_m_s", vel_cmd_ned_m_s).astype(float)
    vm = _vec3("vel_meas_ned_m_s", vel_meas_ned_m_s)
    k = _scalar("gain", gain, nonneg=True)
    vmax = _scalar("max_speed_xy_m_s", max_speed_xy_m_s, positive=True)
    return with_horizontal(v, v[:2] + k * (v[:2] - vm[:2]), vmax)

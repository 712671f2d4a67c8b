"""Velocity trim: a bounded, leaky integral of the velocity the vehicle falls short of.

PX4's velocity loop reaches a new speed in two parts: most of it within ≈ 0.5 s, the last third
over ≈ 6 s, while its velocity integrator builds the tilt that holds the new speed against drag
(measured on PX4 SITL, docs/PX4.md; the emulator's response model, sim_bridge.world.dynamics). A
vehicle holding a slot beside a target that changes speed therefore trails it by metres for
seconds. The trim closes that tail from outside, on what the vehicle reports::

    b ← b + Δt (k_b (v_want,xy − v_meas,xy) − b / τ_b),    ‖b‖ ≤ b_max
    v_sp,xy = v_xy + b,    ‖v_sp,xy‖ ≤ v_xy,max   (direction kept)

``v_want`` is the velocity the law asks for now (its setpoint without the trim), ``v_meas`` the
velocity the vehicle reports now (on the course loop, tools/bench_loop.py, this is ≈ 0.1 m better
than the previous step's setpoint: a little lead). The law itself keeps seeing its own previous
output, not the trimmed one (its acceleration limit would otherwise count the trim twice).

The leak ``τ_b`` makes the trim a low-passed proportional boost (DC gain ``k_b τ_b``) rather
than a pure integrator, so it cannot hold a setpoint offset against PX4's own integrator; it fades
as the vehicle catches up. ``b_max`` bounds what it can ever add: it is meant for tails, not for
the estimate's noise (with a larger bound the vehicle follows the estimate's velocity errors more
faithfully: on the wandering course 1.5 m/s gives 4.0 m range p95, 2.5 m/s 4.7 m,
tools/bench_loop.py). Pure numpy; the caller keeps ``b``.
"""

from __future__ import annotations

import math

import numpy as np

from swarm_ctl.errors import GeometryError


def _xy(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape[-1:] not in ((2,), (3,)):
        raise GeometryError(f"{name} must have shape (..., 2) or (..., 3), got {arr.shape}")
    return arr[..., :2]


def velocity_trim_update(trim_xy_m_s, want_vel_ned_m_s, meas_vel_ned_m_s, *, gain_1_s: float,
                         leak_s: float, max_m_s: float, dt_s: float) -> np.ndarray:
    """One step of ``b`` (module doc): the new trim (..., 2). A non-finite measured or wanted velocity
    (an autopilot's invalid estimate) lets the trim leak only."""
    if not (gain_1_s >= 0 and leak_s > 0 and max_m_s >= 0 and dt_s > 0):
        raise GeometryError("velocity trim: gain >= 0, leak > 0, bound >= 0 and dt > 0")
    b = _xy("trim_xy_m_s", trim_xy_m_s)
    if not np.all(np.isfinite(b)):
        raise GeometryError(f"trim_xy_m_s must be finite, got {trim_xy_m_s!r}")
    deficit = _xy("want_vel_ned_m_s", want_vel_ned_m_s) - _xy("meas_vel_ned_m_s", meas_vel_ned_m_s)
    deficit = np.where(np.isfinite(deficit).all(axis=-1, keepdims=True), deficit, 0.0)
    b = b + dt_s * (gain_1_s * deficit - b / leak_s)
    n = np.linalg.norm(b, axis=-1, keepdims=True)
    return b * np.minimum(1.0, max_m_s / np.maximum(n, 1e-12))


def trimmed_velocity(vel_ned_m_s, trim_xy_m_s, max_speed_xy_m_s: float) -> np.ndarray:
    """``v`` (3,) with ``b`` (2,) added to its horizontal part, capped at ``max_speed_xy_m_s``
    (direction kept); the vertical part is unchanged."""
    v = np.asarray(vel_ned_m_s, dtype=float).copy()
    xy = v[:2] + _xy("trim_xy_m_s", trim_xy_m_s)
    n = math.hypot(float(xy[0]), float(xy[1]))
    v[:2] = xy * min(1.0, max_speed_xy_m_s / n) if n > 0 else xy
    return v


class VelocityTrim:
    """The trim's state for one vehicle: :meth:`apply` each control step while tracking,
    :meth:`reset` when the law does not fly (hover, search, orbit, landing)."""

    def __init__(self, gain_1_s: float, leak_s: float, max_m_s: float) -> None:
        self.gain_1_s, self.leak_s, self.max_m_s = gain_1_s, leak_s, max_m_s
        self.trim_xy_m_s = np.zeros(2)

    @property
    def enabled(self) -> bool:
        return self.gain_1_s > 0 and self.max_m_s > 0

    def reset(self) -> None:
        self.trim_xy_m_s = np.zeros(2)

    def apply(self, vel_ned_m_s, meas_vel_ned_m_s, dt_s: float, max_speed_xy_m_s: float) -> np.ndarray:
        """The setpoint ``v + b`` for the law's ``vel_ned_m_s`` (3,), after updating ``b`` from it and
        the vehicle's ``meas_vel_ned_m_s`` (3,)."""
        if not self.enabled:
            return np.asarray(vel_ned_m_s, dtype=float)
        self.trim_xy_m_s = velocity_trim_update(
            self.trim_xy_m_s, vel_ned_m_s, meas_vel_ned_m_s, gain_1_s=self.gain_1_s,
            leak_s=self.leak_s, max_m_s=self.max_m_s, dt_s=dt_s)
        return trimmed_velocity(vel_ned_m_s, self.trim_xy_m_s, max_speed_xy_m_s)


__all__ = ["VelocityTrim", "trimmed_velocity", "velocity_trim_update"]

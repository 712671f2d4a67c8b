"""Velocity trim: a bounded, leaky integral of the velocity the vehicle falls short of.

PX4's velocity loop reaches a new speed in two parts: most of it within ≈ 0.5 s, the last third
over ≈ 6 s, while its velocity integrator builds the tilt that holds the new speed against drag
(measured on PX4 SITL, docs/PX4.md; the emulator's response model, sim_bridge.world.dynamics). A
vehicle holding a slot beside a target that changes speed therefore trails it by metres for
seconds. The trim closes that tail from outside, on what the vehicle reports::

    d_f ← d_f + (1 − e^{−Δt/τ_f}) (v_want,xy − v_meas,xy − d_f)      (τ_f = 0: d_f = the shortfall)
    b ← b + Δt (k_b d_f − b / τ_b),    ‖b‖ ≤ b_max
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

from swarm_ctl.control.mount import acts_on_mount
from swarm_ctl.control.saturation import with_horizontal
from swarm_ctl.errors import GeometryError


def _xy(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape[-1:] not in ((2,), (3,)):
        raise GeometryError(f"{name} must have shape (..., 2) or (..., 3), got {arr.shape}")
    return arr[..., :2]


def velocity_trim_update(trim_xy_m_s, deficit_xy_m_s, want_vel_ned_m_s, meas_vel_ned_m_s, *,
                         gain_1_s: float, leak_s: float, max_m_s: float, filter_s: float,
                         dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """One step of ``(b, d_f)`` (module doc): the new trim and low-passed shortfall (each (..., 2)).
    A non-finite measured or wanted velocity (an autopilot's invalid estimate) counts as no
    shortfall: the filter decays and the trim leaks."""
    if not (gain_1_s >= 0 and leak_s > 0 and max_m_s >= 0 and filter_s >= 0 and dt_s > 0):
        raise GeometryError("velocity trim: gain >= 0, leak > 0, bound >= 0, filter >= 0 and dt > 0")
    b, d_f = _xy("trim_xy_m_s", trim_xy_m_s), _xy("deficit_xy_m_s", deficit_xy_m_s)
    if not (np.all(np.isfinite(b)) and np.all(np.isfinite(d_f))):
        raise GeometryError(f"the trim's state must be finite, got {trim_xy_m_s!r}, {deficit_xy_m_s!r}")
    d = _xy("want_vel_ned_m_s", want_vel_ned_m_s) - _xy("meas_vel_ned_m_s", meas_vel_ned_m_s)
    d = np.where(np.isfinite(d).all(axis=-1, keepdims=True), d, 0.0)
    d_f = d if filter_s == 0 else d_f + (1.0 - math.exp(-dt_s / filter_s)) * (d - d_f)
    b = b + dt_s * (gain_1_s * d_f - b / leak_s)
    n = np.linalg.norm(b, axis=-1, keepdims=True)
    return b * np.minimum(1.0, max_m_s / np.maximum(n, 1e-12)), d_f


def trimmed_velocity(vel_ned_m_s, trim_xy_m_s, max_speed_xy_m_s: float) -> np.ndarray:
    """``v`` (3,) with ``b`` (2,) added to its horizontal part, capped at ``max_speed_xy_m_s``
    (direction kept); the vertical part is unchanged."""
    v = np.asarray(vel_ned_m_s, dtype=float)
    return with_horizontal(v, v[:2] + _xy("trim_xy_m_s", trim_xy_m_s), max_speed_xy_m_s)


class VelocityTrim:
    """The trim's state for one vehicle: :meth:`apply` each control step while tracking,
    :meth:`reset` when the law does not fly (hover, search, orbit, landing)."""

    def __init__(self, gain_1_s: float, leak_s: float, max_m_s: float, filter_s: float = 0.0, *,
                 fixed_camera: bool = False) -> None:
        self.gain_1_s, self.leak_s, self.max_m_s, self.filter_s = gain_1_s, leak_s, max_m_s, filter_s
        self.fixed_camera = fixed_camera  # the mount it was made for (VelocityTrim.from_config)
        self.trim_xy_m_s = np.zeros(2)
        self.deficit_xy_m_s = np.zeros(2)

    @classmethod
    def from_config(cls, control, *, fixed_camera: bool) -> VelocityTrim:
        """From a :class:`~swarm_ctl.config.ControlConfig`'s ``velocity_trim_*`` fields, for a vehicle
        whose camera is fixed (else a gimbal): off where ``velocity_trim_mounts`` leaves the mount out."""
        on = acts_on_mount(control.velocity_trim_mounts, fixed_camera)
        return cls(control.velocity_trim_gain_1_s if on else 0.0, control.velocity_trim_leak_s,
                   control.velocity_trim_max_m_s, control.velocity_trim_filter_s, fixed_camera=fixed_camera)

    @property
    def enabled(self) -> bool:
        return self.gain_1_s > 0 and self.max_m_s > 0

    def reset(self) -> None:
        self.trim_xy_m_s = np.zeros(2)
        self.deficit_xy_m_s = np.zeros(2)

    def apply(self, vel_ned_m_s, meas_vel_ned_m_s, dt_s: float, max_speed_xy_m_s: float) -> np.ndarray:
        """The setpoint ``v + b`` for the law's ``vel_ned_m_s`` (3,), after updating ``b`` from it and
        the vehicle's ``meas_vel_ned_m_s`` (3,)."""
        if not self.enabled:
            return np.asarray(vel_ned_m_s, dtype=float)
        self.trim_xy_m_s, self.deficit_xy_m_s = velocity_trim_update(
            self.trim_xy_m_s, self.deficit_xy_m_s, vel_ned_m_s, meas_vel_ned_m_s,
            gain_1_s=self.gain_1_s, leak_s=self.leak_s, max_m_s=self.max_m_s, filter_s=self.filter_s,
            dt_s=dt_s)
        return trimmed_velocity(vel_ned_m_s, self.trim_xy_m_s, max_speed_xy_m_s)


__all__ = ["VelocityTrim", "trimmed_velocity", "velocity_trim_update"]

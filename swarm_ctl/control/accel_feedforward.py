"""Acceleration feed-forward: what a velocity setpoint needs beyond PX4's velocity loop, sent with it.

PX4's multicopter velocity loop adds a setpoint's acceleration to its PID output (``acc_sp =
a_ff + P e + I − D v̇``, mc_pos_control). Two parts are sent:

* **The drag.** Without it, the thrust that holds a speed against drag comes from the loop's
  integrator, slowly: on PX4 SITL's airframe (SIH, linear drag ≈ 1 m/s² per m/s) an 8 m/s step
  reaches 5.96 m/s after 2 s and 7.50 after 12 s. Sending the drag with the setpoint removes that
  tail (7.63 m/s after 2 s, 7.91 after 3 s; docs/PX4.md).
* **The setpoint's own rate of change** (the lead). A P loop (MPC_XY_VEL_P_ACC 1.8 /s) behind a
  latency and an attitude loop trails a changing setpoint by ≈ 0.6 s; PX4's own flight tasks send the
  derivative of the velocity trajectory they fly as its acceleration for that reason. The law's
  setpoint changes as the target does (its velocity is fed forward), so its derivative is the
  target's manoeuvre, reaching the vehicle without waiting for the velocity error to build.

::

    v_f ← v_f + (1 − e^{−Δt/τ}) (v_sp,xy − v_f)           (τ = 0: v_f = v_sp,xy)
    v_a ← v_a + (1 − e^{−Δt/τ_a}) (v_sp,xy − v_a)         (τ_a = 0: v_a = v_sp,xy)
    a_lead  = sat_{a_lead}( κ · (v_a − v_a,prev)/Δt )
    a_ff,xy = sat_{a_max}( d · v_f + a_lead )        (sat: the norm capped, direction kept; a_ff,z not sent)

``d`` (m/s² per m/s) is the airframe's linear drag: fly level at a steady speed ``v`` and read
the tilt ``θ``: ``d = g tan θ / v`` (SIH: 38° at 7.5 m/s, d ≈ 1.0). Too large a ``d`` makes the
vehicle overshoot each new speed until PX4's integrator takes the excess back; 0 sends no drag.
``κ`` (0 = none, 1 = the whole derivative) scales the lead; its low-pass ``τ_a`` keeps the
setpoint's step-to-step jitter (detection noise through the target's velocity estimate) out of the
derivative, the drag's low-pass ``τ`` out of the thrust (the drag is a slow thing). ``a_lead``
bounds the lead to what a tracked target does (a car: ≤ 3 m/s²): an autopilot keeps applying the
last setpoint's acceleration until the next, so a stream that stalls (a busy companion computer)
must not leave a large one behind — PX4's velocity loop settles a held feed-forward ``a`` at
``a / MPC_XY_VEL_P_ACC`` (1.8 /s) beyond the setpoint. ``a_max`` keeps the whole request within
what the tilt limit can give (PX4's MPC_TILTMAX_AIR 45°: g tan 45° ≈ 9.8 m/s²).
A stream that pauses for longer than ``max_gap_s`` (or whose time goes back) restarts: no
derivative is taken across the gap. Pure numpy; the caller keeps one :class:`AccelFeedforward` per
setpoint stream.
"""

from __future__ import annotations

import math

import numpy as np

from swarm_ctl.control.mount import acts_on_mount
from swarm_ctl.errors import GeometryError


def _capped(a: np.ndarray, max_m_s2: float) -> np.ndarray:
    """``a · min(1, a_max/‖a‖)`` over the last axis (direction kept)."""
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    return a * np.minimum(1.0, max_m_s2 / np.maximum(n, 1e-12))


def drag_feedforward_ne_m_s2(vel_ned_m_s, drag_1_s: float, max_m_s2: float) -> np.ndarray:
    """``a_ff,xy = d · v_xy`` capped at ``max_m_s2`` (direction kept), shape (..., 2), for
    ``vel_ned_m_s`` (..., 2) or (..., 3). Raises :class:`GeometryError` on a non-finite velocity or
    negative ``drag_1_s`` / ``max_m_s2``."""
    if not (drag_1_s >= 0 and max_m_s2 >= 0):
        raise GeometryError(f"drag feed-forward: drag >= 0 and bound >= 0, got {drag_1_s!r}, {max_m_s2!r}")
    v = np.asarray(vel_ned_m_s, dtype=float)
    if v.shape[-1:] not in ((2,), (3,)):
        raise GeometryError(f"vel_ned_m_s must have shape (..., 2) or (..., 3), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise GeometryError(f"vel_ned_m_s must be finite, got {vel_ned_m_s!r}")
    return _capped(drag_1_s * v[..., :2], max_m_s2)


def _low_pass(prev: np.ndarray | None, v: np.ndarray, dt_s: float, tau_s: float) -> np.ndarray:
    """``y ← y + (1 − e^{−Δt/τ})(v − y)``; ``v`` itself on the first sample or for τ = 0."""
    if prev is None or tau_s == 0:
        return v.copy()
    return prev + (1.0 - math.exp(-max(dt_s, 0.0) / tau_s)) * (v - prev)


class AccelFeedforward:
    """The feed-forward of one vehicle's setpoint stream: :meth:`acceleration` per setpoint sent,
    :meth:`reset` when the stream restarts (``None`` from :meth:`acceleration` when off)."""

    def __init__(self, drag_1_s: float, max_m_s2: float, filter_s: float = 0.0, *,
                 lead_gain: float = 0.0, lead_filter_s: float = 0.0, lead_max_m_s2: float = math.inf,
                 max_gap_s: float = math.inf, fixed_camera: bool = False) -> None:
        if not (all(math.isfinite(x) and x >= 0 for x in (drag_1_s, max_m_s2, filter_s, lead_gain,
                                                          lead_filter_s)) and lead_max_m_s2 >= 0
                and max_gap_s > 0):
            raise GeometryError("acceleration feed-forward: drag, bound, gain and filters must be >= 0")
        self.drag_1_s, self.max_m_s2, self.filter_s = drag_1_s, max_m_s2, filter_s
        self.lead_gain, self.lead_filter_s, self.lead_max_m_s2 = lead_gain, lead_filter_s, lead_max_m_s2
        self.max_gap_s = max_gap_s
        self.fixed_camera = fixed_camera  # the mount it was made for (AccelFeedforward.from_config)
        self._v_f: np.ndarray | None = None
        self._v_a: np.ndarray | None = None

    @classmethod
    def from_config(cls, control, *, fixed_camera: bool = False) -> AccelFeedforward:
        """From a core config's ``control`` section (``drag_feedforward_*``, ``lead_feedforward_*``), for
        a vehicle whose camera is fixed (else a gimbal): off where ``drag_feedforward_mounts`` leaves the
        mount out; a pause of more than three control periods restarts it."""
        on = acts_on_mount(control.drag_feedforward_mounts, fixed_camera)
        return cls(control.drag_feedforward_1_s if on else 0.0, control.drag_feedforward_max_m_s2,
                   control.drag_feedforward_filter_s,
                   lead_gain=control.lead_feedforward_gain if on else 0.0,
                   lead_filter_s=control.lead_feedforward_filter_s,
                   lead_max_m_s2=control.lead_feedforward_max_m_s2, max_gap_s=3.0 * control.dt_s,
                   fixed_camera=fixed_camera)

    @property
    def enabled(self) -> bool:
        return self.drag_1_s > 0 or self.lead_gain > 0

    def reset(self) -> None:
        self._v_f = self._v_a = None

    def acceleration(self, vel_ned_m_s, dt_s: float) -> np.ndarray | None:
        """The horizontal feed-forward (2,) for the setpoint ``vel_ned_m_s`` sent now, ``dt_s`` after
        the previous one (the lead is zero on a stream's first setpoint); ``None`` when off."""
        if not self.enabled:
            return None
        v = np.asarray(vel_ned_m_s, dtype=float)[:2]
        if not np.all(np.isfinite(v)):
            raise GeometryError(f"vel_ned_m_s must be finite, got {vel_ned_m_s!r}")
        if not 0 < dt_s <= self.max_gap_s:
            self.reset()
        self._v_f = _low_pass(self._v_f, v, dt_s, self.filter_s)
        a = self.drag_1_s * self._v_f
        if self.lead_gain > 0:
            prev = self._v_a
            self._v_a = _low_pass(prev, v, dt_s, self.lead_filter_s)
            if prev is not None:
                a = a + _capped(self.lead_gain * (self._v_a - prev) / dt_s, self.lead_max_m_s2)
        return _capped(a, self.max_m_s2)

"""Drag feed-forward: the thrust a velocity setpoint needs against drag, sent as its acceleration.

PX4's multicopter velocity loop adds a setpoint's acceleration to its PID output (``acc_sp =
a_ff + P e + I − D v̇``, mc_pos_control). Without one, the thrust that holds a speed against drag
comes from the loop's integrator, slowly: on PX4 SITL's airframe (SIH, linear drag ≈ 1 m/s² per
m/s) an 8 m/s step reaches 5.96 m/s after 2 s and 7.50 after 12 s. Sending the drag with the
setpoint removes that tail (7.63 m/s after 2 s, 7.91 after 3 s; docs/PX4.md)::

    v_f ← v_f + (1 − e^{−Δt/τ}) (v_sp,xy − v_f)      (τ = 0: v_f = v_sp,xy)
    a_ff,xy = d · v_f,    ‖a_ff,xy‖ ≤ a_max              (direction kept; a_ff,z not sent)

``d`` (m/s² per m/s) is the airframe's linear drag: fly level at a steady speed ``v`` and read
the tilt ``θ``: ``d = g tan θ / v`` (SIH: 38° at 7.5 m/s, d ≈ 1.0). Too large a ``d`` makes the
vehicle overshoot each new speed until PX4's integrator takes the excess back; 0 sends no
feed-forward. ``a_max`` keeps the request within what the tilt limit can give (PX4's
MPC_TILTMAX_AIR 45°: g tan 45° ≈ 9.8 m/s²). The optional low-pass ``τ`` keeps the setpoint's
fast jitter out of the thrust (the drag is a slow thing). Pure numpy; the caller keeps ``v_f``.
"""

from __future__ import annotations

import math

import numpy as np

from swarm_ctl.control.mount import acts_on_mount
from swarm_ctl.errors import GeometryError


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
    a = drag_1_s * v[..., :2]
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    return a * np.minimum(1.0, max_m_s2 / np.maximum(n, 1e-12))


class DragFeedforward:
    """The feed-forward of one vehicle's setpoint stream: :meth:`acceleration` per setpoint sent,
    :meth:`reset` when the stream restarts (``None`` from :meth:`acceleration` when off)."""

    def __init__(self, drag_1_s: float, max_m_s2: float, filter_s: float = 0.0, *,
                 fixed_camera: bool = False) -> None:
        if not (math.isfinite(drag_1_s) and drag_1_s >= 0 and max_m_s2 >= 0 and filter_s >= 0):
            raise GeometryError("drag feed-forward: drag >= 0, bound >= 0 and filter >= 0")
        self.drag_1_s, self.max_m_s2, self.filter_s = drag_1_s, max_m_s2, filter_s
        self.fixed_camera = fixed_camera  # the mount it was made for (DragFeedforward.from_config)
        self._v_f: np.ndarray | None = None

    @classmethod
    def from_config(cls, control, *, fixed_camera: bool = False) -> DragFeedforward:
        """From a core config's ``control`` section (``drag_feedforward_*``), for a vehicle whose camera
        is fixed (else a gimbal): off where ``drag_feedforward_mounts`` leaves the mount out."""
        on = acts_on_mount(control.drag_feedforward_mounts, fixed_camera)
        return cls(control.drag_feedforward_1_s if on else 0.0, control.drag_feedforward_max_m_s2,
                   control.drag_feedforward_filter_s, fixed_camera=fixed_camera)

    @property
    def enabled(self) -> bool:
        return self.drag_1_s > 0

    def reset(self) -> None:
        self._v_f = None

    def acceleration(self, vel_ned_m_s, dt_s: float) -> np.ndarray | None:
        """The horizontal feed-forward (2,) for the setpoint ``vel_ned_m_s`` sent now, ``dt_s`` after
        the previous one; ``None`` when off."""
        if not self.enabled:
            return None
        v = np.asarray(vel_ned_m_s, dtype=float)[:2]
        if not np.all(np.isfinite(v)):
            raise GeometryError(f"vel_ned_m_s must be finite, got {vel_ned_m_s!r}")
        if self._v_f is None or self.filter_s == 0:
            self._v_f = v.copy()
        else:
            self._v_f = self._v_f + (1.0 - math.exp(-max(dt_s, 0.0) / self.filter_s)) * (v - self._v_f)
        return drag_feedforward_ne_m_s2(self._v_f, self.drag_1_s, self.max_m_s2)

"""The yaw setpoint sent to the autopilot when the yaw *angle* is commanded (``control.yaw_setpoint: angle``).

The control law outputs a yaw rate ψ̇ (IBVS centring + feed-forward). Sent as a rate alone, PX4 sets
its yaw setpoint to the current heading every cycle (``PositionControl``: yaw NaN → ψ_sp = ψ), so
whatever turns the heading besides the rate loop — the 0.3 s lag of the yaw-rate loop, the yaw that
roll/pitch motion couples in at 30–40° of tilt — is never corrected by PX4, only by the 10 Hz image
loop. Sent as the *integral* of that rate plus the rate as feed-forward (type_mask 0x01C7), PX4's own
attitude loop holds the heading the law asked for::

    ψ_sp(k) = clamp(ψ_sp(k−1) + ψ̇(k) Δt_k, ψ(k) ± b)      (started at ψ_sp = ψ(k))
    sent:   yaw = ψ_sp(k) + ψ̇(k) Δt_next/2,  yaw_rate = ψ̇(k)

(the half-step lead centres PX4's fixed angle setpoint on the interval until the next one; the
clamp ``b`` keeps the setpoint near the measured heading so a vehicle that cannot follow — rate
limit, a wind-up, a mode change — never accumulates a backlog).
"""

from __future__ import annotations

import math

import numpy as np

from swarm_ctl.geometry.frames import wrap_pi

#: A pause longer than this (s) between two setpoints re-anchors the integrated yaw on the measured one.
REANCHOR_AFTER_S = 1.0


def yaw_setpoint_step(prev_sp_rad: float | None, yaw_rad: float, yaw_rate_rad_s: float, dt_s: float,
                      max_lead_rad: float) -> float:
    """``ψ_sp(k) = clamp(ψ_sp(k−1) + ψ̇ Δt, ψ ± b)`` wrapped to [−π, π); ``prev_sp_rad`` None → ψ.

    ``dt_s`` the time since the previous setpoint (≥ 0), ``max_lead_rad`` = b > 0. All inputs finite.
    """
    if prev_sp_rad is None:
        return float(wrap_pi(yaw_rad))
    sp = prev_sp_rad + yaw_rate_rad_s * max(dt_s, 0.0)
    d = float(wrap_pi(sp - yaw_rad))
    d = min(max(d, -max_lead_rad), max_lead_rad)
    return float(wrap_pi(yaw_rad + d))


def yaw_setpoint_sent(sp_rad: float, yaw_rate_rad_s: float, dt_s: float) -> float:
    """The yaw angle on the wire: ``ψ_sp + ψ̇ Δt/2`` (the middle of the interval it is held for)."""
    return float(wrap_pi(sp_rad + 0.5 * yaw_rate_rad_s * dt_s))


def heading_follow_rate(yaw_rate_rad_s, camera_yaw_rad, vehicle_yaw_rad, gain_1_s: float,
                        max_rate_rad_s):
    """Yaw-locked gimbal: the vehicle's yaw rate that lets its heading follow the camera,
    ``clip(ψ̇ + k wrap(ψ_cam − ψ), ±ψ̇_max)`` (numbers or arrays), so the gimbal stays near the middle
    of its yaw range."""
    d = wrap_pi(np.asarray(camera_yaw_rad, float) - vehicle_yaw_rad)
    return np.clip(yaw_rate_rad_s + gain_1_s * d, -max_rate_rad_s, max_rate_rad_s)


class IntegratedYaw:
    """ψ_sp carried from one setpoint to the next (explicit times): :func:`yaw_setpoint_step` from the
    previous one, re-anchored on the measured yaw after a pause (> :data:`REANCHOR_AFTER_S`, or time
    running back) and after :meth:`reset`; :meth:`step` returns the angle to send
    (:func:`yaw_setpoint_sent`)."""

    def __init__(self, max_lead_rad: float) -> None:
        self.max_lead_rad = max_lead_rad
        self.sp_rad: float | None = None
        self._t_s = -math.inf

    def reset(self) -> None:
        self.sp_rad = None

    def step(self, t_s: float, yaw_rad: float, yaw_rate_rad_s: float, dt_next_s: float) -> float:
        gap = t_s - self._t_s
        prev = self.sp_rad if 0.0 <= gap <= REANCHOR_AFTER_S else None
        self.sp_rad = yaw_setpoint_step(prev, yaw_rad, yaw_rate_rad_s, gap, self.max_lead_rad)
        self._t_s = t_s
        return yaw_setpoint_sent(self.sp_rad, yaw_rate_rad_s, dt_next_s)


__all__ = ["REANCHOR_AFTER_S", "IntegratedYaw", "heading_follow_rate", "yaw_setpoint_sent",
           "yaw_setpoint_step"]

"""The agent's setpoint stream: what goes out with each velocity setpoint it sends.

One ``SET_POSITION_TARGET_LOCAL_NED`` per control tick (:meth:`SetpointStream.send`): the NED velocity
and yaw rate the law and the safety layer chose, with

* ``control.yaw_setpoint: angle`` — the integrated yaw rate as the yaw angle, the rate as its
  feed-forward (:class:`swarm_ctl.control.yaw.IntegratedYaw`);
* the acceleration feed-forward — the drag and the setpoint's rate of change
  (:class:`swarm_ctl.control.accel_feedforward.AccelFeedforward`), for the camera mount it is
  configured for; its interval is the vehicle time between setpoints, so a paused stream restarts it.
"""

from __future__ import annotations

import math

import numpy as np

from swarm_ctl.config import ControlConfig
from swarm_ctl.control.accel_feedforward import AccelFeedforward
from swarm_ctl.control.yaw import IntegratedYaw


class SetpointStream:
    """The velocity setpoints of one vehicle's link (``link.send_velocity_ned``)."""

    def __init__(self, control: ControlConfig, link, dt_s: float) -> None:
        self.control, self.link, self.dt_s = control, link, dt_s
        self._yaw = IntegratedYaw(math.radians(control.yaw_setpoint_max_lead_deg))
        self._accel_ff = AccelFeedforward.from_config(control)
        self._t_s: float | None = None  # vehicle time of the last setpoint sent
        #: the acceleration feed-forward sent with the last setpoint (None when off)
        self.last_accel_ff_ne_m_s2: np.ndarray | None = None

    def send(self, t_s: float, vel_ned_m_s, yaw_rate_rad_s: float, *, fixed_camera: bool) -> None:
        """Send the setpoint at vehicle time ``t_s`` for a vehicle whose camera is fixed or not (the
        mount may resolve late, ``camera.mount: auto``). Raises what the link raises."""
        if self._accel_ff.fixed_camera != fixed_camera:
            self._accel_ff = AccelFeedforward.from_config(self.control, fixed_camera=fixed_camera)
        dt = math.inf if self._t_s is None else t_s - self._t_s  # inf: a new stream
        self._t_s = t_s
        acc = self.last_accel_ff_ne_m_s2 = self._accel_ff.acceleration(vel_ned_m_s, dt)
        yaw = self.link.state.yaw_rad
        if self.control.yaw_setpoint != "angle" or yaw is None or not math.isfinite(yaw_rate_rad_s):
            self._yaw.reset()
            self.link.send_velocity_ned(vel_ned_m_s, yaw_rate_rad_s, None, acc)
            return
        yaw_sent = self._yaw.step(t_s, float(yaw), yaw_rate_rad_s, self.dt_s)
        self.link.send_velocity_ned(vel_ned_m_s, yaw_rate_rad_s, yaw_sent, acc)

"""Gimbal manager setpoints: GIMBAL_MANAGER_SET_PITCHYAW and GIMBAL_MANAGER_SET_ATTITUDE.

:class:`Gimbal` is the link's gimbal part; both messages go to ``config.gimbal_manager_component_id``
(PX4 runs the gimbal manager in the autopilot, component 1). NaN is sent only where the spec
defines it as "ignore" (the pitch/yaw fields); infinite values raise ``ValueError``. The gimbal's
reported attitude (GIMBAL_DEVICE_ATTITUDE_STATUS) is mirrored by :mod:`.telemetry`.
"""

from __future__ import annotations

import math

from swarm_ctl.link import codec
from swarm_ctl.link.core import LinkCore


class Gimbal:
    """The gimbal part of ``core``'s link."""

    def __init__(self, core: LinkCore) -> None:
        self._core = core

    def send_pitch_yaw(self, pitch_rad: float, yaw_rad: float, pitch_rate_rad_s: float = math.nan,
                       yaw_rate_rad_s: float = math.nan, *, yaw_in_earth_frame: bool = True) -> None:
        """GIMBAL_MANAGER_SET_PITCHYAW to the gimbal manager (rad, rad/s; NaN = ignore that field).

        Pitch < 0 looks down; yaw is earth-frame (from north) unless ``yaw_in_earth_frame`` is
        False. Infinite values (or all NaN) raise ``ValueError``.
        """
        core = self._core
        core._check_fault()
        core._send(codec.gimbal_pitch_yaw_message(
            pitch_rad, yaw_rad, pitch_rate_rad_s, yaw_rate_rad_s, target_system=core.target_system,
            target_component=core.config.gimbal_manager_component_id, yaw_in_earth_frame=yaw_in_earth_frame))

    def send_attitude(self, pitch_rad: float, yaw_rad: float = 0.0, pitch_rate_rad_s: float = math.nan, *,
                      yaw_in_earth_frame: bool = False) -> None:
        """GIMBAL_MANAGER_SET_ATTITUDE to the gimbal manager (what real PX4 acts on; yaw relative to the
        heading unless ``yaw_in_earth_frame``). Non-finite angles raise ``ValueError``."""
        core = self._core
        core._check_fault()
        core._send(codec.gimbal_attitude_message(
            pitch_rad, yaw_rad, pitch_rate_rad_s, target_system=core.target_system,
            target_component=core.config.gimbal_manager_component_id, yaw_in_earth_frame=yaw_in_earth_frame))

"""What the camera bridge knows of one external autopilot: pose, gimbal, links (:class:`ExternalVehicle`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim_bridge.bridge.gimbal_device import GimbalDevice, wrap_pi
from swarm_ctl.geometry.frames import euler_zyx_from_rot, rot_from_quat_wxyz
from swarm_ctl.wire.udp import Address, MavlinkEndpoint

#: a pose / attitude older than this (bridge seconds) is not used
STALE_S = 0.5


@dataclass
class ExternalVehicle:
    """What the bridge knows of one external autopilot (times on the bridge clock, seconds)."""

    system_id: int
    endpoint: MavlinkEndpoint
    address: Address
    pos_ned_m: np.ndarray | None = None
    pos_time_s: float = -math.inf
    pos_from_global: bool = False
    yaw_rad: float = 0.0
    att_time_s: float = -math.inf
    gimbal_q_wxyz: np.ndarray | None = None
    gimbal_earth_yaw: bool = True
    gimbal_time_s: float = -math.inf
    offboard: bool = False
    sent: int = 0
    stats: dict[str, int] = field(default_factory=dict)
    gimbal: GimbalDevice | None = None
    stream_acks: int = 0
    next_stream_request_s: float = 0.0
    gimbal_endpoint: MavlinkEndpoint | None = None
    gimbal_address: Address | None = None

    def camera_attitude(self, now_s: float, default_pitch_rad: float) -> tuple[float, float]:
        """Earth-frame (yaw, pitch) of the camera.

        With the bridge's own gimbal device: that device's (slew-limited) state.  Else a reported
        gimbal (GIMBAL_DEVICE_ATTITUDE_STATUS) if fresh, else a levelled fixed mount looking along
        the vehicle heading at ``default_pitch_rad``.
        """
        if self.gimbal is not None:
            if now_s - self.att_time_s < STALE_S:  # the freshest heading: ATTITUDE, not the device's copy
                return wrap_pi(self.yaw_rad + self.gimbal.yaw_rel_rad), self.gimbal.pitch_rad
            return self.gimbal.camera_attitude()
        if self.gimbal_q_wxyz is not None and now_s - self.gimbal_time_s < STALE_S:
            yaw, pitch, _ = euler_zyx_from_rot(rot_from_quat_wxyz(self.gimbal_q_wxyz))
            if not self.gimbal_earth_yaw:
                yaw = yaw + self.yaw_rad
            return float(yaw), float(pitch)
        return self.yaw_rad, default_pitch_rad


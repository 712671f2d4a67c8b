"""Per-vehicle builders of the gimbal manager / device messages (``msgid -> (class, args)``, see
:mod:`sim_bridge.mavlink.builders`): the autopilot is the gimbal manager and, as PX4 with a
non-MAVLink gimbal, the device."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.mavlink.fields import quat_wxyz_zyx, tb_ms
from sim_bridge.mavlink.msgids import (
    GIMBAL_DEVICE_ATTITUDE_STATUS,
    GIMBAL_MANAGER_INFORMATION,
    GIMBAL_MANAGER_STATUS,
)

M = mavlink2

def _gimbal_device_attitude_status(v, t):
    f, i = v.fleet, v.i
    q = quat_wxyz_zyx(float(f.gimbal_yaw_rad[i]), float(f.gimbal_pitch_rad[i]), 0.0)
    flags = M.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME | (
        M.GIMBAL_DEVICE_FLAGS_YAW_LOCK if f.gimbal_yaw_lock[i] else 0
    )
    delta_yaw = float((f.gimbal_yaw_rad[i] - f.yaw_rad[i] + math.pi) % (2 * math.pi) - math.pi)
    return M.MAVLink_gimbal_device_attitude_status_message, (
        0,
        0,
        tb_ms(v, t),
        flags,
        list(q),
        math.nan,
        math.nan,
        math.nan,
        0,
        delta_yaw,
        math.nan,
        v.gimbal_device_id,
    )


_GIMBAL_CAPS = (
    M.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS
    | M.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_LOCK
    | M.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS
    | M.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_FOLLOW
    | M.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_LOCK
    | M.GIMBAL_MANAGER_CAP_FLAGS_SUPPORTS_INFINITE_YAW
    | M.GIMBAL_MANAGER_CAP_FLAGS_SUPPORTS_YAW_IN_EARTH_FRAME
)


def _gimbal_manager_information(v, t):
    f, i = v.fleet, v.i
    return M.MAVLink_gimbal_manager_information_message, (
        tb_ms(v, t),
        _GIMBAL_CAPS,
        v.gimbal_device_id,
        0.0,
        0.0,
        float(f.gimbal_pitch_min_rad[i]),
        float(f.gimbal_pitch_max_rad[i]),
        -math.pi,
        math.pi,
    )


def _gimbal_manager_status(v, t):
    flags = M.GIMBAL_MANAGER_FLAGS_YAW_LOCK if v.fleet.gimbal_yaw_lock[v.i] else 0
    return M.MAVLink_gimbal_manager_status_message, (tb_ms(v, t), flags, v.gimbal_device_id, 0, 0, 0, 0)


#: msgid -> builder of this family
BUILDERS = {
    GIMBAL_DEVICE_ATTITUDE_STATUS: _gimbal_device_attitude_status,
    GIMBAL_MANAGER_INFORMATION: _gimbal_manager_information,
    GIMBAL_MANAGER_STATUS: _gimbal_manager_status,
}

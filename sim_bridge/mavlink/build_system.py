"""Per-vehicle builders of the system messages: HEARTBEAT, SYS_STATUS, battery, estimator, mission,
Remote ID, time, protocol and mode messages (``msgid -> (class, args)``, see
:mod:`sim_bridge.mavlink.builders`)."""

from __future__ import annotations

import functools
import json
import struct
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.autopilot.modes import OFFBOARD
from sim_bridge.mavlink.fields import RawMessage, tb_ms, tu
from sim_bridge.mavlink.msgids import (
    AVAILABLE_MODES,
    BATTERY_STATUS,
    CURRENT_MODE,
    ESTIMATOR_STATUS,
    FLIGHT_INFORMATION,
    HEARTBEAT,
    LINK_NODE_STATUS,
    MISSION_CURRENT,
    OPEN_DRONE_ID_LOCATION,
    OPEN_DRONE_ID_SYSTEM,
    PING,
    PROTOCOL_VERSION,
    STORAGE_INFORMATION,
    SYS_STATUS,
    SYSTEM_TIME,
    TIME_ESTIMATE_TO_TARGET,
    TIMESYNC,
    VIBRATION,
)
from sim_bridge.world.battery import BatteryBank

M = mavlink2

# SYS_STATUS sensor bits as PX4 SITL (SIH) reports them, disarmed and ready (measured)
_PRESENT = (
    M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
)


_ENABLED = _PRESENT | M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER


_SENSORS = (
    _PRESENT
    | M.MAV_SYS_STATUS_AHRS
    | M.MAV_SYS_STATUS_LOGGING
    | M.MAV_SYS_STATUS_PREARM_CHECK
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)  # health


_NOT_READY = M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_PREARM_CHECK


def _u16_cells(voltage_mv: int) -> list[int]:
    cell = voltage_mv // BatteryBank.CELLS
    return [cell] * BatteryBank.CELLS + [65535] * 6


def _heartbeat(v, t):
    ap = v.autopilot
    state = M.MAV_STATE_ACTIVE if ap.armed else M.MAV_STATE_STANDBY
    if ap.failsafe is not None:
        state = M.MAV_STATE_CRITICAL
    return M.MAVLink_heartbeat_message, (
        M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, v.base_mode(), v.custom_mode(), state, 3
    )


def _sys_status(v, t):
    ap = v.autopilot
    health = _SENSORS
    if not ap.ready_to_arm(t):
        health &= ~_NOT_READY
    elif not ap.armed and ap.nav == OFFBOARD and not ap.offboard_available(t):
        health &= ~M.MAV_SYS_STATUS_PREARM_CHECK
    bat = v.battery
    i = v.i
    return M.MAVLink_sys_status_message, (
        _PRESENT,
        _ENABLED,
        health,
        250,
        bat.voltage_mv(i),
        int(bat.current_a[i] * 100),
        int(bat.remaining(i) * 100),
        0,
        0,
        0,
        0,
        0,
        0,
    )


def _battery_status(v, t):
    bat, i = v.battery, v.i
    mv = bat.voltage_mv(i)
    return M.MAVLink_battery_status_message, (
        0,
        M.MAV_BATTERY_FUNCTION_ALL,
        M.MAV_BATTERY_TYPE_LIPO,
        2500,
        _u16_cells(mv),
        int(bat.current_a[i] * 100),
        int(bat.consumed_mah[i]),
        -1,
        int(bat.remaining(i) * 100),
    )


def _estimator_status(v, t):
    flags = (
        M.ESTIMATOR_ATTITUDE
        | M.ESTIMATOR_VELOCITY_HORIZ
        | M.ESTIMATOR_VELOCITY_VERT
        | M.ESTIMATOR_POS_HORIZ_REL
        | M.ESTIMATOR_POS_HORIZ_ABS
        | M.ESTIMATOR_POS_VERT_ABS
        | M.ESTIMATOR_PRED_POS_HORIZ_REL
        | M.ESTIMATOR_PRED_POS_HORIZ_ABS
    )
    return M.MAVLink_estimator_status_message, (tu(v, t), flags, 0.1, 0.1, 0.1, 0.1, 0.0, 0.0, 0.5, 0.5)


def _mission_current(v, t):
    n = v.missions.count(0) if getattr(v, "missions", None) is not None else 0
    return M.MAVLink_mission_current_message, (
        0, n, M.MISSION_STATE_NO_MISSION if n == 0 else M.MISSION_STATE_NOT_STARTED, 0
    )


def _open_drone_id_location(v, t):
    g, i = v.geo, v.i
    alt = g.alt_mm[i] / 1000.0
    return M.MAVLink_open_drone_id_location_message, (
        0,
        0,
        [0] * 20,
        M.MAV_ODID_STATUS_GROUND
        if v.autopilot.landed_state == M.MAV_LANDED_STATE_ON_GROUND
        else M.MAV_ODID_STATUS_AIRBORNE,
        361,
        0,
        0,
        g.lat_e7[i],
        g.lon_e7[i],
        alt,
        alt,
        M.MAV_ODID_HEIGHT_REF_OVER_TAKEOFF,
        float(v.home_down_m - v.snap.pos[i][2]),
        0,
        0,
        0,
        0,
        0xFFFF,
        0,
    )


def _open_drone_id_system(v, t):
    return M.MAVLink_open_drone_id_system_message, (
        0, 0, [0] * 20, 0, 0, 0, 0, 1, 0, -1000.0, -1000.0, 0, 0, -1000.0, 0
    )


def _ping(v, t):
    v.ping_seq = (getattr(v, "ping_seq", 0) + 1) & 0xFFFFFFFF
    return M.MAVLink_ping_message, (tu(v, t), v.ping_seq, 0, 0)


def _system_time(v, t):
    return M.MAVLink_system_time_message, (0, tb_ms(v, t))


def _timesync(v, t):
    return M.MAVLink_timesync_message, (0, int((t - v.boot_t) * 1e9))  # a request, as PX4 sends them


def _vibration(v, t):
    return M.MAVLink_vibration_message, (tu(v, t), 0.01, 0.01, 0.01, 0, 0, 0)


def _flight_information(v, t):
    ap = v.autopilot
    arm_us = int((ap.armed_t - v.boot_t) * 1e6) if ap.armed else 0
    return M.MAVLink_flight_information_message, (tb_ms(v, t), arm_us, 0, 0, 0)


def _storage_information(v, t):
    return M.MAVLink_storage_information_message, (
        tb_ms(v, t), 0, 0, M.STORAGE_STATUS_EMPTY, 0.0, 0.0, 0.0, 0.0, 0.0, 0, b"", 0
    )


def _link_node_status(v, t):
    return RawMessage, (LINK_NODE_STATUS, "LINK_NODE_STATUS", 117, _U64.pack(tu(v, t)) + bytes(18))


def _protocol_version(v, t):
    return RawMessage, (
        PROTOCOL_VERSION, "PROTOCOL_VERSION", 217, struct.pack("<HHH", 200, 100, 203) + bytes(16)
    )


def _time_estimate_to_target(v, t):
    return RawMessage, (
        TIME_ESTIMATE_TO_TARGET, "TIME_ESTIMATE_TO_TARGET", 232, struct.pack("<5i", 0, -1, -1, -1, -1)
    )


def _current_mode(v, t):
    cm = v.custom_mode()
    return RawMessage, (CURRENT_MODE, "CURRENT_MODE", 193, struct.pack("<IIB", cm, cm, 0))


@functools.cache
def available_modes() -> tuple[RawMessage, ...]:
    """AVAILABLE_MODES (435) as PX4 SITL answers REQUEST_MESSAGE(435, 0): its 25 modes, replayed
    from PX4's frames (``data/px4_available_modes.json``: payloads, mode_index 1..25)."""
    path = Path(__file__).resolve().parent / "data" / "px4_available_modes.json"
    return tuple(RawMessage(AVAILABLE_MODES, "AVAILABLE_MODES", 134, bytes.fromhex(h))
                 for h in json.loads(path.read_text()))


_U64 = struct.Struct("<Q")


#: msgid -> builder of this family
BUILDERS = {
    HEARTBEAT: _heartbeat,
    SYS_STATUS: _sys_status,
    BATTERY_STATUS: _battery_status,
    ESTIMATOR_STATUS: _estimator_status,
    MISSION_CURRENT: _mission_current,
    OPEN_DRONE_ID_LOCATION: _open_drone_id_location,
    OPEN_DRONE_ID_SYSTEM: _open_drone_id_system,
    PING: _ping,
    SYSTEM_TIME: _system_time,
    TIMESYNC: _timesync,
    VIBRATION: _vibration,
    FLIGHT_INFORMATION: _flight_information,
    STORAGE_INFORMATION: _storage_information,
    LINK_NODE_STATUS: _link_node_status,
    PROTOCOL_VERSION: _protocol_version,
    TIME_ESTIMATE_TO_TARGET: _time_estimate_to_target,
    CURRENT_MODE: _current_mode,
}

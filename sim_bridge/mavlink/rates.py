"""Default stream rates per link and stream profile (Hz, simulated time), as PX4 SITL streams them.

Default rates follow PX4 SITL as measured (docs/PX4.md) and PX4's stream tables
(``src/modules/mavlink/mavlink_main.cpp``, ``configure_streams_to_default``):

* offboard-API link ("onboard" mode): ATTITUDE 100 Hz, LOCAL_POSITION_NED 30 Hz, SYS_STATUS 5 Hz,
  EXTENDED_SYS_STATE 5 Hz, HEARTBEAT 1 Hz (+ the streams MAVSDK needs, below);
* GCS link ("normal" mode): LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT 50 Hz.

Every stream except HEARTBEAT can be changed with MAV_CMD_SET_MESSAGE_INTERVAL (on real PX4
HEARTBEAT gives MAV_RESULT_FAILED, reproduced here).  Rates are in *simulated* time: with
``--speed 4`` a 30 Hz stream arrives at 120 Hz of wall time, and ``time_boot_ms`` is simulated time.

Start-up as measured on PX4 SITL: LOCAL_POSITION_NED (and the other data streams) from 0.5 s,
HEARTBEAT from 1.3 s after boot.

The scheduler counts every emission as on time (sent before its next slot was due, i.e. within
``max(interval, tick)`` of its due time), late, or skipped (a whole slot missed);
``tools/bench_sim.py`` reports the fraction.
"""

from __future__ import annotations

from sim_bridge.mavlink.msgids import (
    ALTITUDE,
    ATTITUDE,
    ATTITUDE_QUATERNION,
    ATTITUDE_TARGET,
    BATTERY_STATUS,
    CURRENT_MODE,
    DISTANCE_SENSOR,
    ESTIMATOR_STATUS,
    EXTENDED_SYS_STATE,
    GIMBAL_DEVICE_ATTITUDE_STATUS,
    GIMBAL_MANAGER_STATUS,
    GLOBAL_POSITION_INT,
    GPS_RAW_INT,
    HEARTBEAT,
    HIGHRES_IMU,
    HOME_POSITION,
    LINK_NODE_STATUS,
    LOCAL_POSITION_NED,
    MISSION_CURRENT,
    ODOMETRY,
    OPEN_DRONE_ID_LOCATION,
    OPEN_DRONE_ID_SYSTEM,
    PING,
    POSITION_TARGET_LOCAL_NED,
    SCALED_PRESSURE,
    SERVO_OUTPUT_RAW,
    SYS_STATUS,
    SYSTEM_TIME,
    TIME_ESTIMATE_TO_TARGET,
    TIMESYNC,
    VFR_HUD,
    VIBRATION,
)

#: PX4 SITL's default streams, measured on real PX4 (``sim_bridge/conformance/data/px4_reference.json``, group
#: ``streams``; "rare" there = 0.5 Hz here). Offboard-API link ("onboard" mode):
OFFBOARD_RATES_HZ: dict[int, float] = {
    HEARTBEAT: 1.0,
    ATTITUDE: 100.0,
    ATTITUDE_QUATERNION: 50.0,
    ATTITUDE_TARGET: 10.0,
    HIGHRES_IMU: 50.0,
    GLOBAL_POSITION_INT: 50.0,
    LOCAL_POSITION_NED: 30.0,
    ODOMETRY: 30.0,
    ALTITUDE: 10.0,
    DISTANCE_SENSOR: 10.0,
    GPS_RAW_INT: 10.0,
    POSITION_TARGET_LOCAL_NED: 10.0,
    SERVO_OUTPUT_RAW: 10.0,
    TIMESYNC: 10.0,
    VFR_HUD: 10.0,
    SYS_STATUS: 5.0,
    EXTENDED_SYS_STATE: 5.0,
    ESTIMATOR_STATUS: 1.0,
    MISSION_CURRENT: 1.0,
    OPEN_DRONE_ID_LOCATION: 1.0,
    OPEN_DRONE_ID_SYSTEM: 1.0,
    PING: 1.0,
    SCALED_PRESSURE: 1.0,
    SYSTEM_TIME: 1.0,
    LINK_NODE_STATUS: 1.0,
    BATTERY_STATUS: 0.5,
    HOME_POSITION: 0.5,
    VIBRATION: 0.5,
    CURRENT_MODE: 0.5,
    TIME_ESTIMATE_TO_TARGET: 0.5,
    GIMBAL_DEVICE_ATTITUDE_STATUS: 10.0,  # only with a gimbal (not PX4 SITL's default)
    GIMBAL_MANAGER_STATUS: 5.0,
}
#: GCS link ("normal" mode + PX4 SITL's extra 50 Hz streams):
GCS_RATES_HZ: dict[int, float] = {
    HEARTBEAT: 1.0,
    ATTITUDE: 50.0,
    ATTITUDE_QUATERNION: 50.0,
    ATTITUDE_TARGET: 50.0,
    GLOBAL_POSITION_INT: 50.0,
    LOCAL_POSITION_NED: 50.0,
    POSITION_TARGET_LOCAL_NED: 50.0,
    SERVO_OUTPUT_RAW: 50.0,
    GPS_RAW_INT: 5.0,
    VFR_HUD: 4.0,
    ALTITUDE: 1.0,
    SYS_STATUS: 1.0,
    EXTENDED_SYS_STATE: 1.0,
    MISSION_CURRENT: 1.0,
    OPEN_DRONE_ID_LOCATION: 1.0,
    OPEN_DRONE_ID_SYSTEM: 1.0,
    SCALED_PRESSURE: 1.0,
    LINK_NODE_STATUS: 1.0,
    BATTERY_STATUS: 0.5,
    HOME_POSITION: 0.5,
    DISTANCE_SENSOR: 0.5,
    ESTIMATOR_STATUS: 0.5,
    CURRENT_MODE: 0.5,
    TIME_ESTIMATE_TO_TARGET: 0.5,
    GIMBAL_DEVICE_ATTITUDE_STATUS: 5.0,
    GIMBAL_MANAGER_STATUS: 0.5,
    ODOMETRY: 0.0,
    HIGHRES_IMU: 0.0,
}
GIMBAL_STREAMS = frozenset({GIMBAL_DEVICE_ATTITUDE_STATUS, GIMBAL_MANAGER_STATUS})

#: ``streams: lean`` (``sim-bridge run --streams lean``): what MAVSDK and the agent need at about half
#: the messages (≈ 360/s per vehicle instead of ≈ 750) — for 100+ vehicles in real time; not PX4's set
_LEAN = {
    HEARTBEAT,
    ATTITUDE,
    LOCAL_POSITION_NED,
    GLOBAL_POSITION_INT,
    SYS_STATUS,
    EXTENDED_SYS_STATE,
    GPS_RAW_INT,
    BATTERY_STATUS,
    HOME_POSITION,
    ALTITUDE,
    ATTITUDE_QUATERNION,
    POSITION_TARGET_LOCAL_NED,
    *GIMBAL_STREAMS,
}
LEAN_OFFBOARD_RATES_HZ = {
    k: (v if k != ATTITUDE_QUATERNION else 10.0) if k in _LEAN else 0.0 for k, v in OFFBOARD_RATES_HZ.items()
}
LEAN_OFFBOARD_RATES_HZ.update(
    {GLOBAL_POSITION_INT: 30.0, GPS_RAW_INT: 5.0, BATTERY_STATUS: 1.0, POSITION_TARGET_LOCAL_NED: 0.0}
)
LEAN_GCS_RATES_HZ = {
    k: (v if k in _LEAN and k not in (ATTITUDE_QUATERNION, POSITION_TARGET_LOCAL_NED) else 0.0)
    for k, v in GCS_RATES_HZ.items()
}
LEAN_GCS_RATES_HZ[GPS_RAW_INT] = 1.0


def stream_rates(profile: str, link: str, gimbal: bool = True) -> dict[int, float]:
    """Default rates (Hz) of ``link`` ('offboard' | 'gcs') for ``profile`` ('px4' | 'lean')."""
    table = {
        ("px4", "offboard"): OFFBOARD_RATES_HZ,
        ("px4", "gcs"): GCS_RATES_HZ,
        ("lean", "offboard"): LEAN_OFFBOARD_RATES_HZ,
        ("lean", "gcs"): LEAN_GCS_RATES_HZ,
    }[(profile, link)]
    return table if gimbal else {k: (0.0 if k in GIMBAL_STREAMS else v) for k, v in table.items()}


#: streams SET_MESSAGE_INTERVAL may not change (PX4 answers MAV_RESULT_FAILED)
FIXED_STREAMS = frozenset({HEARTBEAT})

"""Per-vehicle builders of the attitude, position, altitude, setpoint and sensor messages
(``msgid -> (class, args)``, see :mod:`sim_bridge.mavlink.builders`)."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.mavlink.fields import quat_wxyz_zyx, tb_ms, tu
from sim_bridge.mavlink.msgids import (
    ALTITUDE,
    ATTITUDE,
    ATTITUDE_QUATERNION,
    ATTITUDE_TARGET,
    DISTANCE_SENSOR,
    EXTENDED_SYS_STATE,
    GLOBAL_POSITION_INT,
    GPS_GLOBAL_ORIGIN,
    GPS_RAW_INT,
    HIGHRES_IMU,
    HOME_POSITION,
    LOCAL_POSITION_NED,
    ODOMETRY,
    POSITION_TARGET_LOCAL_NED,
    SCALED_PRESSURE,
    SERVO_OUTPUT_RAW,
    VFR_HUD,
)

M = mavlink2

def _attitude(v, t):
    roll, pitch, yaw, yaw_rate = v.snap.att[v.i]
    return M.MAVLink_attitude_message, (tb_ms(v, t), roll, pitch, yaw, 0.0, 0.0, yaw_rate)


def _attitude_quaternion(v, t):
    f, i = v.fleet, v.i
    q = quat_wxyz_zyx(float(f.yaw_rad[i]), float(f.pitch_rad[i]), float(f.roll_rad[i]))
    return M.MAVLink_attitude_quaternion_message, (
        tb_ms(v, t), q[0], q[1], q[2], q[3], 0.0, 0.0, float(f.yaw_rate_rad_s[i])
    )


def _local_position_ned(v, t):
    snap, i = v.snap, v.i
    p, vel = v.to_local(snap.pos[i]), snap.vel[i]
    return M.MAVLink_local_position_ned_message, (tb_ms(v, t), p[0], p[1], p[2], vel[0], vel[1], vel[2])


def _global_position_int(v, t):
    g, snap = v.geo, v.snap
    i = v.i
    vel = snap.vel[i]
    rel_mm = int(round((v.home_down_m - snap.pos[i][2]) * 1000))
    hdg = int(round(math.degrees(snap.att[i][2]) * 100)) % 36000
    return M.MAVLink_global_position_int_message, (
        tb_ms(v, t),
        g.lat_e7[i],
        g.lon_e7[i],
        g.alt_mm[i],
        rel_mm,
        int(vel[0] * 100),
        int(vel[1] * 100),
        int(vel[2] * 100),
        hdg,
    )


def _gps_raw_int(v, t):
    g, i = v.geo, v.i
    vel = v.fleet.vel_ned_m_s[i]
    ready = v.autopilot.ready_to_arm(t)
    speed = math.hypot(vel[0], vel[1])
    cog = int(round(math.degrees(math.atan2(vel[1], vel[0])) * 100)) % 36000 if speed > 0.2 else 65535
    return M.MAVLink_gps_raw_int_message, (
        int((t - v.boot_t) * 1e6),
        3 if ready else 0,
        g.lat_e7[i],
        g.lon_e7[i],
        g.alt_mm[i],
        70,
        100,
        int(speed * 100),
        cog,
        12 if ready else 4,
    )


def _home_position(v, t):
    h = v.home_geo
    hp = v.to_local(v.autopilot.home_ned_m)
    return M.MAVLink_home_position_message, (
        h[0],
        h[1],
        h[2],
        float(hp[0]),
        float(hp[1]),
        float(hp[2]),
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        int((t - v.boot_t) * 1e6),
    )


def _extended_sys_state(v, t):
    return M.MAVLink_extended_sys_state_message, (M.MAV_VTOL_STATE_UNDEFINED, v.autopilot.landed_state)


def _altitude(v, t):
    p = v.snap.pos[v.i]  # the reported position of this physics step
    amsl = v.home_alt_m - p[2]
    rel = v.home_down_m - p[2]
    ground = -v.fleet.ground_down_m
    return M.MAVLink_altitude_message, (
        int((t - v.boot_t) * 1e6),
        float(amsl),
        float(amsl),
        float(-p[2]),
        float(rel),
        float(rel),
        float(-p[2] - ground),
    )


def _position_target_local_ned(v, t):
    f, i = v.fleet, v.i
    p, vel = v.to_local(f.sp_pos_ned_m[i]), f.sp_vel_ned_m_s[i]
    return M.MAVLink_position_target_local_ned_message, (
        tb_ms(v, t),
        M.MAV_FRAME_LOCAL_NED,
        0,
        float(p[0]),
        float(p[1]),
        float(p[2]),
        float(vel[0]),
        float(vel[1]),
        float(vel[2]),
        0.0,
        0.0,
        0.0,
        float(f.sp_yaw_rad[i]),
        float(f.sp_yaw_rate_rad_s[i]),
    )


def _attitude_target(v, t):
    f, i = v.fleet, v.i
    yaw = float(f.sp_yaw_rad[i]) if math.isfinite(f.sp_yaw_rad[i]) else float(f.yaw_rad[i])
    q = quat_wxyz_zyx(yaw, float(f.pitch_rad[i]), float(f.roll_rad[i]))
    thrust = 0.5 if f.motors_on[i] else 0.0
    return M.MAVLink_attitude_target_message, (
        tb_ms(v, t), 0, list(q), 0.0, 0.0, float(f.yaw_rate_rad_s[i]), thrust
    )


def _distance_sensor(v, t):
    agl = max(v.home_down_m - v.snap.pos[v.i][2], 0.0)
    cm = int(min(agl, 40.0) * 100)
    return M.MAVLink_distance_sensor_message, (
        tb_ms(v, t), 10, 4000, cm, M.MAV_DISTANCE_SENSOR_LASER, 0, M.MAV_SENSOR_ROTATION_PITCH_270, 0
    )


def _highres_imu(v, t):
    f, i = v.fleet, v.i
    return M.MAVLink_highres_imu_message, (
        tu(v, t),
        0.0,
        0.0,
        -9.81,
        0.0,
        0.0,
        float(f.yaw_rate_rad_s[i]),
        0.2,
        0.0,
        0.4,
        1013.25,
        0.0,
        float(v.home_alt_m - v.snap.pos[i][2]),
        25.0,
        0x1FFF,
        0,
    )


def _odometry(v, t):
    snap, i = v.snap, v.i
    p, vel = v.to_local(snap.pos[i]), snap.vel[i]
    roll, pitch, yaw, yaw_rate = snap.att[i]
    q = quat_wxyz_zyx(yaw, pitch, roll)
    nan21 = [math.nan] * 21
    return M.MAVLink_odometry_message, (
        tu(v, t),
        M.MAV_FRAME_LOCAL_NED,
        M.MAV_FRAME_BODY_FRD,
        p[0],
        p[1],
        p[2],
        list(q),
        vel[0],
        vel[1],
        vel[2],
        0.0,
        0.0,
        yaw_rate,
        nan21,
        nan21,
        0,
        2,
        100,
    )  # MAV_ESTIMATOR_TYPE_EKF


def _scaled_pressure(v, t):
    return M.MAVLink_scaled_pressure_message, (tb_ms(v, t), 1013.25, 0.0, 2500, 0)


def _servo_output_raw(v, t):
    pwm = 1500 if v.fleet.motors_on[v.i] else 900
    return M.MAVLink_servo_output_raw_message, (
        int(tu(v, t)) & 0xFFFFFFFF, 0, pwm, pwm, pwm, pwm, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
    )


def _vfr_hud(v, t):
    snap, i = v.snap, v.i
    vel = snap.vel[i]
    hdg = int(round(math.degrees(snap.att[i][2]))) % 360
    return M.MAVLink_vfr_hud_message, (
        0.0,
        math.sqrt(vel[0] * vel[0] + vel[1] * vel[1]),  # not hypot: the fleet form is bit-identical
        hdg,
        50 if v.fleet.motors_on[i] else 0,
        float(v.home_alt_m - snap.pos[i][2]),
        -vel[2],
    )


def _gps_global_origin(v, t):
    lat, lon, alt = v.origin_geo
    return M.MAVLink_gps_global_origin_message, (lat, lon, alt, tu(v, t))


#: msgid -> builder of this family
BUILDERS = {
    ATTITUDE: _attitude,
    ATTITUDE_QUATERNION: _attitude_quaternion,
    LOCAL_POSITION_NED: _local_position_ned,
    GLOBAL_POSITION_INT: _global_position_int,
    GPS_RAW_INT: _gps_raw_int,
    HOME_POSITION: _home_position,
    EXTENDED_SYS_STATE: _extended_sys_state,
    ALTITUDE: _altitude,
    POSITION_TARGET_LOCAL_NED: _position_target_local_ned,
    ATTITUDE_TARGET: _attitude_target,
    DISTANCE_SENSOR: _distance_sensor,
    HIGHRES_IMU: _highres_imu,
    ODOMETRY: _odometry,
    SCALED_PRESSURE: _scaled_pressure,
    SERVO_OUTPUT_RAW: _servo_output_raw,
    VFR_HUD: _vfr_hud,
    GPS_GLOBAL_ORIGIN: _gps_global_origin,
}

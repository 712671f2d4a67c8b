"""Fleet-wide builders of the high-rate streams (:class:`FleetStreams`).

At PX4's rates (ATTITUDE 100 Hz, the position streams 30–50 Hz on two links) most of the
emulator's time went into building the same few messages vehicle by vehicle. These build one
message type for every vehicle in one numpy pass per tick, from exactly the sources and with
exactly the arithmetic of the per-vehicle builders (:mod:`~sim_bridge.mavlink.build_position`;
snapshot / live fleet arrays, truncating ``int()``, half-even ``round``), into pymavlink's wire
layout of the class; ``tests/unit/test_sim_messages.py`` checks the bytes are identical (the
quaternions use numpy's cos/sin, equal to libm's here; where a SIMD build differs by an ulp of
float64, the float32 on the wire almost never does).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.mavlink.framing import Payload, truncate
from sim_bridge.mavlink.msgids import (
    ALTITUDE,
    ATTITUDE,
    ATTITUDE_QUATERNION,
    ATTITUDE_TARGET,
    DISTANCE_SENSOR,
    GLOBAL_POSITION_INT,
    HIGHRES_IMU,
    LOCAL_POSITION_NED,
    ODOMETRY,
    POSITION_TARGET_LOCAL_NED,
    SERVO_OUTPUT_RAW,
    TIMESYNC,
    VFR_HUD,
)
from sim_bridge.mavlink.snapshot import GeoCache, Snapshot

M = mavlink2

_NP_CODES = {"Q": "<u8", "q": "<i8", "I": "<u4", "i": "<i4", "H": "<u2", "h": "<i2", "B": "u1",
             "b": "i1", "f": "<f4", "d": "<f8", "c": "S1"}


@functools.cache
def wire_dtype(cls: type) -> np.dtype:
    """pymavlink's payload layout of ``cls`` (``cls.unpacker.format``, fields in wire order) as a
    packed numpy structured dtype (one row = one untruncated payload)."""
    import re

    items = re.findall(r"(\d*)([a-zA-Z])", cls.unpacker.format.lstrip("<"))
    fields = []
    for name, (count, code) in zip(cls.ordered_fieldnames, items, strict=True):
        if code == "s":
            fields.append((name, f"S{count or 1}"))
        elif count:
            fields.append((name, _NP_CODES[code], (int(count),)))
        else:
            fields.append((name, _NP_CODES[code]))
    dt = np.dtype(fields)
    if dt.itemsize != cls.unpacker.size:
        raise AssertionError(f"{cls.msgname}: numpy layout {dt.itemsize} B != struct {cls.unpacker.size} B")
    return dt


class _Tick:
    """Per-tick inputs of the fleet-wide builders (arrays over vehicles)."""

    __slots__ = ("t", "fleet", "snap", "geo", "since_boot", "tb_ms", "tu", "origin", "home_down_m",
                 "home_alt_m")


def _vec_attitude(c: _Tick) -> dict:
    att = c.snap.att_arr  # as _attitude: snapshot roll, pitch, yaw, yaw rate
    return {"roll": att[:, 0], "pitch": att[:, 1], "yaw": att[:, 2],
            "yawspeed": att[:, 3]}


def _vec_local_position_ned(c: _Tick) -> dict:
    p, vel = c.snap.pos_arr - c.origin, c.snap.vel_arr  # as _local_position_ned: about the EKF origin
    return {"x": p[:, 0], "y": p[:, 1], "z": p[:, 2],
            "vx": vel[:, 0], "vy": vel[:, 1], "vz": vel[:, 2]}


def _vec_global_position_int(c: _Tick) -> dict:
    g, snap = c.geo, c.snap
    vel = snap.vel_arr
    # rel = round((home_down − d) · 1000) mm, v = trunc(100 v) cm/s, hdg = round(100 deg(ψ)) mod 36000
    rel_mm = np.rint((c.home_down_m - snap.pos_arr[:, 2]) * 1000)
    hdg = np.rint(np.degrees(snap.att_arr[:, 2]) * 100).astype(np.int64) % 36000
    return {"lat": g.lat_e7_arr, "lon": g.lon_e7_arr, "alt": g.alt_mm_arr,
            "relative_alt": rel_mm, "vx": np.trunc(vel[:, 0] * 100), "vy": np.trunc(vel[:, 1] * 100),
            "vz": np.trunc(vel[:, 2] * 100), "hdg": hdg}


def _vec_highres_imu(c: _Tick) -> dict:
    return {"zacc": -9.81, "zgyro": c.fleet.yaw_rate_rad_s, "xmag": 0.2, "zmag": 0.4,
            "abs_pressure": 1013.25, "pressure_alt": c.home_alt_m - c.snap.pos_arr[:, 2],
            "temperature": 25.0, "fields_updated": 0x1FFF}


def _vec_position_target_local_ned(c: _Tick) -> dict:
    f = c.fleet
    p, vel = f.sp_pos_ned_m - c.origin, f.sp_vel_ned_m_s
    return {"coordinate_frame": M.MAV_FRAME_LOCAL_NED, "x": p[:, 0], "y": p[:, 1],
            "z": p[:, 2], "vx": vel[:, 0], "vy": vel[:, 1], "vz": vel[:, 2], "yaw": f.sp_yaw_rad,
            "yaw_rate": f.sp_yaw_rate_rad_s}


def _vec_servo_output_raw(c: _Tick) -> dict:
    pwm = np.where(c.fleet.motors_on, 1500, 900)
    return {"servo1_raw": pwm, "servo2_raw": pwm, "servo3_raw": pwm,
            "servo4_raw": pwm}


def _quat_rows(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """:func:`quat_wxyz_zyx` over arrays (N × [w, x, y, z]), the same operations in the same order."""
    cy, sy = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    return np.column_stack([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def _vec_attitude_quaternion(c: _Tick) -> dict:
    f = c.fleet  # as _attitude_quaternion: the live fleet attitude
    q = _quat_rows(f.yaw_rad, f.pitch_rad, f.roll_rad)
    return {"q1": q[:, 0], "q2": q[:, 1], "q3": q[:, 2], "q4": q[:, 3],
            "yawspeed": f.yaw_rate_rad_s}


def _vec_attitude_target(c: _Tick) -> dict:
    f = c.fleet
    yaw = np.where(np.isfinite(f.sp_yaw_rad), f.sp_yaw_rad, f.yaw_rad)
    return {"q": _quat_rows(yaw, f.pitch_rad, f.roll_rad),
            "body_yaw_rate": f.yaw_rate_rad_s, "thrust": np.where(f.motors_on, 0.5, 0.0)}


def _vec_odometry(c: _Tick) -> dict:
    snap = c.snap
    p, vel, att = snap.pos_arr - c.origin, snap.vel_arr, snap.att_arr
    return {"frame_id": M.MAV_FRAME_LOCAL_NED, "child_frame_id": M.MAV_FRAME_BODY_FRD,
            "x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "q": _quat_rows(att[:, 2], att[:, 1], att[:, 0]),
            "vx": vel[:, 0], "vy": vel[:, 1], "vz": vel[:, 2], "yawspeed": att[:, 3],
            "pose_covariance": math.nan, "velocity_covariance": math.nan, "estimator_type": 2, "quality": 100}


def _vec_altitude(c: _Tick) -> dict:
    p2 = c.snap.pos_arr[:, 2]  # as _altitude: reported position
    amsl, rel = c.home_alt_m - p2, c.home_down_m - p2
    return {"altitude_monotonic": amsl, "altitude_amsl": amsl, "altitude_local": -p2,
            "altitude_relative": rel, "altitude_terrain": rel,
            "bottom_clearance": -p2 - (-c.fleet.ground_down_m)}


def _vec_distance_sensor(c: _Tick) -> dict:
    agl = np.maximum(c.home_down_m - c.snap.pos_arr[:, 2], 0.0)
    cm = np.trunc(np.minimum(agl, 40.0) * 100)
    return {"min_distance": 10, "max_distance": 4000, "current_distance": cm,
            "type": M.MAV_DISTANCE_SENSOR_LASER, "id": 0, "orientation": M.MAV_SENSOR_ROTATION_PITCH_270,
            "covariance": 0}


def _vec_vfr_hud(c: _Tick) -> dict:
    snap = c.snap
    vel = snap.vel_arr
    return {"airspeed": 0.0, "groundspeed": np.sqrt(vel[:, 0] * vel[:, 0] + vel[:, 1] * vel[:, 1]),
            "heading": np.rint(np.degrees(snap.att_arr[:, 2])).astype(np.int64) % 360,
            "throttle": np.where(c.fleet.motors_on, 50, 0), "alt": c.home_alt_m - snap.pos_arr[:, 2],
            "climb": -vel[:, 2]}


def _vec_timesync(c: _Tick) -> dict:
    return {"tc1": 0}


def _time_boot_ms(c: _Tick) -> tuple[str, np.ndarray]:
    return "time_boot_ms", c.tb_ms


def _time_usec(c: _Tick) -> tuple[str, np.ndarray]:
    return "time_usec", c.tu


def _time_ts1_ns(c: _Tick) -> tuple[str, np.ndarray]:
    return "ts1", (c.since_boot * 1e9).astype(np.int64)


def _no_time(c: _Tick) -> None:
    return None


def _time_usec32(c: _Tick) -> tuple[str, np.ndarray]:
    return "time_usec", c.tu & 0xFFFFFFFF


#: msgid -> (pymavlink class, fleet-wide builder of the state fields, its time field); together they
#: equal the per-vehicle builder of that id. The state fields change only in a physics step (the
#: setpoint fields too: the controller takes a new setpoint in its step), the time field every tick.
_VEC_BUILDERS = {
    ATTITUDE: (M.MAVLink_attitude_message, _vec_attitude, _time_boot_ms),
    LOCAL_POSITION_NED: (M.MAVLink_local_position_ned_message, _vec_local_position_ned, _time_boot_ms),
    GLOBAL_POSITION_INT: (M.MAVLink_global_position_int_message, _vec_global_position_int, _time_boot_ms),
    HIGHRES_IMU: (M.MAVLink_highres_imu_message, _vec_highres_imu, _time_usec),
    POSITION_TARGET_LOCAL_NED: (
        M.MAVLink_position_target_local_ned_message, _vec_position_target_local_ned, _time_boot_ms),
    SERVO_OUTPUT_RAW: (M.MAVLink_servo_output_raw_message, _vec_servo_output_raw, _time_usec32),
    ATTITUDE_QUATERNION: (M.MAVLink_attitude_quaternion_message, _vec_attitude_quaternion, _time_boot_ms),
    ATTITUDE_TARGET: (M.MAVLink_attitude_target_message, _vec_attitude_target, _time_boot_ms),
    ODOMETRY: (M.MAVLink_odometry_message, _vec_odometry, _time_usec),
    ALTITUDE: (M.MAVLink_altitude_message, _vec_altitude, _time_usec),
    DISTANCE_SENSOR: (M.MAVLink_distance_sensor_message, _vec_distance_sensor, _time_boot_ms),
    VFR_HUD: (M.MAVLink_vfr_hud_message, _vec_vfr_hud, _no_time),
    TIMESYNC: (M.MAVLink_timesync_message, _vec_timesync, _time_ts1_ns),
}
VECTORISED = frozenset(_VEC_BUILDERS)
#: msgid -> CRC extra of the :data:`VECTORISED` streams
VECTORISED_CRC_EXTRA = {k: spec[0].crc_extra for k, spec in _VEC_BUILDERS.items()}


class FleetStreams:
    """Payloads of the :data:`VECTORISED` streams for every vehicle of one fleet, built once per tick.

    The runner calls :meth:`begin_tick` after the snapshot/geodetic refresh; a vehicle's
    ``emit_telemetry`` then takes its row with :meth:`payload` (the first request of a message id
    in a tick builds that id for the whole fleet).
    """

    def __init__(self, vehicles, fleet, snapshot: Snapshot, geo: GeoCache) -> None:
        self.fleet, self.snap, self.geo = fleet, snapshot, geo
        if [v.i for v in vehicles] != list(range(fleet.n)):
            raise ValueError("FleetStreams needs vehicle k = fleet index k")
        self._boot_t = np.array([v.boot_t for v in vehicles], float)
        self._origin = np.array([v._origin for v in vehicles], float)
        self._home_down_m = np.array([v.home_down_m for v in vehicles], float)
        self._home_alt_m = np.array([v.home_alt_m for v in vehicles], float)
        self._tick: _Tick | None = None
        self._rows: dict[int, tuple[bytes, int]] = {}
        self._built: dict[int, tuple[int, np.ndarray]] = {}

    def begin_tick(self, t: float) -> None:
        """Start tick ``t``: payloads are built from the state as it is now."""
        c = _Tick()
        c.t, c.fleet, c.snap, c.geo = t, self.fleet, self.snap, self.geo
        c.since_boot = since_boot = t - self._boot_t
        c.tb_ms = (since_boot * 1000).astype(np.int64) & 0xFFFFFFFF  # fields.tb_ms
        c.tu = (since_boot * 1e6).astype(np.int64)  # fields.tu
        c.origin, c.home_down_m, c.home_alt_m = self._origin, self._home_down_m, self._home_alt_m
        self._tick = c
        self._rows.clear()

    def data(self, msgid: int) -> tuple[bytes, int]:
        """Every vehicle's untruncated payload of stream ``msgid`` (one of :data:`VECTORISED`) at this
        tick, back to back (vehicle k at ``k * size``), and ``size``. The state fields are rebuilt
        once per physics step (:attr:`Snapshot.step`), the time field on the tick's first request."""
        rows = self._rows.get(msgid)
        if rows is None:
            cls, fn, time_field = _VEC_BUILDERS[msgid]
            built = self._built.get(msgid)
            if built is None or built[0] != self.snap.step:
                arr = np.zeros(self.fleet.n, wire_dtype(cls))
                for name, col in fn(self._tick).items():
                    arr[name] = col
                self._built[msgid] = (self.snap.step, arr)
            else:
                arr = built[1]
            stamp = time_field(self._tick)
            if stamp is not None:
                arr[stamp[0]] = stamp[1]
            rows = self._rows[msgid] = (arr.tobytes(), arr.itemsize)
        return rows

    def payload_data(self, msgid: int, i: int) -> bytes:
        """Vehicle ``i``'s truncated payload bytes of stream ``msgid`` (one of :data:`VECTORISED`)."""
        data, size = self.data(msgid)
        return truncate(data[i * size:(i + 1) * size])

    def payload(self, msgid: int, i: int) -> Payload:
        """Vehicle ``i``'s payload of stream ``msgid`` (one of :data:`VECTORISED`) at this tick."""
        cls = _VEC_BUILDERS[msgid][0]
        return Payload(msgid, cls.msgname, cls.crc_extra, self.payload_data(msgid, i))

"""Telemetry: per-link stream scheduler in simulated time, message builders, battery, TIMESYNC.

Default rates follow PX4 SITL as measured (``/work/shared/PX4_NOTES.md``) and PX4's stream tables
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

import functools
import heapq
import json
import math
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.framing import Payload, payload, truncate
from swarm_ctl.geometry.frames import ned_to_geodetic

M = mavlink2
HEARTBEAT = M.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = M.MAVLINK_MSG_ID_SYS_STATUS
BATTERY_STATUS = M.MAVLINK_MSG_ID_BATTERY_STATUS
ATTITUDE = M.MAVLINK_MSG_ID_ATTITUDE
ATTITUDE_QUATERNION = M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
LOCAL_POSITION_NED = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
GLOBAL_POSITION_INT = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
GPS_RAW_INT = M.MAVLINK_MSG_ID_GPS_RAW_INT
HOME_POSITION = M.MAVLINK_MSG_ID_HOME_POSITION
EXTENDED_SYS_STATE = M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
ALTITUDE = M.MAVLINK_MSG_ID_ALTITUDE
GIMBAL_DEVICE_ATTITUDE_STATUS = M.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS
POSITION_TARGET_LOCAL_NED = M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED
GIMBAL_MANAGER_INFORMATION = M.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION
GIMBAL_MANAGER_STATUS = M.MAVLINK_MSG_ID_GIMBAL_MANAGER_STATUS
GIMBAL_IDS = frozenset({GIMBAL_DEVICE_ATTITUDE_STATUS, GIMBAL_MANAGER_INFORMATION, GIMBAL_MANAGER_STATUS})
ATTITUDE_TARGET = M.MAVLINK_MSG_ID_ATTITUDE_TARGET
DISTANCE_SENSOR = M.MAVLINK_MSG_ID_DISTANCE_SENSOR
ESTIMATOR_STATUS = M.MAVLINK_MSG_ID_ESTIMATOR_STATUS
HIGHRES_IMU = M.MAVLINK_MSG_ID_HIGHRES_IMU
MISSION_CURRENT = M.MAVLINK_MSG_ID_MISSION_CURRENT
ODOMETRY = M.MAVLINK_MSG_ID_ODOMETRY
OPEN_DRONE_ID_LOCATION = M.MAVLINK_MSG_ID_OPEN_DRONE_ID_LOCATION
OPEN_DRONE_ID_SYSTEM = M.MAVLINK_MSG_ID_OPEN_DRONE_ID_SYSTEM
PING = M.MAVLINK_MSG_ID_PING
SCALED_PRESSURE = M.MAVLINK_MSG_ID_SCALED_PRESSURE
SERVO_OUTPUT_RAW = M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW
SYSTEM_TIME = M.MAVLINK_MSG_ID_SYSTEM_TIME
TIMESYNC = M.MAVLINK_MSG_ID_TIMESYNC
VFR_HUD = M.MAVLINK_MSG_ID_VFR_HUD
VIBRATION = M.MAVLINK_MSG_ID_VIBRATION
GPS_GLOBAL_ORIGIN = M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
FLIGHT_INFORMATION = M.MAVLINK_MSG_ID_FLIGHT_INFORMATION
STORAGE_INFORMATION = M.MAVLINK_MSG_ID_STORAGE_INFORMATION
# ids pymavlink 2.4.50 cannot encode: sent as raw frames (RawMessage), CRC extras from PX4's frames
LINK_NODE_STATUS = 8
PROTOCOL_VERSION = 300
TIME_ESTIMATE_TO_TARGET = 380
CURRENT_MODE = 436
AVAILABLE_MODES = 435

#: PX4 SITL's default streams, measured on real PX4 (``tests/data/px4_reference.json``, group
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


class _Stream:
    __slots__ = ("default_s", "interval_s", "next_due")

    def __init__(self, interval_s: float, next_due: float) -> None:
        self.default_s = interval_s
        self.interval_s = interval_s
        self.next_due = next_due


@dataclass(slots=True)
class StreamStats:
    on_time: int = 0
    late: int = 0
    skipped: int = 0

    @property
    def fraction_on_time(self) -> float:
        total = self.on_time + self.late + self.skipped
        return self.on_time / total if total else 1.0


class StreamScheduler:
    """Which messages of one link are due at simulated time ``t`` (interval 0 = off)."""

    def __init__(
        self,
        rates_hz: dict[int, float],
        *,
        boot_t: float = 0.0,
        data_start_s: float = 0.5,
        heartbeat_start_s: float = 1.3,
        tick_s: float = 0.01,
        phase_frac: float = 0.0,
    ) -> None:
        self.tick_s = tick_s
        self.stats = StreamStats()
        self._streams: dict[int, _Stream] = {}
        for msgid, hz in rates_hz.items():
            iv = 1.0 / hz if hz > 0 else 0.0
            # phase_frac spreads N vehicles' streams over the interval (instances never boot in lockstep)
            start = boot_t + (heartbeat_start_s if msgid == HEARTBEAT else data_start_s) + phase_frac * iv
            self._streams[msgid] = _Stream(iv, start)
        self._heap: list[tuple[float, int]] = []  # (due time, group index)
        self._groups: list[tuple[float, list[int]]] = []  # (interval, message ids)
        self._rebuild()

    def interval_us(self, msgid: int) -> int:
        """MESSAGE_INTERVAL semantics: −1 off / not streamed, else µs."""
        s = self._streams.get(msgid)
        if s is None:
            return 0  # PX4 (measured): 0 for a message it does not stream at all
        return -1 if s.interval_s <= 0 else int(round(s.interval_s * 1e6))

    def set_interval(self, msgid: int, interval_us: float, now: float) -> bool:
        """SET_MESSAGE_INTERVAL: −1 off, 0 default, > 0 µs. False if this link cannot stream it."""
        s = self._streams.get(msgid)
        if s is None or msgid in FIXED_STREAMS or not math.isfinite(interval_us):
            return False
        self._sync()
        if interval_us < 0:
            s.interval_s = 0.0
        elif interval_us == 0:
            s.interval_s = s.default_s
        else:
            s.interval_s = max(interval_us * 1e-6, 1e-3)
        s.next_due = max(now, s.next_due if s.interval_s > 0 else now)
        if s.interval_s > 0:
            s.next_due = min(s.next_due, now + s.interval_s)
        self._rebuild()
        return True

    def _rebuild(self) -> None:
        """One heap entry per group of streams that share interval and due time (most of a link's
        streams: PX4's rates are few), so a tick costs one heap operation per group, not per message."""
        groups: dict[tuple[float, float], list[int]] = {}
        for msgid, s in self._streams.items():
            if s.interval_s > 0:
                groups.setdefault((s.next_due, s.interval_s), []).append(msgid)
        self._groups = [(iv, sorted(ids)) for (_, iv), ids in groups.items()]
        self._heap = [(nd, k) for k, (nd, _) in enumerate(groups)]
        heapq.heapify(self._heap)

    def _sync(self) -> None:
        """Write the groups' due times back to their streams (before an interval changes)."""
        for nd, k in self._heap:
            for msgid in self._groups[k][1]:
                self._streams[msgid].next_due = nd

    def due(self, t: float) -> list[int]:
        """Message ids due at ``t``; advances each stream's next due time (drift-free, a heap)."""
        h = self._heap
        if not h or h[0][0] > t:
            return []
        out: list[int] = []
        stats = self.stats
        groups = self._groups
        tick = self.tick_s
        while h and h[0][0] <= t:
            nd, k = h[0]
            iv, ids = groups[k]
            if t - nd <= (iv if iv > tick else tick):  # sent before its next slot was due
                stats.on_time += len(ids)
            else:
                stats.late += len(ids)
            out += ids
            nd += iv
            if nd <= t:
                missed = int((t - nd) // iv) + 1
                stats.skipped += missed * len(ids)
                nd += missed * iv
            heapq.heapreplace(h, (nd, k))
        return out


# ----------------------------------------------------------------------------------------------
class Snapshot:
    """Python-list copy of the fleet state, refreshed once per physics step.

    The high-rate builders read these lists instead of indexing numpy arrays per message
    (``pos``/``vel`` (N × 3, reported position), ``att`` (N × [roll, pitch, yaw, yaw_rate])).
    """

    def __init__(self) -> None:
        #: the physics step these copies are of
        self.step = -1
        self.pos: list[list[float]] = []
        self.vel: list[list[float]] = []
        self.att: list[list[float]] = []

    def update(self, step: int, fleet) -> None:
        if step == self.step:
            return
        self.step = step
        # numpy copies for the fleet-wide builders (FleetStreams), lists for the per-vehicle ones
        self.pos_arr = np.array(fleet.reported_pos_ned_m(), float)
        self.vel_arr = fleet.vel_ned_m_s.copy()
        self.att_arr = np.column_stack([fleet.roll_rad, fleet.pitch_rad, fleet.yaw_rad, fleet.yaw_rate_rad_s])
        self.pos = self.pos_arr.tolist()
        self.vel = self.vel_arr.tolist()
        self.att = self.att_arr.tolist()


class GeoCache:
    """lat/lon/alt of every vehicle's reported position, once per physics step.

    Exact conversion (:func:`swarm_ctl.geometry.frames.ned_to_geodetic`, WGS-84 via pymap3d) at an
    anchor every ``anchor_every`` updates, first-order in between::

        [lat, lon] = [lat, lon](p_a) + J(p_a) · (p − p_a)[n, e],   alt = alt(p_a) − (d − d_a)

    with the Jacobian ``J`` taken from the same exact conversion 1 m north/east of the anchor.
    Between anchors a vehicle moves ≤ 12 m/s · 0.2 s, so the linearisation error is far below the
    wire's resolution (1e-7 deg ≈ 1 cm, 1 mm); the exact conversion costs ~0.3 ms per call.
    """

    def __init__(
        self, home_lat_deg: float, home_lon_deg: float, home_alt_m: float, anchor_every: int = 10
    ) -> None:
        self.home = (home_lat_deg, home_lon_deg, home_alt_m)
        self.anchor_every = anchor_every
        self._tick = -1
        self._count = 0
        self._anchor: np.ndarray | None = None
        self.lat_e7: list[int] = []
        self.lon_e7: list[int] = []
        self.alt_mm: list[int] = []

    def _set_anchor(self, p: np.ndarray) -> None:
        lat, lon, alt = (np.atleast_1d(x) for x in ned_to_geodetic(p, *self.home))
        lat_n, lon_n, _ = (np.atleast_1d(x) for x in ned_to_geodetic(p + (1.0, 0.0, 0.0), *self.home))
        lat_e, lon_e, _ = (np.atleast_1d(x) for x in ned_to_geodetic(p + (0.0, 1.0, 0.0), *self.home))
        self._anchor = p.copy()
        self._geo0 = (lat, lon, alt)
        # J = ∂(lat, lon)/∂(n, e) per vehicle (deg/m)
        self._jac = (lat_n - lat, lat_e - lat, lon_n - lon, lon_e - lon)

    def update(self, tick: int, pos_ned_m: np.ndarray) -> None:
        if tick == self._tick:
            return
        self._tick = tick
        p = np.atleast_2d(np.asarray(pos_ned_m, float))
        if self._anchor is None or self._anchor.shape != p.shape or self._count % self.anchor_every == 0:
            self._set_anchor(p)
        self._count += 1
        d = p - self._anchor
        lat0, lon0, alt0 = self._geo0
        j_ln, j_le, j_on, j_oe = self._jac
        lat = lat0 + j_ln * d[:, 0] + j_le * d[:, 1]
        lon = lon0 + j_on * d[:, 0] + j_oe * d[:, 1]
        alt = alt0 - d[:, 2]
        #: (N,) int64 arrays (fleet-wide builders) and the same as lists (per-vehicle builders)
        self.lat_e7_arr = np.round(lat * 1e7).astype(np.int64)
        self.lon_e7_arr = np.round(lon * 1e7).astype(np.int64)
        self.alt_mm_arr = np.round(alt * 1e3).astype(np.int64)
        self.lat_e7 = self.lat_e7_arr.tolist()
        self.lon_e7 = self.lon_e7_arr.tolist()
        self.alt_mm = self.alt_mm_arr.tolist()


class BatteryBank:
    """Battery of N vehicles: ``consumed += I dt`` with I = hover current when the motors run.

    Voltage of a 4S pack ``V = 4 (3.5 + 0.7 r)`` with remaining fraction ``r = 1 − consumed/capacity``.
    """

    HOVER_A = 12.0
    IDLE_A = 0.5
    CELLS = 4

    def __init__(self, n: int, capacity_mah: float = 5000.0) -> None:
        self.capacity_mah = np.full(n, float(capacity_mah))
        self.consumed_mah = np.zeros(n)
        self.current_a = np.zeros(n)

    def step(self, dt_s: float, motors_on: np.ndarray, speed_m_s: np.ndarray) -> None:
        # I = I_hover (1 + 0.02 v) when flying, I_idle otherwise;  consumed += I dt / 3.6 (mAh)
        self.current_a = np.where(motors_on, self.HOVER_A * (1.0 + 0.02 * speed_m_s), self.IDLE_A)
        self.consumed_mah += self.current_a * dt_s / 3.6

    def remaining(self, i: int) -> float:
        cap = self.capacity_mah[i]
        return float(np.clip(1.0 - self.consumed_mah[i] / cap, 0.0, 1.0)) if cap > 0 else 1.0

    def voltage_mv(self, i: int) -> int:
        return int(self.CELLS * (3.5 + 0.7 * self.remaining(i)) * 1000)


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


def quat_wxyz_zyx(yaw: float, pitch: float, roll: float) -> tuple[float, float, float, float]:
    """``q = q_z(ψ) ⊗ q_y(θ) ⊗ q_x(φ)`` [w, x, y, z], the quaternion of ``R_NB = Rz Ry Rx``
    (same as ``frames.quat_wxyz_from_rot(frames.rot_ned_from_body(ψ, θ, φ))`` up to sign, without scipy)."""
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def _u16_cells(voltage_mv: int) -> list[int]:
    cell = voltage_mv // BatteryBank.CELLS
    return [cell] * BatteryBank.CELLS + [65535] * 6


def build(msgid: int, v, t: float):
    """The message ``msgid`` describing vehicle ``v`` (a :class:`sim_bridge.vehicle.SimVehicle`) at ``t``.

    Returns None for ids this module does not build.
    """
    spec = build_spec(msgid, v, t)
    return None if spec is None else spec[0](*spec[1])


def build_spec(msgid: int, v, t: float) -> tuple[type, tuple] | None:
    """``(message class, constructor arguments)`` of :func:`build` — what both the message object
    (:func:`build`) and the streamed payload (:func:`build_payload`) are made from."""
    fn = _BUILDERS.get(msgid)
    if fn is None or (msgid in GIMBAL_IDS and not getattr(v, "has_gimbal", True)):
        return None  # PX4 without a gimbal sends none of them (REQUEST_MESSAGE: DENIED)
    return fn(v, t)


def build_payload(msgid: int, v, t: float) -> Payload | None:
    """The streamed form of :func:`build`: the serialised payload, framed per link by ``pack_v2``
    (byte-identical to packing ``build(msgid, v, t)``; no message object per message)."""
    spec = build_spec(msgid, v, t)
    if spec is None:
        return None
    cls, args = spec
    if cls is RawMessage:
        msgid, name, crc_extra, data = args
        return Payload(msgid, name, crc_extra, truncate(data))
    return payload(cls, args)


def _tb_ms(v, t: float) -> int:
    return int((t - v.boot_t) * 1000) & 0xFFFFFFFF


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
    elif not ap.armed and ap.nav == v.px4.OFFBOARD and not ap.offboard_available(t):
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


def _attitude(v, t):
    roll, pitch, yaw, yaw_rate = v.snap.att[v.i]
    return M.MAVLink_attitude_message, (_tb_ms(v, t), roll, pitch, yaw, 0.0, 0.0, yaw_rate)


def _attitude_quaternion(v, t):
    f, i = v.fleet, v.i
    q = quat_wxyz_zyx(float(f.yaw_rad[i]), float(f.pitch_rad[i]), float(f.roll_rad[i]))
    return M.MAVLink_attitude_quaternion_message, (
        _tb_ms(v, t), q[0], q[1], q[2], q[3], 0.0, 0.0, float(f.yaw_rate_rad_s[i])
    )


def _local_position_ned(v, t):
    snap, i = v.snap, v.i
    p, vel = v.to_local(snap.pos[i]), snap.vel[i]
    return M.MAVLink_local_position_ned_message, (_tb_ms(v, t), p[0], p[1], p[2], vel[0], vel[1], vel[2])


def _global_position_int(v, t):
    g, snap = v.geo, v.snap
    i = v.i
    vel = snap.vel[i]
    rel_mm = int(round((v.home_down_m - snap.pos[i][2]) * 1000))
    hdg = int(round(math.degrees(snap.att[i][2]) * 100)) % 36000
    return M.MAVLink_global_position_int_message, (
        _tb_ms(v, t),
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
        _tb_ms(v, t),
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


def _position_target_local_ned(v, t):
    f, i = v.fleet, v.i
    p, vel = v.to_local(f.sp_pos_ned_m[i]), f.sp_vel_ned_m_s[i]
    return M.MAVLink_position_target_local_ned_message, (
        _tb_ms(v, t),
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
        _tb_ms(v, t),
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
    return M.MAVLink_gimbal_manager_status_message, (_tb_ms(v, t), flags, v.gimbal_device_id, 0, 0, 0, 0)


class RawMessage(M.MAVLink_message):
    """A message pymavlink cannot encode (PROTOCOL_VERSION, CURRENT_MODE…): id, CRC extra and payload."""

    def __init__(self, msgid: int, name: str, crc_extra: int, payload: bytes) -> None:
        super().__init__(msgid, name)
        self._raw = payload
        self._raw_crc_extra = crc_extra

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        return M.MAVLink_message._pack(
            self, mav, self._raw_crc_extra, self._raw
        )  # pymavlink framing, this id


def _attitude_target(v, t):
    f, i = v.fleet, v.i
    yaw = float(f.sp_yaw_rad[i]) if math.isfinite(f.sp_yaw_rad[i]) else float(f.yaw_rad[i])
    q = quat_wxyz_zyx(yaw, float(f.pitch_rad[i]), float(f.roll_rad[i]))
    thrust = 0.5 if f.motors_on[i] else 0.0
    return M.MAVLink_attitude_target_message, (
        _tb_ms(v, t), 0, list(q), 0.0, 0.0, float(f.yaw_rate_rad_s[i]), thrust
    )


def _distance_sensor(v, t):
    agl = max(v.home_down_m - v.snap.pos[v.i][2], 0.0)
    cm = int(min(agl, 40.0) * 100)
    return M.MAVLink_distance_sensor_message, (
        _tb_ms(v, t), 10, 4000, cm, M.MAV_DISTANCE_SENSOR_LASER, 0, M.MAV_SENSOR_ROTATION_PITCH_270, 0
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
    return M.MAVLink_estimator_status_message, (_tu(v, t), flags, 0.1, 0.1, 0.1, 0.1, 0.0, 0.0, 0.5, 0.5)


def _highres_imu(v, t):
    f, i = v.fleet, v.i
    return M.MAVLink_highres_imu_message, (
        _tu(v, t),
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


def _mission_current(v, t):
    n = v.missions.count(0) if getattr(v, "missions", None) is not None else 0
    return M.MAVLink_mission_current_message, (
        0, n, M.MISSION_STATE_NO_MISSION if n == 0 else M.MISSION_STATE_NOT_STARTED, 0
    )


def _odometry(v, t):
    snap, i = v.snap, v.i
    p, vel = v.to_local(snap.pos[i]), snap.vel[i]
    roll, pitch, yaw, yaw_rate = snap.att[i]
    q = quat_wxyz_zyx(yaw, pitch, roll)
    nan21 = [math.nan] * 21
    return M.MAVLink_odometry_message, (
        _tu(v, t),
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
    return M.MAVLink_ping_message, (_tu(v, t), v.ping_seq, 0, 0)


def _scaled_pressure(v, t):
    return M.MAVLink_scaled_pressure_message, (_tb_ms(v, t), 1013.25, 0.0, 2500, 0)


def _servo_output_raw(v, t):
    pwm = 1500 if v.fleet.motors_on[v.i] else 900
    return M.MAVLink_servo_output_raw_message, (
        int(_tu(v, t)) & 0xFFFFFFFF, 0, pwm, pwm, pwm, pwm, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
    )


def _system_time(v, t):
    return M.MAVLink_system_time_message, (0, _tb_ms(v, t))


def _timesync(v, t):
    return M.MAVLink_timesync_message, (0, int((t - v.boot_t) * 1e9))  # a request, as PX4 sends them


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


def _vibration(v, t):
    return M.MAVLink_vibration_message, (_tu(v, t), 0.01, 0.01, 0.01, 0, 0, 0)


def _gps_global_origin(v, t):
    lat, lon, alt = v.origin_geo
    return M.MAVLink_gps_global_origin_message, (lat, lon, alt, _tu(v, t))


def _flight_information(v, t):
    ap = v.autopilot
    arm_us = int((ap.armed_t - v.boot_t) * 1e6) if ap.armed else 0
    return M.MAVLink_flight_information_message, (_tb_ms(v, t), arm_us, 0, 0, 0)


def _storage_information(v, t):
    return M.MAVLink_storage_information_message, (
        _tb_ms(v, t), 0, 0, M.STORAGE_STATUS_EMPTY, 0.0, 0.0, 0.0, 0.0, 0.0, 0, b"", 0
    )


def _link_node_status(v, t):
    return RawMessage, (LINK_NODE_STATUS, "LINK_NODE_STATUS", 117, _U64.pack(_tu(v, t)) + bytes(18))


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


def _tu(v, t: float) -> int:
    return int((t - v.boot_t) * 1e6)


_U64 = struct.Struct("<Q")

_BUILDERS = {
    HEARTBEAT: _heartbeat,
    SYS_STATUS: _sys_status,
    BATTERY_STATUS: _battery_status,
    ATTITUDE: _attitude,
    ATTITUDE_QUATERNION: _attitude_quaternion,
    LOCAL_POSITION_NED: _local_position_ned,
    GLOBAL_POSITION_INT: _global_position_int,
    GPS_RAW_INT: _gps_raw_int,
    HOME_POSITION: _home_position,
    EXTENDED_SYS_STATE: _extended_sys_state,
    ALTITUDE: _altitude,
    GIMBAL_DEVICE_ATTITUDE_STATUS: _gimbal_device_attitude_status,
    POSITION_TARGET_LOCAL_NED: _position_target_local_ned,
    GIMBAL_MANAGER_INFORMATION: _gimbal_manager_information,
    GIMBAL_MANAGER_STATUS: _gimbal_manager_status,
    ATTITUDE_TARGET: _attitude_target,
    DISTANCE_SENSOR: _distance_sensor,
    ESTIMATOR_STATUS: _estimator_status,
    HIGHRES_IMU: _highres_imu,
    MISSION_CURRENT: _mission_current,
    ODOMETRY: _odometry,
    OPEN_DRONE_ID_LOCATION: _open_drone_id_location,
    OPEN_DRONE_ID_SYSTEM: _open_drone_id_system,
    PING: _ping,
    SCALED_PRESSURE: _scaled_pressure,
    SERVO_OUTPUT_RAW: _servo_output_raw,
    SYSTEM_TIME: _system_time,
    TIMESYNC: _timesync,
    VFR_HUD: _vfr_hud,
    VIBRATION: _vibration,
    GPS_GLOBAL_ORIGIN: _gps_global_origin,
    FLIGHT_INFORMATION: _flight_information,
    STORAGE_INFORMATION: _storage_information,
    LINK_NODE_STATUS: _link_node_status,
    PROTOCOL_VERSION: _protocol_version,
    TIME_ESTIMATE_TO_TARGET: _time_estimate_to_target,
    CURRENT_MODE: _current_mode,
}

#: messages REQUEST_MESSAGE can produce from the autopilot component (besides AUTOPILOT_VERSION)
BUILDABLE = frozenset(_BUILDERS)


def timesync_reply(msg, now_ns: int):
    """TIMESYNC request (tc1 == 0) -> reply with tc1 = our time (ns), ts1 echoed; else None."""
    if msg.tc1 != 0:
        return None
    return M.MAVLink_timesync_message(now_ns, msg.ts1)


# ----------------------------------------------------------------------------------------------
# Fleet-wide builders of the high-rate streams. At PX4's rates (ATTITUDE 100 Hz, the position
# streams 30–50 Hz on two links) most of the emulator's time went into building the same few
# messages vehicle by vehicle. These build one message type for every vehicle in one numpy pass
# per tick, from exactly the sources and with exactly the arithmetic of the per-vehicle builders
# above (snapshot / live fleet arrays, truncating ``int()``, half-even ``round``), into pymavlink's
# wire layout of the class; ``tests/unit/test_sim_messages.py`` checks the bytes are identical
# (the quaternions use numpy's cos/sin, equal to libm's here; where a SIMD build differs by an ulp
# of float64, the float32 on the wire almost never does).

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
        c.tb_ms = (since_boot * 1000).astype(np.int64) & 0xFFFFFFFF  # _tb_ms
        c.tu = (since_boot * 1e6).astype(np.int64)  # _tu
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

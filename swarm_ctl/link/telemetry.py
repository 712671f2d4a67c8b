"""The vehicle's state mirror (:class:`VehicleState` snapshots), waiting on it, and stream requests.

:class:`Telemetry` is the link's telemetry part: it keeps the fields the autopilot's messages
update (HEARTBEAT, LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT, EXTENDED_SYS_STATE,
HOME_POSITION, SYS_STATUS, BATTERY_STATUS, GIMBAL_DEVICE_ATTITUDE_STATUS) as plain values with
per-field update times, hands out frozen snapshots rebuilt only after a change, wakes
:meth:`Telemetry.wait_for` callers, and sends SET_MESSAGE_INTERVAL / REQUEST_MESSAGE.
Which messages reach it (identity, duplicate autopilots, signing) is the link core's business.

All times are the event loop's clock (``loop.time()``, s) unless the name says ``time_boot``
(the vehicle's own clock, which the emulator may run faster than real time).
"""

from __future__ import annotations

import asyncio
import logging
import math
import types
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.errors import LinkTimeout
from swarm_ctl.link import codec
from swarm_ctl.link.command import Commands
from swarm_ctl.wire.px4_modes import FlightMode, mode_name

log = logging.getLogger(__name__)

MAVLinkMessage = mavlink.MAVLink_message

_ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
_MM = 1000.0
_DEG_E7 = 1e7

#: Mirror fields kept as plain tuples internally and handed out as read-only arrays in snapshots.
_ARRAY_FIELDS = ("pos_ned_m", "vel_ned_m_s")


@dataclass(frozen=True, slots=True, eq=False)
class HomePosition:
    """HOME_POSITION: geodetic (deg, deg, m AMSL) and the same point in the local NED frame (m)."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    pos_ned_m: np.ndarray


def _ro(values: Iterable[float]) -> np.ndarray:
    arr = np.array(list(values), dtype=float)
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, slots=True, eq=False)
class VehicleState:
    """Snapshot of one vehicle's mirrored state (None = not received yet).

    Times (``*_s``) are the link's event-loop clock; ``updated_s[name]`` is when field ``name``
    was last updated; ``last_message_s`` is the last message of any kind from the autopilot (a
    finer link-loss signal than the 1 Hz heartbeat). ``time_boot_ms`` is the vehicle's clock from
    its last timestamped message (received at ``time_boot_host_s``); ``time_scale`` estimates
    vehicle seconds per host second (1 for real PX4, more for an emulator faster than real time).
    Angles in radians, NED, attitude ZYX (yaw from north towards east). Gimbal (yaw, pitch) is in
    the earth frame, pitch < 0 looking down.
    """

    system_id: int
    heartbeat_s: float | None = None
    last_message_s: float | None = None
    custom_mode: int | None = None
    mode: FlightMode | None = None
    armed: bool | None = None
    system_status: int | None = None
    landed_state: int | None = None
    time_boot_ms: int | None = None
    time_boot_host_s: float | None = None
    time_scale: float = 1.0
    pos_ned_m: np.ndarray | None = None
    vel_ned_m_s: np.ndarray | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_amsl_m: float | None = None
    relative_alt_m: float | None = None
    home: HomePosition | None = None
    roll_rad: float | None = None
    pitch_rad: float | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None
    gimbal_yaw_rad: float | None = None
    gimbal_pitch_rad: float | None = None
    battery_remaining_pct: float | None = None
    battery_voltage_v: float | None = None
    updated_s: types.MappingProxyType = field(default_factory=lambda: types.MappingProxyType({}))

    def age_s(self, name: str, now_s: float) -> float:
        """Seconds since field ``name`` was updated (inf if never)."""
        t = self.updated_s.get(name)
        return math.inf if t is None else now_s - t

    def silence_s(self, now_s: float) -> float:
        """Seconds since the autopilot last sent anything (inf before its first HEARTBEAT)."""
        if self.heartbeat_s is None or self.last_message_s is None:
            return math.inf
        return now_s - self.last_message_s

    @property
    def mode_name(self) -> str:
        return "UNKNOWN" if self.custom_mode is None else mode_name(self.custom_mode)

    @property
    def on_ground(self) -> bool | None:
        """EXTENDED_SYS_STATE says ON_GROUND (None when no landed state was received)."""
        return None if self.landed_state is None else self.landed_state == _ON_GROUND

    @property
    def altitude_above_home_m(self) -> float | None:
        """``−(pos_d − home_d)`` from the local position and home (None if either is missing)."""
        if self.pos_ned_m is None or self.home is None:
            return None
        return float(-(self.pos_ned_m[2] - self.home.pos_ned_m[2]))


class Telemetry:
    """The telemetry part of one link: the mirror of ``target_system``.

    ``loop()`` is the link's running loop (raises when the link is not started), ``check_fault()``
    raises the link's fatal fault if there is one; ``commands`` sends the stream requests.
    """

    def __init__(self, *, name: str, target_system: int, commands: Commands,
                 loop: Callable[[], asyncio.AbstractEventLoop], check_fault: Callable[[], None]) -> None:
        self.name = name
        self.target_system = target_system
        self._commands = commands
        self._loop = loop
        self._check_fault = check_fault
        self._fields: dict[str, object] = {}
        self._updated: dict[str, float] = {}
        self._snapshot: VehicleState | None = None
        self._changed = asyncio.Event()
        self._waiters = 0  # wait_for() calls blocked on _changed (no waiter: no Event churn)
        self._scale_ref: tuple[float, float] | None = None  # (host_s, vehicle_s) for time_scale
        self._time_scale = 1.0

    @property
    def state(self) -> VehicleState:
        """The latest :class:`VehicleState` snapshot (cheap; rebuilt only after changes)."""
        if self._snapshot is None:
            fields = dict(self._fields)
            for k in _ARRAY_FIELDS:
                v = fields.get(k)
                if v is not None:
                    fields[k] = _ro(v)
            self._snapshot = VehicleState(system_id=self.target_system, time_scale=self._time_scale,
                                          updated_s=types.MappingProxyType(dict(self._updated)),
                                          **fields)
        return self._snapshot

    async def wait_for(self, predicate: Callable[[VehicleState], bool], timeout_s: float,
                       what: str) -> VehicleState:
        """Wait until ``predicate(state)`` holds; returns that state.

        Raises :class:`LinkTimeout` (``what`` names the condition) after ``timeout_s`` and the
        link's fault if one appears meanwhile.
        """
        loop = self._loop()
        deadline = loop.time() + timeout_s
        while True:
            self._check_fault()
            st = self.state
            if predicate(st):
                return st
            remaining = deadline - loop.time()
            if remaining <= 0:
                raise LinkTimeout(f"{self.name}: {what} (mode {st.mode_name}, armed {st.armed}, "
                                  f"landed_state {st.landed_state})", timeout_s)
            ev = self._changed
            self._waiters += 1
            try:
                async with asyncio.timeout(remaining):
                    await ev.wait()
            except TimeoutError:
                pass
            finally:
                self._waiters -= 1

    def notify(self) -> None:
        """Wake the :meth:`wait_for` callers (they re-check their predicate)."""
        if not self._waiters:
            return  # nobody in wait_for(): the next one reads the state first anyway
        ev = self._changed
        self._changed = asyncio.Event()
        ev.set()

    # ---- stream requests ---------------------------------------------------------------------
    async def set_message_interval(self, message: int | str, rate_hz: float | None) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL: ``rate_hz`` > 0 sets the rate, 0 stops the stream, None
        restores the default. PX4 refuses HEARTBEAT (MAV_RESULT_FAILED -> CommandError)."""
        mid = codec.message_id(message)
        if rate_hz is None:
            interval_us = 0.0
        else:
            rate = float(codec.require_finite("rate_hz", rate_hz))
            if rate < 0:
                raise ValueError(f"rate_hz must be >= 0, got {rate_hz!r}")
            interval_us = -1.0 if rate == 0 else 1e6 / rate
        await self._commands.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (float(mid), interval_us))

    async def request_message(self, message: int | str) -> None:
        """MAV_CMD_REQUEST_MESSAGE: ask for one ``message`` (it arrives through the mirror/subscriptions)."""
        await self._commands.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE,
                                          (float(codec.message_id(message)),))

    def request_home(self) -> None:
        """One MAV_CMD_REQUEST_MESSAGE for HOME_POSITION (PX4 does not stream it), no ACK awaited."""
        self._commands.send_command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                                    (float(mavlink.MAVLINK_MSG_ID_HOME_POSITION),), 0)

    # ---- receive side (called by the link's dispatch) --------------------------------------------
    def _set(self, now: float, **values) -> None:
        self._fields.update(values)
        for k in values:
            self._updated[k] = now
        self._snapshot = None

    def _vehicle_time(self, now: float, time_boot_ms: int) -> None:
        f, u = self._fields, self._updated
        f["time_boot_ms"] = int(time_boot_ms)
        f["time_boot_host_s"] = u["time_boot_host_s"] = u["time_boot_ms"] = now
        ref = self._scale_ref
        vs = time_boot_ms / 1000.0
        if ref is None or vs < ref[1]:
            self._scale_ref = (now, vs)
        elif now - ref[0] >= 2.0:
            self._time_scale = (vs - ref[1]) / (now - ref[0])
            self._scale_ref = (now, vs)

    def on_gimbal_attitude(self, msg: MAVLinkMessage, now: float) -> None:
        """GIMBAL_DEVICE_ATTITUDE_STATUS (from the gimbal device or the autopilot) → earth-frame angles."""
        try:
            yaw, pitch = codec.gimbal_earth_yaw_pitch(msg.q, msg.flags, self._fields.get("yaw_rad"))
        except ValueError:
            return  # NaN quaternion = attitude unknown
        self._set(now, gimbal_pitch_rad=pitch, **({} if yaw is None else {"gimbal_yaw_rad": yaw}))
        self.notify()

    def heard_autopilot(self, now: float) -> None:
        """Anything from the (accepted) autopilot arrived: ``last_message_s``."""
        self._fields["last_message_s"] = now
        self._snapshot = None

    def on_autopilot_message(self, msg: MAVLinkMessage, now: float) -> None:
        """One message from the accepted autopilot into the mirror (types it does not mirror are ignored)."""
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            self._on_heartbeat(msg, now)
        elif mtype == "LOCAL_POSITION_NED":  # the hot path (50 Hz): plain dict writes
            f, u = self._fields, self._updated
            f["pos_ned_m"] = (msg.x, msg.y, msg.z)
            f["vel_ned_m_s"] = (msg.vx, msg.vy, msg.vz)
            u["pos_ned_m"] = u["vel_ned_m_s"] = now
            self._vehicle_time(now, msg.time_boot_ms)
        elif mtype == "ATTITUDE":
            f, u = self._fields, self._updated
            f["roll_rad"], f["pitch_rad"], f["yaw_rad"], f["yaw_rate_rad_s"] = (
                float(msg.roll), float(msg.pitch), float(msg.yaw), float(msg.yawspeed))
            u["roll_rad"] = u["pitch_rad"] = u["yaw_rad"] = u["yaw_rate_rad_s"] = now
            self._vehicle_time(now, msg.time_boot_ms)
        elif mtype == "GLOBAL_POSITION_INT":
            self._set(now, lat_deg=msg.lat / _DEG_E7, lon_deg=msg.lon / _DEG_E7, alt_amsl_m=msg.alt / _MM,
                      relative_alt_m=msg.relative_alt / _MM)
            self._vehicle_time(now, msg.time_boot_ms)
        elif mtype == "EXTENDED_SYS_STATE":
            self._set(now, landed_state=int(msg.landed_state))
        elif mtype == "HOME_POSITION":
            self._set(now, home=HomePosition(msg.latitude / _DEG_E7, msg.longitude / _DEG_E7,
                                             msg.altitude / _MM, _ro((msg.x, msg.y, msg.z))))
        elif mtype == "SYS_STATUS":
            vals = {}
            if msg.battery_remaining >= 0:
                vals["battery_remaining_pct"] = float(msg.battery_remaining)
            if msg.voltage_battery != 0xFFFF:
                vals["battery_voltage_v"] = msg.voltage_battery / _MM
            if not vals:
                return
            self._set(now, **vals)
        elif mtype == "BATTERY_STATUS":
            if msg.battery_remaining < 0:
                return
            self._set(now, battery_remaining_pct=float(msg.battery_remaining))
        else:
            return
        self.notify()

    def _on_heartbeat(self, msg: MAVLinkMessage, now: float) -> None:
        first = self._fields.get("heartbeat_s") is None
        custom = int(msg.custom_mode)
        armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        old_mode = self._fields.get("custom_mode")
        old_armed = self._fields.get("armed")
        self._set(now, heartbeat_s=now, custom_mode=custom, mode=FlightMode.from_custom_mode(custom),
                  armed=armed, system_status=int(msg.system_status))
        if first:
            log.info("%s: first HEARTBEAT from system %d (mode %s, armed %s)", self.name, self.target_system,
                     mode_name(custom), armed)
        elif old_mode != custom or old_armed != armed:
            log.info("%s: now %s, %s", self.name, mode_name(custom), "armed" if armed else "disarmed")

"""A small scripted MAVLink client for behaviour probes: the same code talks to real PX4 SITL and
to the emulator, so what it records can be compared item by item (:mod:`sim_bridge.conformance`).

It sends from an ephemeral UDP port to the autopilot's *bound* port (PX4: 14580+i / 18570+i; the
emulator: its bound address) — PX4 answers whoever sent last, so no fixed port is ever bound here.
Every received message is recorded with its arrival time (``loop.time()``), also ids pymavlink
cannot decode (``UNKNOWN_<id>``: PROTOCOL_VERSION, CURRENT_MODE, EVENT… — a probe must see them);
waiters are futures resolved from the receive callback (no polling, no sleeps).
"""

from __future__ import annotations

import asyncio
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

Address = tuple[str, int]

M = mavlink2
GCS_SYSID = 245  # what QGroundControl / MAVSDK use for a ground station
GCS_COMPID = M.MAV_COMP_ID_MISSIONPLANNER

Pred = Callable[[mavlink2.MAVLink_message], bool]


@dataclass(slots=True)
class Received:
    t: float  # loop time of arrival
    msg: mavlink2.MAVLink_message


@dataclass(slots=True)
class Unknown:
    """A frame pymavlink cannot decode (``UNKNOWN_<id>``): id, sender and raw frame kept."""

    msgid: int
    sysid: int
    compid: int
    frame: bytes

    def get_type(self) -> str:
        return f"UNKNOWN_{self.msgid}"

    def get_srcSystem(self) -> int:  # noqa: N802 - pymavlink's naming
        return self.sysid

    def get_srcComponent(self) -> int:  # noqa: N802
        return self.compid


def _unknown(m) -> Unknown | None:
    b = bytes(m.data)
    if len(b) >= 10 and b[0] == 0xFD:
        return Unknown(b[7] | b[8] << 8 | b[9] << 16, b[5], b[6], b)
    if len(b) >= 6 and b[0] == 0xFE:
        return Unknown(b[5], b[3], b[4], b)
    return None


#: how many received messages a :class:`ProbeClient` keeps (≈ 20 s of a vehicle's full telemetry)
LOG_MAX = 5000


class _Proto(asyncio.DatagramProtocol):
    def __init__(self, client: ProbeClient) -> None:
        self.client = client

    def datagram_received(self, data: bytes, addr) -> None:  # type: ignore[override]
        self.client._datagram(data)


@dataclass
class ProbeClient:
    """One client socket to one autopilot (system ``sysid``) at ``target`` (host, port)."""

    target: Address
    sysid: int
    #: the newest messages (``since``/``last`` look back seconds, not a whole flight): an unbounded log
    #: of a long flight made the garbage collector's full passes stall the process for 0.2 s and more
    log: deque[Received] = field(default_factory=lambda: deque(maxlen=LOG_MAX))
    _waiters: list[tuple[Pred, asyncio.Future]] = field(default_factory=list)
    _hb_task: asyncio.Task | None = None
    _transport: asyncio.DatagramTransport | None = None

    @classmethod
    async def open(cls, target: Address, sysid: int, *, heartbeat: bool = True) -> ProbeClient:
        self = cls(target, sysid)
        self._parser = M.MAVLink(None, 0, 0)
        self._parser.robust_parsing = True
        self._codecs: dict[tuple[int, int], M.MAVLink] = {}
        loop = asyncio.get_running_loop()
        self._transport, _ = await loop.create_datagram_endpoint(
            lambda: _Proto(self), local_addr=("127.0.0.1", 0)
        )
        if heartbeat:
            self._hb_task = loop.create_task(self._heartbeats())
        return self

    def _datagram(self, data: bytes) -> None:
        try:
            msgs = self._parser.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - a probe records what it can
            self._parser = M.MAVLink(None, 0, 0)
            self._parser.robust_parsing = True
            return
        for m in msgs:
            mtype = m.get_type()
            if mtype.startswith("UNKNOWN_"):
                m = _unknown(m)
            if m is not None and mtype != "BAD_DATA":
                self._on(m, None)

    def close(self) -> None:
        if self._hb_task is not None:
            self._hb_task.cancel()
        if self._transport is not None:
            self._transport.close()
        for _, fut in self._waiters:
            if not fut.done():
                fut.cancel()

    async def __aenter__(self) -> ProbeClient:
        return self

    async def __aexit__(self, *exc) -> None:
        self.close()

    # ---- receive ---------------------------------------------------------------------------
    @staticmethod
    def now() -> float:
        return asyncio.get_running_loop().time()

    def _on(self, msg, addr) -> None:
        if msg.get_srcSystem() != self.sysid:
            return
        self.log.append(Received(self.now(), msg))
        if self._waiters:
            keep = []
            for pred, fut in self._waiters:
                if fut.done():
                    continue
                if pred(msg):
                    fut.set_result(msg)
                else:
                    keep.append((pred, fut))
            self._waiters = keep

    async def wait(self, pred: Pred, timeout_s: float):
        """The next message (from now) matching ``pred``, or None after ``timeout_s``."""
        fut = asyncio.get_running_loop().create_future()
        self._waiters.append((pred, fut))
        try:
            return await asyncio.wait_for(fut, timeout_s)
        except TimeoutError:
            return None

    async def wait_type(self, mtype: str, timeout_s: float, pred: Pred | None = None):
        return await self.wait(lambda m: m.get_type() == mtype and (pred is None or pred(m)), timeout_s)

    def since(self, t0: float, mtype: str | None = None, compid: int | None = None) -> list[Received]:
        return [
            r
            for r in self.log
            if r.t >= t0
            and (mtype is None or r.msg.get_type() == mtype)
            and (compid is None or r.msg.get_srcComponent() == compid)
        ]

    async def collect(self, duration_s: float) -> list[Received]:
        """Everything received during the next ``duration_s`` seconds."""
        t0 = self.now()
        await asyncio.sleep(duration_s)  # a measurement window, not a wait for a condition
        return self.since(t0)

    # ---- send ------------------------------------------------------------------------------
    def send(self, msg, sysid: int = GCS_SYSID, compid: int = GCS_COMPID) -> None:
        mav = self._codecs.get((sysid, compid))
        if mav is None:
            mav = self._codecs[(sysid, compid)] = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if self._transport is not None and not self._transport.is_closing():
            self._transport.sendto(msg.pack(mav), self.target)

    async def _heartbeats(self) -> None:
        while True:
            self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
            await asyncio.sleep(1.0)

    async def command(
        self,
        command: int,
        params: list[float] | tuple[float, ...] = (),
        *,
        target_system: int | None = None,
        target_component: int = 1,
        use_int: bool = False,
        window_s: float = 0.4,
        frame: int = M.MAV_FRAME_GLOBAL,
    ) -> list[int]:
        """Send one COMMAND_LONG (or COMMAND_INT) and return every COMMAND_ACK result within ``window_s``."""
        p = list(params) + [0.0] * (7 - len(params))
        ts = self.sysid if target_system is None else target_system
        t0 = self.now()
        if use_int:
            x = int(p[4]) if math.isfinite(p[4]) else 0
            y = int(p[5]) if math.isfinite(p[5]) else 0
            self.send(
                M.MAVLink_command_int_message(
                    ts, target_component, frame, command, 0, 0, p[0], p[1], p[2], p[3], x, y, p[6]
                )
            )
        else:
            self.send(M.MAVLink_command_long_message(ts, target_component, command, 0, *p))
        first = await self.wait_type("COMMAND_ACK", window_s + 1.0, lambda m: m.command == command)
        if first is None:
            return []
        await asyncio.sleep(window_s)  # collect the second (commander) ACK, if any
        return [r.msg.result for r in self.since(t0, "COMMAND_ACK") if r.msg.command == command]

    def setpoint_velocity(self, vn: float, ve: float, vd: float, yaw_rad: float = math.nan,
                          acc_ne_m_s2: tuple[float, float] | None = None) -> None:
        """Velocity (+ yaw), yaw rate ignored; with ``acc_ne_m_s2`` a horizontal acceleration
        feed-forward too (the AX/AY bits cleared)."""
        mask = 0x0DC7 if math.isnan(yaw_rad) else 0x09C7  # velocity (+ yaw), ignore yaw rate
        acc = (0.0, 0.0) if acc_ne_m_s2 is None else acc_ne_m_s2
        if acc_ne_m_s2 is not None:
            mask &= ~(M.POSITION_TARGET_TYPEMASK_AX_IGNORE | M.POSITION_TARGET_TYPEMASK_AY_IGNORE)
        self.send(
            M.MAVLink_set_position_target_local_ned_message(
                0, self.sysid, 1, M.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, vn, ve, vd, acc[0], acc[1], 0,
                0.0 if math.isnan(yaw_rad) else yaw_rad, 0,
            )
        )

    def setpoint_raw(self, frame: int, mask: int, pos=(0, 0, 0), vel=(0, 0, 0), yaw=0.0, yaw_rate=0.0,
                     target_system: int | None = None) -> None:
        ts = self.sysid if target_system is None else target_system
        self.send(
            M.MAVLink_set_position_target_local_ned_message(
                0, ts, 1, frame, mask, *pos, *vel, 0, 0, 0, yaw, yaw_rate
            )
        )

    # ---- state -----------------------------------------------------------------------------
    def last(self, mtype: str):
        for r in reversed(self.log):
            if r.msg.get_type() == mtype and r.msg.get_srcComponent() == 1:
                return r.msg
        return None

    def mode(self) -> tuple[int, int, bool] | None:
        """(main, sub, armed) from the latest autopilot HEARTBEAT."""
        hb = self.last("HEARTBEAT")
        if hb is None:
            return None
        cm = hb.custom_mode
        return (cm >> 16) & 0xFF, (cm >> 24) & 0xFF, bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    async def wait_mode(self, main: int, sub: int | None, timeout_s: float, armed: bool | None = None):
        def ok(m) -> bool:
            if m.get_type() != "HEARTBEAT" or m.get_srcComponent() != 1:
                return False
            cm = m.custom_mode
            if (cm >> 16) & 0xFF != main or (sub is not None and (cm >> 24) & 0xFF != sub):
                return False
            return armed is None or bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) == armed

        cur = self.last("HEARTBEAT")
        if cur is not None and ok(cur):
            return cur
        return await self.wait(ok, timeout_s)

    def statustexts(self, t0: float) -> list[str]:
        return [r.msg.text for r in self.since(t0, "STATUSTEXT")]

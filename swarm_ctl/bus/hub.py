"""The swarm bus's socket: one per process, every datagram parsed and signature-checked once.

Security (``bus.signing``): with a mission key every frame is MAVLink 2-signed (link id = the
sender's system id, timestamps from the wall clock) and :class:`BusHub` drops, before any agent
sees them, frames that are unsigned, signed with another key or altered, on the wrong link id,
outside the replay window, or not newer than the newest accepted from that sender
(:class:`swarm_ctl.wire.signing.SignatureCheck`); each rejection is counted by reason
(:meth:`BusHub.security_report`, shown by ``mission status``) and logged at most once per reason
per 10 s. Garbage is counted in both modes. Rejected ground commands (COMMAND_LONG) are also counted
on their own, and every sender whose frames were rejected is listed by system id with its reasons
(``refused_systems``: a drone or a ground station with a foreign key shows up there).

Transport: UDP multicast on the loopback interface by default (group/port configurable), or UDP
broadcast (bound to the broadcast address, not to every interface). The hub hands every accepted
message to each local agent's endpoint (:mod:`swarm_ctl.bus.endpoint`), which recognises its own
echoes and duplicate system ids.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import struct
import time
from collections import Counter
from typing import Protocol

from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.config import SwarmBusConfig
from swarm_ctl.wire.ratelog import RateLimitedLog
from swarm_ctl.wire.signing import SignatureCheck, key_id, load_key

log = logging.getLogger(__name__)

BUS_RCVBUF_BYTES = 1 << 20
#: senders listed in ``refused_systems`` at most (bounded memory against forged system ids)
MAX_REFUSED_SYSTEMS = 64


def _open_socket(cfg: SwarmBusConfig) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    # room for ≈ 1000 datagrams: a stalled event loop (a loaded machine) must not drop bus traffic
    # at the 212 kB default (≈ 250 datagrams); the kernel caps it at net.core.rmem_max
    with contextlib.suppress(OSError):
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, BUS_RCVBUF_BYTES)
    if hasattr(socket, "SO_REUSEPORT"):
        with contextlib.suppress(OSError):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    if cfg.mode == "multicast":
        s.bind((cfg.group, cfg.port))
        mreq = struct.pack("4s4s", socket.inet_aton(cfg.group), socket.inet_aton(cfg.interface))
        s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(cfg.interface))
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, cfg.ttl)
    else:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        s.bind((cfg.broadcast_address, cfg.port))  # broadcasts to that address only, not every interface
    s.setblocking(False)
    return s


class BusListener(Protocol):
    """What a :class:`BusHub` hands every accepted message to: one agent's
    :class:`~swarm_ctl.bus.endpoint.SwarmBus`."""

    def on_message(self, m: mavlink2.MAVLink_message) -> None: ...


class _BusProtocol(asyncio.DatagramProtocol):
    def __init__(self, hub: BusHub) -> None:
        self._hub = hub

    def datagram_received(self, data: bytes, addr) -> None:  # type: ignore[override]
        self._hub._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        log.debug("swarm bus socket error: %s", exc)


_UNSET = object()


class BusHub:
    """One bus socket per process: every datagram is parsed (and, with a mission key, its signatures
    checked) once and handed to each local agent's :class:`~swarm_ctl.bus.endpoint.SwarmBus` (the
    agents of one process also hear each other through the multicast loop).

    ``key``: the mission key; by default loaded from ``cfg.signing`` (key file or environment
    variable; :class:`~swarm_ctl.errors.ConfigError` if it is named but unusable), None = unsigned.
    """

    def __init__(self, cfg: SwarmBusConfig, key: bytes | None | object = _UNSET) -> None:
        self.cfg = cfg
        self.dest = (cfg.group if cfg.mode == "multicast" else cfg.broadcast_address, cfg.port)
        self.buses: list[BusListener] = []
        self.key: bytes | None = (load_key(cfg.signing.key_file, cfg.signing.key_env)
                                  if key is _UNSET else key)  # type: ignore[assignment]
        self._check = None if self.key is None else SignatureCheck(
            self.key, window_s=cfg.signing.replay_window_s, expected_link_id=lambda sysid, _comp: sysid)
        self.accepted = 0
        #: bytes through the hub's socket each way, and when counting began (``mission status``)
        self.bytes_in = 0
        self.bytes_out = 0
        self._t0 = time.monotonic()
        self.rejected: Counter[str] = Counter()
        #: rejected COMMAND_LONG frames (ground commands) by reason
        self.rejected_commands: Counter[str] = Counter()
        #: system id -> rejections by reason, of every sender whose frames were rejected
        self.refused_systems: dict[int, Counter[str]] = {}
        self.last_rejected: dict[str, object] | None = None
        self._rejectlog = RateLimitedLog(log, 10.0)
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self._transport: asyncio.DatagramTransport | None = None
        self._opening: asyncio.Future | None = None

    @property
    def signed(self) -> bool:
        return self.key is not None

    @property
    def bad(self) -> int:
        """Unparseable input (garbage, bad CRC, truncated frames)."""
        return self.rejected["garbage"]

    async def open(self) -> BusHub:
        """Open the socket once: the agents of a process open their endpoints concurrently, and a
        second socket on the group would hand every datagram in twice (seen as replays)."""
        if self._transport is None:
            if self._opening is None:
                self._opening = asyncio.ensure_future(self._open())
            try:
                await asyncio.shield(self._opening)
            finally:
                if self._opening is not None and self._opening.done():
                    self._opening = None
        return self

    async def _open(self) -> None:
        if self._transport is None:
            loop = asyncio.get_running_loop()
            sock = _open_socket(self.cfg)
            self._transport, _ = await loop.create_datagram_endpoint(lambda: _BusProtocol(self), sock=sock)
            if self.signed:
                log.info("swarm bus %s %s:%d open, MAVLink 2 signed (key id %s, replay window %.1f s)",
                         self.cfg.mode, *self.dest, key_id(self.key), self.cfg.signing.replay_window_s)
            else:
                log.warning("swarm bus %s %s:%d open UNSIGNED: anyone who can send to it can steer the "
                            "swarm (set bus.signing.key_file; `swarm-ctl keygen PATH` writes a key)",
                            self.cfg.mode, *self.dest)

    def attach(self, bus: BusListener) -> None:
        if bus not in self.buses:
            self.buses.append(bus)

    def detach(self, bus: BusListener) -> None:
        if bus in self.buses:
            self.buses.remove(bus)

    def sendto(self, buf: bytes) -> None:
        if self._transport is None:
            raise OSError("swarm bus closed")
        self._transport.sendto(buf, self.dest)
        self.bytes_out += len(buf)

    def _reject(self, reason: str, addr, msg: mavlink2.MAVLink_message | None) -> None:
        self.rejected[reason] += 1
        if msg is not None:
            if msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_COMMAND_LONG:
                self.rejected_commands[reason] += 1
            sid = msg.get_srcSystem()
            if sid in self.refused_systems or len(self.refused_systems) < MAX_REFUSED_SYSTEMS:
                self.refused_systems.setdefault(sid, Counter())[reason] += 1
        who = "" if msg is None else \
            f" {msg.get_type()} from system {msg.get_srcSystem()}/{msg.get_srcComponent()}"
        src = f"{addr[0]}:{addr[1]}" if addr else "?"
        self.last_rejected = {"reason": reason, "address": src,
                              "system_id": None if msg is None else msg.get_srcSystem()}
        self._rejectlog.fault(f"swarm bus: rejected ({reason})", f"{src}{who}")

    def _on_datagram(self, data: bytes, addr=None) -> None:
        self.bytes_in += len(data)
        garbage = False
        try:
            msgs = self._parser.parse_buffer(data) or []
            garbage = self._parser.buf_len() > 0  # a datagram carries whole frames: rest = truncated
        except Exception:  # pymavlink raises assorted errors on garbage: count, never crash
            msgs, garbage = [], True
        if garbage:
            self._parser = mavlink2.MAVLink(None)
            self._parser.robust_parsing = True
        check = self._check
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                garbage = True
                continue
            if check is not None:
                reason = check.check(m)
                if reason is not None:
                    self._reject(reason, addr, m)
                    continue
            self.accepted += 1
            for bus in self.buses:
                bus.on_message(m)
        if garbage:  # counted once per datagram
            self._reject("garbage", addr, None)

    def security_report(self) -> dict[str, object]:
        """For ``mission status``: signing on/off, frames accepted, rejections by reason."""
        return {"signed": self.signed, "key_id": key_id(self.key) if self.key is not None else None,
                "replay_window_s": self.cfg.signing.replay_window_s if self.signed else None,
                "accepted": self.accepted, "rejected": sum(self.rejected.values()),
                "rejected_by_reason": dict(sorted(self.rejected.items())),
                "rejected_commands": sum(self.rejected_commands.values()),
                "rejected_commands_by_reason": dict(sorted(self.rejected_commands.items())),
                "refused_systems": {str(sid): dict(sorted(c.items()))
                                    for sid, c in sorted(self.refused_systems.items())},
                "last_rejected": self.last_rejected, **self.traffic()}

    def traffic(self) -> dict[str, float]:
        """Mean bytes/s in and out of this hub since it opened (every agent of the process shares it), and
        the counters themselves (a benchmark differences them over a window)."""
        dt = max(time.monotonic() - self._t0, 1e-3)
        return {"bytes_in_s": round(self.bytes_in / dt), "bytes_out_s": round(self.bytes_out / dt),
                "bytes_in": self.bytes_in, "bytes_out": self.bytes_out}

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

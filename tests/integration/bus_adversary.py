"""An adversary on the swarm bus (helpers, no tests): listens to the genuine traffic, records it, and
injects what issue 11 describes — spoofed neighbour positions, spoofed target estimates, replays of
the recorded bus, frames signed with a foreign key, and garbage — counting every frame it sends.

It needs no key: it learns where the victim is (and where the swarm thinks the target is) from the
bus itself (signing authenticates, it does not encrypt), and places a fake neighbour a few metres
north of the victim at every tick, so a swarm that believes it is pushed south continuously.
"""

from __future__ import annotations

import asyncio
import socket
import struct
import time
from collections import Counter, deque

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.wire.signing import enable_signing, refresh_timestamp

M_PER_DEG_LAT = 111_320.0
FOREIGN_KEY = bytes(range(100, 132))


def _codec(sysid: int, comp: int = 191) -> mavlink2.MAVLink:
    return mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=comp)


def _garbage(rng: np.random.Generator, n: int) -> bytes:
    """Random bytes that pymavlink parses into no valid message (checked)."""
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    while True:
        data = bytes(rng.integers(0, 256, n, dtype=np.uint8))
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - garbage may make pymavlink raise: still garbage
            msgs = []
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        if all(m.get_type() == "BAD_DATA" for m in msgs):
            return data


class BusAdversary:
    """Listen on ``group:port`` (loopback multicast) and inject at ``rate_hz`` (wall clock).

    ``sent`` counts frames by the rejection the receivers should give them: ``unsigned``,
    ``bad signature``, ``replay`` (recorded genuine frames: "replay" or "outside window"),
    ``garbage`` (datagrams)."""

    def __init__(self, group: str, port: int, *, victim: int = 1, impersonate: int = 2, fake: int = 9,
                 offset_north_m: float = 4.0, target_offset_east_m: float = 60.0, rate_hz: float = 20.0,
                 seed: int = 11) -> None:
        self.group, self.port = group, port
        self.victim, self.impersonate, self.fake = victim, impersonate, fake
        self.offset_north_m, self.target_offset_east_m = offset_north_m, target_offset_east_m
        self.rate_hz = rate_hz
        self.rng = np.random.default_rng(seed)
        self.sent: Counter[str] = Counter()
        self.victim_gpi: mavlink2.MAVLink_message | None = None
        self.target_ft: mavlink2.MAVLink_message | None = None
        self.recorded: deque[tuple[float, bytes, int]] = deque(maxlen=2000)  # (wall s, datagram, frames)
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self._unsigned = {s: _codec(s) for s in (fake, impersonate)}
        self._foreign = _codec(fake)
        enable_signing(self._foreign, FOREIGN_KEY, fake)
        self._forger = _codec(impersonate)
        enable_signing(self._forger, FOREIGN_KEY, impersonate)
        self._rx: socket.socket | None = None
        self._tx: socket.socket | None = None
        self._task: asyncio.Task | None = None

    # ---- sockets ------------------------------------------------------------------------------
    def open(self) -> BusAdversary:
        rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        rx.bind((self.group, self.port))
        mreq = struct.pack("4s4s", socket.inet_aton(self.group), socket.inet_aton("127.0.0.1"))
        rx.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        rx.setblocking(False)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        tx.bind(("127.0.0.1", 0))
        self._rx, self._tx = rx, tx
        asyncio.get_running_loop().add_reader(rx.fileno(), self._on_readable)
        return self

    def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
        if self._rx is not None:
            asyncio.get_running_loop().remove_reader(self._rx.fileno())
            self._rx.close()
            self._rx = None
        if self._tx is not None:
            self._tx.close()
            self._tx = None

    def _on_readable(self) -> None:
        own = self._tx.getsockname() if self._tx is not None else None
        while self._rx is not None:
            try:
                data, addr = self._rx.recvfrom(65535)
            except BlockingIOError:
                return
            if addr == own:
                continue  # our own injections come back on the loop
            try:
                msgs = [m for m in self._parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
            except Exception:  # noqa: BLE001
                msgs = []
                self._parser = mavlink2.MAVLink(None)
                self._parser.robust_parsing = True
            if not msgs:
                continue
            self.recorded.append((time.monotonic(), data, len(msgs)))
            for m in msgs:
                if m.get_srcSystem() == self.victim and m.get_type() == "GLOBAL_POSITION_INT":
                    self.victim_gpi = m
                elif m.get_type() == "FOLLOW_TARGET":
                    self.target_ft = m

    def _send(self, data: bytes, kind: str, frames: int = 1) -> None:
        self._tx.sendto(data, (self.group, self.port))  # type: ignore[union-attr]
        self.sent[kind] += frames

    @staticmethod
    def _pack(msg, mav: mavlink2.MAVLink) -> bytes:
        if mav.signing.sign_outgoing:
            refresh_timestamp(mav)
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return buf

    # ---- the attack ---------------------------------------------------------------------------
    def _fake_position(self, v: mavlink2.MAVLink_message, t_ms: int) -> mavlink2.MAVLink_message:
        dlat = self.offset_north_m / M_PER_DEG_LAT
        return mavlink2.MAVLink_global_position_int_message(
            t_ms, int(v.lat + dlat * 1e7), v.lon, v.alt, v.relative_alt, 0, 0, 0, 0)

    def _fake_target(self, ft: mavlink2.MAVLink_message, t_ms: int) -> mavlink2.MAVLink_message:
        dlon = self.target_offset_east_m / (M_PER_DEG_LAT * np.cos(np.radians(ft.lat / 1e7)))
        return mavlink2.MAVLink_follow_target_message(
            t_ms, 3, ft.lat, int(ft.lon + dlon * 1e7), ft.alt, [0.0, 0.0, 0.0], [1e-4, 1e-4, 1e-4],
            [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1e-4, 1e-4, 1e-4], 1)

    def tick(self) -> None:
        """One round of every injection kind (those whose ingredients were heard already). The fakes
        carry the swarm's own time — the last time stamp heard from the victim, and from the target
        estimate it copies — as an attacker who listens does: receivers read a neighbour's time
        stamps in their own clock (swarm_ctl.bus.peer_clock), so a fake on another clock would only
        look stale."""
        v = self.victim_gpi
        if v is not None:
            fake = self._fake_position(v, v.time_boot_ms)
            self._send(self._pack(fake, self._unsigned[self.fake]), "unsigned")          # new neighbour
            self._send(self._pack(fake, self._unsigned[self.impersonate]), "unsigned")   # a real one, moved
            self._send(self._pack(fake, self._foreign), "bad signature")                # foreign key
            self._forger.signing.timestamp = 2**48 - 1000                               # lock-out attempt
            self._send(self._pack(fake, self._forger), "bad signature")
        if self.target_ft is not None:
            fake_target = self._fake_target(self.target_ft, self.target_ft.timestamp)
            self._send(self._pack(fake_target, self._unsigned[self.fake]), "unsigned")
        old = [r for r in self.recorded if time.monotonic() - r[0] > 0.3]
        if old:
            _, data, n = old[int(self.rng.integers(len(old)))]
            self._send(data, "replay", n)
        self._send(_garbage(self.rng, int(self.rng.integers(8, 120))), "garbage")
        if v is not None:
            self._send(self._pack(self._fake_position(v, v.time_boot_ms), self._unsigned[self.fake])[:-5],
                       "garbage")

    async def run(self, duration_s: float) -> None:
        """Inject for ``duration_s`` wall seconds at ``rate_hz``."""
        period = 1.0 / self.rate_hz
        end = time.monotonic() + duration_s
        next_t = time.monotonic()
        while time.monotonic() < end:
            self.tick()
            next_t += period
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))

    def start(self, duration_s: float) -> asyncio.Task:
        self._task = asyncio.create_task(self.run(duration_s), name="bus-adversary")
        return self._task

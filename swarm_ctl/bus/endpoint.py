"""One agent's endpoint on the swarm bus: publishes its state, keeps its neighbour table.

Every agent receives its own datagrams back; they are recognised by system id and ignored. A
message carrying our system id that we did not send means a duplicate system id on the network: it
is logged loudly (once) and counted in :attr:`SwarmBus.duplicate_sysid`.

Ground stations (:mod:`swarm_ctl.bus.ground`): the time the endpoint last heard one (its HEARTBEAT or
a command) is :attr:`SwarmBus.ground_heard_s` (monotonic wall time), and every COMMAND_LONG addressed
to this agent goes to :attr:`SwarmBus.on_command`, which answers through :meth:`SwarmBus.send`.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.bus.codec import OwnState, decode_into, encode_own_state, encode_status
from swarm_ctl.bus.ground import addressed_to, is_ground
from swarm_ctl.bus.hub import BusHub
from swarm_ctl.bus.table import PeerTable
from swarm_ctl.config import SwarmBusConfig
from swarm_ctl.geometry.frames import Home, LocalGeodetic
from swarm_ctl.wire.signing import enable_signing, refresh_timestamp

log = logging.getLogger(__name__)


@dataclass(slots=True)
class BusStats:
    sent: int = 0
    received: int = 0
    own_echo: int = 0
    bad: int = 0
    send_errors: int = 0
    dropped_peers: list[int] = field(default_factory=list)


class SwarmBus:
    """One agent's endpoint on the swarm bus. ``home`` must be set before messages are used."""

    def __init__(self, cfg: SwarmBusConfig, system_id: int, stale_after_s: float, clock,
                 hub: BusHub | None = None, component_id: int | None = None) -> None:
        self.cfg = cfg
        self.system_id = system_id
        #: our source component (default ``bus.component_id``; a ground station is 190)
        self.component_id = cfg.component_id if component_id is None else component_id
        self.clock = clock
        self.table = PeerTable(system_id, stale_after_s)
        self._home: Home | None = None
        self._geo: LocalGeodetic | None = None
        self.stats = BusStats()
        self.duplicate_sysid = 0
        self._codec = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=self.component_id)
        self._sent_seq: deque[int] = deque(maxlen=64)
        self._hub = hub
        self._own_hub = hub is None
        self._open = False
        self._last_status_s = -1e9
        #: when a ground station was last heard (``time.monotonic()``, wall s: the ground's heartbeat
        #: is 1 Hz of wall time whatever the vehicle clock's rate); None = never
        self.ground_heard_s: float | None = None
        #: called with every COMMAND_LONG addressed to us (system id or 0, our component or 0)
        self.on_command: Callable[[mavlink2.MAVLink_message], None] | None = None

    @property
    def home(self) -> Home | None:
        return self._home

    @home.setter
    def home(self, home: Home | None) -> None:
        self._home = home
        self._geo = None if home is None else LocalGeodetic.about(home)

    @property
    def hub(self) -> BusHub | None:
        """The process's bus socket (its rejection counters are the agent's)."""
        return self._hub

    def to_geodetic(self, pos_ned_m) -> tuple[float, float, float] | None:
        """(lat°, lon°, alt m AMSL) of a point of our local frame (None before ``home`` is set)."""
        if self._geo is None:
            return None
        lat, lon, alt = self._geo.to_geodetic(pos_ned_m)
        return float(lat), float(lon), float(alt)

    async def open(self) -> SwarmBus:
        if self._open:
            return self
        if self._hub is None:
            self._hub = BusHub(self.cfg)
        await self._hub.open()
        if self._hub.key is not None:  # link id = our system id (one signing stream per vehicle)
            enable_signing(self._codec, self._hub.key, link_id=self.system_id)
        self._hub.attach(self)
        self._open = True
        return self

    def close(self) -> None:
        if self._hub is not None and self._open:
            self._hub.detach(self)
            if self._own_hub:
                self._hub.close()
        self._open = False

    def _send(self, msg: mavlink2.MAVLink_message) -> None:
        self._send_many([msg])

    def send(self, msgs: list[mavlink2.MAVLink_message]) -> None:
        """Send ``msgs`` as this agent (signed when the bus is), in one datagram."""
        self._send_many(msgs)

    def _send_many(self, msgs: list[mavlink2.MAVLink_message]) -> None:
        if not self._open or self._hub is None:
            return
        frames = []
        if self._codec.signing.sign_outgoing:
            refresh_timestamp(self._codec)
        for msg in msgs:
            frame = msg.pack(self._codec)
            self._sent_seq.append(frame[4])  # MAVLink 2: seq is byte 4
            self._codec.seq = (self._codec.seq + 1) % 256
            frames.append(frame)
        buf = b"".join(frames)
        try:
            self._hub.sendto(buf)
            self.stats.sent += 1
        except OSError as exc:
            self.stats.send_errors += 1
            log.debug("swarm bus send failed: %s", exc)

    def publish(self, own: OwnState, time_boot_ms: int, status_period_s: float = 1.0) -> None:
        """Send our state (and the status HEARTBEAT once per ``status_period_s``) — all frames of one
        publication in one datagram (one system call)."""
        if self._geo is None:
            return
        msgs = encode_own_state(own, self._geo, time_boot_ms)
        now = self.clock.now()
        if now - self._last_status_s >= status_period_s:
            self._last_status_s = now
            msgs.append(encode_status(own))
        self._send_many(msgs)

    def on_message(self, m: mavlink2.MAVLink_message) -> None:
        """One accepted bus message (from the :class:`~swarm_ctl.bus.hub.BusHub`)."""
        if m.get_srcSystem() == self.system_id:
            if m.get_srcComponent() == self.component_id and m.get_seq() in self._sent_seq:
                self.stats.own_echo += 1
            else:
                if self.duplicate_sysid == 0:
                    log.error("swarm bus: another agent uses system id %d — duplicate system ids "
                              "on one network; fix the mission config", self.system_id)
                self.duplicate_sysid += 1
            return
        self.stats.received += 1
        if is_ground(m):
            self.ground_heard_s = time.monotonic()
            if (m.get_msgId() == mavlink2.MAVLINK_MSG_ID_COMMAND_LONG and self.on_command is not None
                    and addressed_to(m, self.system_id, self.cfg.component_id)):
                self.on_command(m)
            return
        if self._geo is not None:
            decode_into(self.table, m, self._geo, self.clock.now())

    def prune(self) -> list[int]:
        gone = self.table.prune(self.clock.now())
        self.stats.dropped_peers.extend(gone)
        return gone

"""The link's core: the connection to one vehicle, our HEARTBEAT, sending, and the receive dispatch.

:class:`LinkCore` opens the wire (:func:`~swarm_ctl.wire.connect.open_endpoint`: UDP, TCP or serial;
or a backend's replacement from :meth:`LinkCore._open_wire`), sends HEARTBEAT at 1 Hz as
MAV_TYPE_ONBOARD_CONTROLLER from MAV_COMP_ID_ONBOARD_COMPUTER (191), answers TIMESYNC, knows which
source address is *the* autopilot (and refuses to work when two autopilots with the same system id
talk on the link: :class:`DuplicateSystemId`), and hands every received message to its parts:

* :attr:`LinkCore.signing` (:mod:`.signing`) checks it first when signing is required;
* :attr:`LinkCore.commands` (:mod:`.command`) gets the COMMAND_ACKs;
* :attr:`LinkCore.telemetry` (:mod:`.telemetry`) mirrors the autopilot's state;
* :attr:`LinkCore.subscriptions` (:mod:`.subscriptions`) gets everything accepted.

:class:`~swarm_ctl.link.vehicle_link.VehicleLink` adds the behaviour parts (action, offboard,
gimbal) and the public methods; those parts use the core's underscore helpers (``_send`` without
the fault check, ``_check_fault``, ``_require_loop``, ``_own_time_ms``), callers never do.
All times are the event loop's clock (``loop.time()``, s).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from typing import Self

from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.errors import LinkError, LinkTimeout
from swarm_ctl.link.command import Commands
from swarm_ctl.link.config import LinkConfig
from swarm_ctl.link.health import LinkHealth
from swarm_ctl.link.signing import LinkSigning, SigningError
from swarm_ctl.link.subscriptions import Subscriptions
from swarm_ctl.link.telemetry import Telemetry, VehicleState
from swarm_ctl.wire.connect import open_endpoint
from swarm_ctl.wire.endpoint import Address
from swarm_ctl.wire.signing import enable_signing, key_id
from swarm_ctl.wire.url import parse_url

log = logging.getLogger(__name__)

MAVLinkMessage = mavlink.MAVLink_message


class DuplicateSystemId(LinkError):
    """Two autopilots with the same system id talk on one link (``addresses`` lists both)."""

    def __init__(self, system_id: int, addresses: tuple[Address, Address]) -> None:
        super().__init__(f"two autopilots with system id {system_id} on one link: heartbeats from "
                         f"{addresses[0][0]}:{addresses[0][1]} and {addresses[1][0]}:{addresses[1][1]}"
                         " — give every vehicle its own MAV_SYS_ID; refusing to command either")
        self.system_id = system_id
        self.addresses = addresses


class LinkCore:
    """Connection, heartbeat, send and receive dispatch of one vehicle link (see the module docstring).

    ``url``: any endpoint URL of :mod:`swarm_ctl.wire.url` — ``udpin://HOST:PORT`` (bind, answer
    whoever talks), ``udpout://HOST:PORT``, ``tcpin://`` / ``tcpout://HOST:PORT``,
    ``serial:///dev/ttyX[:BAUD]``.
    ``target_system``: the autopilot's MAVLink system id. ``config``: :class:`LinkConfig`.
    ``name``: label in log lines (default ``vehicle<sysid>``).
    """

    #: backend name (``--link``)
    backend = "pymavlink"
    #: send our own HEARTBEAT (a backend whose library already does sets this False)
    _send_heartbeats = True
    #: answer TIMESYNC requests (likewise)
    _answer_timesync = True

    def __init__(self, url: str, target_system: int, *, config: LinkConfig | None = None,
                 name: str | None = None) -> None:
        if not 1 <= int(target_system) <= 255:
            raise ValueError(f"target_system must be in 1..255, got {target_system!r}")
        self.url = self._parse_url(url)
        self.target_system = int(target_system)
        self.config = config or LinkConfig()
        self.name = name or f"vehicle{self.target_system}"
        cfg = self.config
        self.own_system_id = cfg.own_system_id if cfg.own_system_id is not None else self.target_system
        self.own_component_id = cfg.own_component_id
        self.autopilot_component_id = cfg.autopilot_component_id
        self.camera_component_id = cfg.camera_component_id
        self._endpoint = None  # MavlinkEndpoint (or a backend's wire with send/close/local_address)
        self._tasks: list[asyncio.Task] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._t0 = 0.0
        # autopilot identity (duplicate detection)
        self._autopilot_addr: Address | None = None
        self._autopilot_addr_s = 0.0
        self._fault: LinkError | None = None
        self._alive_logged: bool | None = None
        self._batching = False
        # the receive-side parts
        self.health = LinkHealth()
        self.commands = Commands(name=self.name, config=cfg, target_system=self.target_system,
                                 own_system_id=self.own_system_id, own_component_id=self.own_component_id,
                                 send=self._send, loop=self._require_loop, check_fault=self._check_fault)
        self.telemetry = Telemetry(name=self.name, target_system=self.target_system, commands=self.commands,
                                   loop=self._require_loop, check_fault=self._check_fault)
        self.subscriptions = Subscriptions(name=self.name, target_system=self.target_system,
                                           queue_size=cfg.subscription_queue_size)
        # signing (config.signing_key): receive check, counters, autopilot evidence
        self.signing = None if cfg.signing_key is None else LinkSigning(
            name=self.name, key=cfg.signing_key, target_system=self.target_system,
            autopilot_component_id=self.autopilot_component_id, refuse_after=cfg.signing_refuse_after,
            notify=self.telemetry.notify)

    # ---- lifecycle ---------------------------------------------------------------------------
    async def start(self) -> Self:
        """Open the endpoint and start the heartbeat task. Raises LinkError if it cannot bind."""
        if self._endpoint is not None:
            return self
        self._loop = asyncio.get_running_loop()
        self._t0 = self._loop.time()
        self._endpoint = await self._open_wire()
        if self.config.signing_key is not None:
            if not hasattr(self._endpoint, "codec"):
                self._endpoint.close()
                raise LinkError(f"{self.name}: link signing needs the pymavlink backend ({self.backend} "
                                "owns its own MAVLink codec)")
            enable_signing(self._endpoint.codec(self.own_system_id, self.own_component_id),
                           self.config.signing_key, self.config.signing_link_id)
            log.info("%s: link signing required (key id %s)", self.name, key_id(self.config.signing_key))
        self._tasks.append(asyncio.create_task(self._heartbeat_loop(), name=f"{self.name}-heartbeat"))
        log.info("%s: %s link on %s (local %s:%d), own id %d/%d", self.name, self.backend, self.url,
                 *self._endpoint.local_address, self.own_system_id, self.own_component_id)
        return self

    @staticmethod
    def _parse_url(url: str):
        return parse_url(url)

    async def _open_wire(self):
        """Open the transport; it must offer ``send(msg, sysid, compid)``, ``close()`` and
        ``local_address`` and deliver every received message to ``self._on_message(msg, addr)``."""
        return await open_endpoint(self.url, on_message=self._on_message, name=self.name)

    async def close(self) -> None:
        """Stop the tasks, end subscriptions, close the socket (idempotent)."""
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            try:
                await t
            except asyncio.CancelledError:
                pass
        self._tasks.clear()
        self.subscriptions.close_all()
        if self._endpoint is not None:
            self._endpoint.close()
            if hasattr(self._endpoint, "wait_closed"):  # UDP: the port is free again when close() returns
                await self._endpoint.wait_closed()

    async def __aenter__(self) -> Self:
        return await self.start()

    async def __aexit__(self, *exc) -> None:
        await self.close()

    @property
    def endpoint(self):
        """The underlying transport endpoint (for statistics; do not send through it directly)."""
        if self._endpoint is None:
            raise LinkError(f"{self.name}: link not started (await link.start())")
        return self._endpoint

    def health_summary(self) -> dict:
        """Bytes/s each way, the needed streams' rates and which arrive too slowly, the transport's
        connection history (TCP, serial) and fault counts: the link part of ``mission status``."""
        ep = self._endpoint
        st = getattr(ep, "stats", None)
        out = self.health.summary(self.now_s(), getattr(st, "bytes_in", 0), getattr(st, "bytes_out", 0))
        out["transport"] = self.url.mode
        conn = getattr(ep, "link", None)
        if conn is not None:
            out["connection"] = conn.summary()
        faults = getattr(ep, "faults", None)
        out["faults"] = dict(faults) if faults else {}
        return out

    def now_s(self) -> float:
        """The link's clock (event loop time, s)."""
        return self._require_loop().time()

    # ---- link health -------------------------------------------------------------------------
    @property
    def link_alive(self) -> bool:
        """The autopilot (identified by its HEARTBEAT) sent anything within ``config.link_timeout_s``.

        Any message, not the HEARTBEAT alone: real PX4's 1 Hz HEARTBEAT has gaps up to 2.3 s at normal
        load while its 30–50 Hz position streams never paused > 0.7 s (measured on PX4 SITL).
        """
        return self.telemetry.state.silence_s(self.now_s()) < self.config.link_timeout_s

    @property
    def fault(self) -> LinkError | None:
        """A fatal link problem (duplicate system id) that makes every command refuse, or None."""
        return self._fault

    def _check_fault(self) -> None:
        if self._fault is not None:
            raise self._fault

    async def wait_ready(self, timeout_s: float) -> VehicleState:
        """Wait for a HEARTBEAT, a local position and the home position (HOME_POSITION is requested
        with MAV_CMD_REQUEST_MESSAGE every ``config.home_request_period_s`` until it arrives).

        Under required signing, raises :class:`SigningError` once the vehicle is refused.
        """
        loop = self._require_loop()
        deadline = loop.time() + timeout_s
        last_request = -math.inf

        def missing(st: VehicleState) -> list[str]:
            return [n for n, ok in (("heartbeat", st.heartbeat_s is not None),
                                    ("local position", st.pos_ned_m is not None),
                                    ("home", st.home is not None)) if not ok]

        while True:
            st = self.telemetry.state
            gaps = missing(st)
            if not gaps:
                log.info("%s: ready (mode %s, armed %s)", self.name, st.mode_name, st.armed)
                return st
            refusal = self._signing_refusal()
            if refusal:
                raise SigningError(refusal)
            now = loop.time()
            if now >= deadline:
                sig = f"; signing: {self.signing.summary()}" if self.signing is not None else ""
                raise LinkTimeout(f"{self.name} ready (missing: {', '.join(gaps)}{sig})", timeout_s)
            if st.heartbeat_s is not None and st.home is None and now - last_request >= \
                    self.config.home_request_period_s:
                last_request = now
                self.telemetry.request_home()
            next_request = last_request + self.config.home_request_period_s
            wait = (min(deadline, next_request) if math.isfinite(next_request) else deadline) - now
            try:
                n_gaps = len(gaps)
                # woken by a refusal too (unsigned HEARTBEATs change no state): refuse at once
                await self.telemetry.wait_for(
                    lambda s, n=n_gaps: len(missing(s)) < n or bool(self._signing_refusal()),
                    max(wait, 0.01), "ready")
            except LinkTimeout:
                pass

    def _signing_refusal(self) -> str | None:
        return None if self.signing is None else self.signing.refusal()

    # ---- sending -----------------------------------------------------------------------------
    def send(self, msg: MAVLinkMessage) -> None:
        """Send any message as our own component (for messages without a helper)."""
        self._check_fault()
        self._send(msg)

    def _require_loop(self) -> asyncio.AbstractEventLoop:
        if self._loop is None:
            raise LinkError(f"{self.name}: link not started (await link.start())")
        return self._loop

    def _own_time_ms(self) -> int:
        return int((self.now_s() - self._t0) * 1000.0)

    def _send(self, msg: MAVLinkMessage) -> None:
        if self._batching:
            self._endpoint.queue(msg, self.own_system_id, self.own_component_id)
        else:
            self.endpoint.send(msg, self.own_system_id, self.own_component_id)

    @contextlib.contextmanager
    def batch(self):
        """Messages sent inside go out together in one UDP datagram at the end (one system call,
        one wake-up of the autopilot's MAVLink thread — PX4 parses every frame of a datagram, and
        batches its own output the same way). A wire without ``queue``/``flush`` sends as usual."""
        ep = self.endpoint
        if self._batching or not hasattr(ep, "queue"):
            yield
            return
        self._batching = True
        try:
            yield
        finally:
            self._batching = False
            ep.flush()

    async def _heartbeat_loop(self) -> None:
        loop = self._require_loop()
        period = self.config.heartbeat_period_s
        hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                               mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                               mavlink.MAV_STATE_ACTIVE, 3)
        next_t = loop.time()
        while True:
            if self._send_heartbeats:
                self._send(hb)
            if self.signing is not None and not self.signing.signed_autopilot_hb:
                self._send(self.signing.setup_signing_message())
            alive = self.link_alive
            if self._alive_logged is not None and alive != self._alive_logged:
                if alive:
                    log.info("%s: link to system %d regained", self.name, self.target_system)
                else:
                    log.warning("%s: link to system %d lost (nothing from it for %.1f s)", self.name,
                                self.target_system, self.telemetry.state.silence_s(loop.time()))
            if alive or self._alive_logged is not None:
                self._alive_logged = alive
            next_t += period
            await asyncio.sleep(max(next_t - loop.time(), 0.0))

    # ---- receive dispatch --------------------------------------------------------------------
    def _on_message(self, msg: MAVLinkMessage, addr: Address) -> None:
        if self.signing is not None and not self.signing.accept(msg):
            return
        if msg.get_srcSystem() == self.target_system:
            self._handle_vehicle_message(msg, addr)
        self.subscriptions.deliver(msg)

    def _handle_vehicle_message(self, msg: MAVLinkMessage, addr: Address) -> None:
        now = self.now_s()
        mtype = msg.get_type()
        comp = msg.get_srcComponent()
        self.health.on_message(mtype, now)
        if mtype == "GIMBAL_DEVICE_ATTITUDE_STATUS":  # from the gimbal device or the autopilot
            self.telemetry.on_gimbal_attitude(msg, now)
        elif comp == self.autopilot_component_id:
            if mtype == "HEARTBEAT":
                if msg.type in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER) or \
                        msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                    return  # not an autopilot's heartbeat
                if not self._check_autopilot_address(addr, now):
                    return
            elif self._autopilot_addr is not None and addr != self._autopilot_addr:
                return  # a second autopilot with our system id: ignore its telemetry
            self.telemetry.heard_autopilot(now)
            if mtype == "COMMAND_ACK":
                self.commands.on_ack(msg)
            elif mtype == "TIMESYNC":
                # a request: answer with our ns, ts1 echoed (a stream may deliver before start() returns)
                if msg.tc1 == 0 and self._answer_timesync and self._endpoint is not None:
                    self._send(mavlink.MAVLink_timesync_message(int(self.now_s() * 1e9), msg.ts1))
            else:
                self.telemetry.on_autopilot_message(msg, now)
        elif mtype == "COMMAND_ACK" and self.commands.awaits_ack(msg.command):
            self.commands.on_ack(msg)  # an ACK from another component we addressed (camera, gimbal)

    def _check_autopilot_address(self, addr: Address, now: float) -> bool:
        known = self._autopilot_addr
        if known is None or addr == known or now - self._autopilot_addr_s > self.config.link_timeout_s:
            if known is not None and addr != known:
                log.warning("%s: autopilot moved from %s:%d to %s:%d", self.name, *known, *addr)
            self._autopilot_addr = addr
            self._autopilot_addr_s = now
            return True
        if self._fault is None:
            self._fault = DuplicateSystemId(self.target_system, (known, addr))
            log.error("%s: %s", self.name, self._fault)
            self.commands.fail_pending(self._fault)
            self.telemetry.notify()
        return False

"""The agent's link to one PX4 vehicle over MAVLink 2 (asyncio, pymavlink codec via the transport).

:class:`VehicleLink` talks to one autopilot (``target_system``, component 1) and its camera
(component 100) over one endpoint URL (``udpin://0.0.0.0:14540``, ``udpout://host:port``):

* sends HEARTBEAT at 1 Hz as MAV_TYPE_ONBOARD_CONTROLLER from MAV_COMP_ID_ONBOARD_COMPUTER (191);
* commands (COMMAND_LONG) matched to their COMMAND_ACK on the command id, retried with a growing
  per-attempt ACK timeout inside an overall deadline; IN_PROGRESS extends the wait; PX4's double
  ACK of mode commands (ACCEPTED from its MAVLink layer, then the commander's real result a few ms
  later) is handled by keeping the *last* ACK inside a short settle window;
* mode changes are confirmed from a HEARTBEAT received after the ACK, never from the ACK alone;
* a state mirror (:class:`VehicleState`, frozen snapshot with per-field update times);
* offboard helpers that refuse NaN/inf and a :meth:`VehicleLink.start_offboard` that checks the
  caller has streamed setpoints long and fast enough first (PX4 refuses OFFBOARD otherwise);
* message subscriptions (async iterators or callbacks) filtered by system/component;
* refuses to work when two autopilots with the same system id talk on the link.

Typical use (inside a running event loop; the library never creates one)::

    async with VehicleLink("udpin://0.0.0.0:14540", target_system=1) as link:
        await link.wait_ready(timeout_s=20)
        await link.arm()
        await link.takeoff(10.0)
        ...

All times in this module are the event loop's clock (``loop.time()``, seconds) unless the name
says ``time_boot`` (the vehicle's own clock, which the emulator may run faster than real time).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import logging
import math
import types
from collections.abc import AsyncIterator, Callable, Iterable
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.errors import CommandError, LinkError, LinkTimeout
from swarm_ctl.link import codec
from swarm_ctl.wire.px4_modes import FlightMode, do_set_mode_params, mode_name
from swarm_ctl.wire.signing import SignatureCheck, enable_signing, key_id, signing_timestamp
from swarm_ctl.wire.udp import Address, MavlinkEndpoint, parse_url

log = logging.getLogger(__name__)

MAVLinkMessage = mavlink.MAVLink_message
MessageCallback = Callable[[MAVLinkMessage], None]

_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
_IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS
_TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
_ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
_MM = 1000.0
_DEG_E7 = 1e7

#: Modes from which PX4 arms on the ground without further ado (LAND/RTL after landing and an
#: OFFBOARD left over from the last flight are refused — switch to HOLD first).
#: Mirror fields kept as plain tuples internally and handed out as read-only arrays in snapshots.
_ARRAY_FIELDS = ("pos_ned_m", "vel_ned_m_s")

ARMABLE_MODES = frozenset({FlightMode.HOLD, FlightMode.POSITION, FlightMode.ALTCTL, FlightMode.MANUAL,
                           FlightMode.STABILIZED, FlightMode.ACRO, FlightMode.MISSION, FlightMode.TAKEOFF})


# ---------------------------------------------------------------------------------------------
# errors specific to the link (all are swarm_ctl.errors.LinkError)
# ---------------------------------------------------------------------------------------------
class CommandTimeout(CommandError, LinkTimeout):
    """No final COMMAND_ACK before the command's deadline (``result`` is None)."""

    def __init__(self, command: int, timeout_s: float, attempts: int) -> None:
        LinkError.__init__(self, f"no COMMAND_ACK for {codec.command_name(command)} ({command}) after "
                                 f"{attempts} attempt(s) in {timeout_s:.1f} s")
        self.command = command
        self.result = None
        self.what = f"COMMAND_ACK of {codec.command_name(command)}"
        self.timeout_s = timeout_s
        self.attempts = attempts


class DuplicateSystemId(LinkError):
    """Two autopilots with the same system id talk on one link (``addresses`` lists both)."""

    def __init__(self, system_id: int, addresses: tuple[Address, Address]) -> None:
        super().__init__(f"two autopilots with system id {system_id} on one link: heartbeats from "
                         f"{addresses[0][0]}:{addresses[0][1]} and {addresses[1][0]}:{addresses[1][1]}"
                         " — give every vehicle its own MAV_SYS_ID; refusing to command either")
        self.system_id = system_id
        self.addresses = addresses


class SigningError(LinkError):
    """Signing is required on this link and the vehicle does not sign (or signs with another key)."""


class SetpointStreamError(LinkError):
    """OFFBOARD requested without a setpoint stream PX4 would accept (> 2 Hz for ≥ 1 s)."""


# ---------------------------------------------------------------------------------------------
# configuration and state
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class LinkConfig:
    """Tunables of :class:`VehicleLink` (seconds of the event loop's clock unless stated).

    ``own_system_id`` None = the vehicle's system id (a companion computer of that vehicle).
    ``gimbal_manager_component_id`` receives GIMBAL_MANAGER_SET_PITCHYAW (PX4 runs the gimbal
    manager in the autopilot, component 1).
    """

    own_system_id: int | None = None
    own_component_id: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    autopilot_component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    camera_component_id: int = mavlink.MAV_COMP_ID_CAMERA
    gimbal_manager_component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    heartbeat_period_s: float = 1.0
    link_timeout_s: float = 3.0
    ack_timeout_s: float = 0.4
    ack_backoff: float = 2.0
    command_retries: int = 4
    command_deadline_s: float = 5.0
    ack_settle_s: float = 0.1
    mode_confirm_s: float = 3.0
    arm_timeout_s: float = 10.0
    offboard_timeout_s: float = 10.0
    offboard_min_stream_s: float = 1.0
    offboard_min_rate_hz: float = 2.0
    retry_delay_s: float = 0.25
    #: PX4 is ready to arm ≈ 4 s after boot: a 1 s step overshot that by up to 1 s (measured on SITL)
    retry_delay_max_s: float = 0.5
    home_request_period_s: float = 1.0
    subscription_queue_size: int = 64
    #: MAVLink 2 signing key of this link (32 bytes; never shown in repr). Set = signing *required*:
    #: SETUP_SIGNING is sent to the autopilot, everything we send is signed, and every received frame
    #: must carry a valid signature with a newer timestamp (others are dropped and counted).
    signing_key: bytes | None = field(default=None, repr=False)
    signing_link_id: int = 1
    #: refuse the link (SigningError) after this many unsigned autopilot HEARTBEATs and no signed one
    signing_refuse_after: int = 3

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name.endswith("_id"):
                if v is not None and not 0 <= v <= 255:
                    raise ValueError(f"LinkConfig.{f.name} must be in 0..255, got {v!r}")
            elif isinstance(v, float) and not (math.isfinite(v) and v > 0):
                raise ValueError(f"LinkConfig.{f.name} must be finite and > 0, got {v!r}")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError("LinkConfig.signing_key must be 32 bytes")
        if self.command_retries < 0 or self.subscription_queue_size < 1:
            raise ValueError("LinkConfig.command_retries must be >= 0 and subscription_queue_size >= 1")
        if self.ack_backoff < 1.0:
            raise ValueError(f"LinkConfig.ack_backoff must be >= 1, got {self.ack_backoff!r}")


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


# ---------------------------------------------------------------------------------------------
# subscriptions
# ---------------------------------------------------------------------------------------------
class MessageSubscription:
    """Bounded async stream of MAVLink messages of one type (oldest dropped when full).

    Use as ``async for msg in sub`` or ``await sub.get(timeout_s)``; close it (or use
    ``with link.subscribe(...) as sub``) to unsubscribe. Iteration ends when the link closes.
    """

    _CLOSED = object()

    def __init__(self, link: VehicleLink, msg_type: str | None, system: int | None,
                 component: int | None, maxsize: int) -> None:
        self.msg_type = msg_type
        self.system = system
        self.component = component
        self.dropped = 0
        self._link = link
        self._queue: asyncio.Queue = asyncio.Queue(maxsize=maxsize)
        self._closed = False

    def matches(self, msg: MAVLinkMessage) -> bool:
        return ((self.system is None or msg.get_srcSystem() == self.system)
                and (self.component is None or msg.get_srcComponent() == self.component))

    def _push(self, item) -> None:
        if self._queue.full():
            self._queue.get_nowait()
            self.dropped += 1
        self._queue.put_nowait(item)

    async def get(self, timeout_s: float | None = None) -> MAVLinkMessage:
        """Next message; :class:`LinkTimeout` after ``timeout_s``; :class:`LinkError` once closed."""
        if self._closed and self._queue.empty():
            raise LinkError(f"subscription to {self.msg_type} is closed")
        try:
            async with asyncio.timeout(timeout_s):
                item = await self._queue.get()
        except TimeoutError:
            raise LinkTimeout(f"{self.msg_type} from system {self.system} component {self.component}",
                              timeout_s or 0.0) from None
        if item is self._CLOSED:
            self._queue.put_nowait(item)  # keep later get() calls failing too
            raise LinkError(f"subscription to {self.msg_type} is closed")
        return item

    def __aiter__(self) -> AsyncIterator[MAVLinkMessage]:
        return self

    async def __anext__(self) -> MAVLinkMessage:
        try:
            return await self.get()
        except LinkTimeout:  # pragma: no cover - get() without timeout never times out
            raise
        except LinkError:
            raise StopAsyncIteration from None

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._link._unsubscribe(self)
            self._push(self._CLOSED)

    def __enter__(self) -> MessageSubscription:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(slots=True)
class _Callback:
    fn: MessageCallback
    msg_type: str | None
    system: int | None
    component: int | None

    def matches(self, msg: MAVLinkMessage) -> bool:
        return ((self.system is None or msg.get_srcSystem() == self.system)
                and (self.component is None or msg.get_srcComponent() == self.component))


# ---------------------------------------------------------------------------------------------
# the link
# ---------------------------------------------------------------------------------------------
class VehicleLink:
    """Asyncio MAVLink link to one PX4 vehicle. Construct, then ``await start()`` (or ``async with``).

    ``url``: ``udpin://HOST:PORT`` (bind, answer whoever talks) or ``udpout://HOST:PORT``.
    ``target_system``: the autopilot's MAVLink system id. ``config``: :class:`LinkConfig`.
    ``name``: label in log lines (default ``vehicle<sysid>``).

    The wire is :class:`~swarm_ctl.wire.udp.MavlinkEndpoint`; a subclass may replace it by
    overriding :meth:`_open_wire` (see :mod:`swarm_ctl.link.mavsdk_link`).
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
        # state mirror
        self._fields: dict[str, object] = {}
        self._updated: dict[str, float] = {}
        self._snapshot: VehicleState | None = None
        self._changed = asyncio.Event()
        self._waiters = 0  # wait_for() calls blocked on _changed (no waiter: no Event churn)
        self._scale_ref: tuple[float, float] | None = None  # (host_s, vehicle_s) for time_scale
        self._time_scale = 1.0
        # autopilot identity (duplicate detection)
        self._autopilot_addr: Address | None = None
        self._autopilot_addr_s = 0.0
        self._fault: LinkError | None = None
        self._alive_logged: bool | None = None
        # commands
        self._cmd_locks: dict[int, asyncio.Lock] = collections.defaultdict(asyncio.Lock)
        self._ack_queues: dict[int, asyncio.Queue] = {}
        # setpoint stream bookkeeping
        self._sp_times: collections.deque[float] = collections.deque(maxlen=256)
        self._sp_run_start: float | None = None
        self._batching = False
        # subscriptions
        self._subs: list[MessageSubscription] = []
        self._callbacks: list[_Callback] = []
        # signing (config.signing_key): receive check, counters (reason -> count), autopilot evidence
        self._sig_check = None if cfg.signing_key is None else SignatureCheck(cfg.signing_key)
        self.signing_rejected: collections.Counter[str] = collections.Counter()
        self._signed_autopilot_hb = 0
        self._unsigned_autopilot_hb = 0

    # ---- lifecycle ---------------------------------------------------------------------------
    async def start(self) -> VehicleLink:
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
        return await MavlinkEndpoint.from_url(self.url, on_message=self._on_message, name=self.name)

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
        for sub in list(self._subs):
            sub.close()
        if self._endpoint is not None:
            self._endpoint.close()

    async def __aenter__(self) -> VehicleLink:
        return await self.start()

    async def __aexit__(self, *exc) -> None:
        await self.close()

    @property
    def endpoint(self):
        """The underlying transport endpoint (for statistics; do not send through it directly)."""
        if self._endpoint is None:
            raise LinkError(f"{self.name}: link not started (await link.start())")
        return self._endpoint

    def now_s(self) -> float:
        """The link's clock (event loop time, s)."""
        return self._require_loop().time()

    # ---- state -------------------------------------------------------------------------------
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

    @property
    def link_alive(self) -> bool:
        """The autopilot (identified by its HEARTBEAT) sent anything within ``config.link_timeout_s``.

        Any message, not the HEARTBEAT alone: real PX4's 1 Hz HEARTBEAT has gaps up to 2.3 s at normal
        load while its 30–50 Hz position streams never paused > 0.7 s (measured on PX4 SITL).
        """
        return self.state.silence_s(self.now_s()) < self.config.link_timeout_s

    @property
    def fault(self) -> LinkError | None:
        """A fatal link problem (duplicate system id) that makes every command refuse, or None."""
        return self._fault

    async def wait_for(self, predicate: Callable[[VehicleState], bool], timeout_s: float,
                       what: str) -> VehicleState:
        """Wait until ``predicate(state)`` holds; returns that state.

        Raises :class:`LinkTimeout` (``what`` names the condition) after ``timeout_s`` and the
        link's :attr:`fault` if one appears meanwhile.
        """
        loop = self._require_loop()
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

    async def wait_ready(self, timeout_s: float) -> VehicleState:
        """Wait for a HEARTBEAT, a local position and the home position (HOME_POSITION is requested
        with MAV_CMD_REQUEST_MESSAGE every ``config.home_request_period_s`` until it arrives)."""
        loop = self._require_loop()
        deadline = loop.time() + timeout_s
        last_request = -math.inf

        def missing(st: VehicleState) -> list[str]:
            return [n for n, ok in (("heartbeat", st.heartbeat_s is not None),
                                    ("local position", st.pos_ned_m is not None),
                                    ("home", st.home is not None)) if not ok]

        while True:
            st = self.state
            gaps = missing(st)
            if not gaps:
                log.info("%s: ready (mode %s, armed %s)", self.name, st.mode_name, st.armed)
                return st
            refusal = self._signing_refusal()
            if refusal:
                raise SigningError(refusal)
            now = loop.time()
            if now >= deadline:
                sig = f"; signing: {self._signing_summary()}" if self._sig_check is not None else ""
                raise LinkTimeout(f"{self.name} ready (missing: {', '.join(gaps)}{sig})", timeout_s)
            if st.heartbeat_s is not None and st.home is None and now - last_request >= \
                    self.config.home_request_period_s:
                last_request = now
                self._send_command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                                   (float(mavlink.MAVLINK_MSG_ID_HOME_POSITION),), 0)
            next_request = last_request + self.config.home_request_period_s
            wait = (min(deadline, next_request) if math.isfinite(next_request) else deadline) - now
            try:
                n_gaps = len(gaps)
                # woken by a refusal too (unsigned HEARTBEATs change no state): refuse at once
                await self.wait_for(lambda s, n=n_gaps: len(missing(s)) < n or bool(self._signing_refusal()),
                                    max(wait, 0.01), "ready")
            except LinkTimeout:
                pass

    # ---- subscriptions -----------------------------------------------------------------------
    def subscribe(self, msg_type: str | None, *, component: int | None = None,
                  system: int | None = -1, maxsize: int | None = None) -> MessageSubscription:
        """Stream of messages of ``msg_type`` (e.g. ``"CAMERA_TRACKING_IMAGE_STATUS"``; None = all).

        ``system`` defaults (-1) to the target system; None = any system. ``component`` None = any
        (e.g. ``component=link.camera_component_id`` for the camera).
        """
        sub = MessageSubscription(self, msg_type.upper() if msg_type else None,
                                  self.target_system if system == -1 else system, component,
                                  maxsize or self.config.subscription_queue_size)
        self._subs.append(sub)
        return sub

    def add_message_callback(self, msg_type: str | None, callback: MessageCallback, *,
                             component: int | None = None, system: int | None = -1) -> Callable[[], None]:
        """Call ``callback(msg)`` synchronously for every matching message; returns the remover.

        Keep callbacks short and non-blocking; an exception in one is logged and swallowed.
        """
        cb = _Callback(callback, msg_type.upper() if msg_type else None,
                       self.target_system if system == -1 else system, component)
        self._callbacks.append(cb)

        def remove() -> None:
            if cb in self._callbacks:
                self._callbacks.remove(cb)
        return remove

    def _unsubscribe(self, sub: MessageSubscription) -> None:
        if sub in self._subs:
            self._subs.remove(sub)

    # ---- commands ----------------------------------------------------------------------------
    async def command_long(self, command: int, params: tuple[float, ...] | list[float] = (), *,
                           component: int | None = None, timeout_s: float | None = None,
                           retries: int | None = None, settle_s: float = 0.0
                           ) -> mavlink.MAVLink_command_ack_message:
        """Send COMMAND_LONG and return its final ACCEPTED COMMAND_ACK.

        The ACK is matched on ``command`` from the target system (addressed to us or broadcast).
        Attempt k waits ``ack_timeout_s · ack_backoff^k`` for an ACK, then resends with
        ``confirmation = k``; at most ``retries`` resends inside ``timeout_s`` overall. IN_PROGRESS
        stops the resending and waits for the final result until the deadline. With ``settle_s``,
        later ACKs of the same command inside that window replace the first (PX4's double ACK).

        Raises :class:`CommandError` (``result`` = the MAV_RESULT) when refused,
        :class:`CommandTimeout` (a CommandError and a LinkTimeout) when no final ACK came.
        """
        self._check_fault()
        cfg = self.config
        loop = self._require_loop()
        timeout_s = cfg.command_deadline_s if timeout_s is None else timeout_s
        retries = cfg.command_retries if retries is None else retries
        component = self.autopilot_component_id if component is None else component
        name = codec.command_name(command)
        codec.command_long(command, params, target_system=self.target_system,
                           target_component=component)  # validate before taking the lock
        deadline = loop.time() + timeout_s
        async with self._cmd_locks[command]:
            queue: asyncio.Queue = asyncio.Queue()
            self._ack_queues[command] = queue
            try:
                ack = None
                attempt = 0
                wait_s = cfg.ack_timeout_s
                in_progress = False
                while ack is None:
                    self._check_fault()
                    if not in_progress:
                        self._send_command(command, params, attempt, component)
                    attempt_end = deadline if in_progress else min(deadline, loop.time() + wait_s)
                    got = await self._next_ack(queue, attempt_end)
                    if got is not None and got.result == _IN_PROGRESS:
                        if not in_progress:
                            log.debug("%s: %s in progress (%d%%)", self.name, name, got.progress)
                        in_progress = True
                        continue
                    if got is not None:
                        ack = got
                        break
                    if loop.time() >= deadline or (not in_progress and attempt >= retries):
                        raise CommandTimeout(command, timeout_s, attempt + 1)
                    if not in_progress:
                        attempt += 1
                        wait_s *= cfg.ack_backoff
                        log.debug("%s: no ACK for %s, resending (attempt %d)", self.name, name, attempt + 1)
                settle_end = loop.time() + settle_s
                while settle_s > 0:
                    later = await self._next_ack(queue, settle_end)
                    if later is None:
                        break
                    if later.result != _IN_PROGRESS:
                        if later.result != ack.result:
                            log.info("%s: %s ACK %s replaced by later ACK %s", self.name, name,
                                     codec.result_name(ack.result), codec.result_name(later.result))
                        ack = later
            finally:
                self._ack_queues.pop(command, None)
        if ack.result != _ACCEPTED:
            raise CommandError(command, ack.result, f"{self.name}: {name} ({command}) refused: "
                                                    f"{codec.result_name(ack.result)}")
        return ack

    async def set_mode(self, mode: FlightMode, *, timeout_s: float | None = None) -> None:
        """MAV_CMD_DO_SET_MODE to ``mode``, confirmed by a HEARTBEAT received after the ACK.

        Raises :class:`CommandError` when refused (the last of PX4's two ACKs counts) and
        :class:`LinkTimeout` when no HEARTBEAT shows ``mode`` within ``config.mode_confirm_s``.
        A lost ACK is forgiven when the HEARTBEAT shows the mode anyway.
        """
        if not isinstance(mode, FlightMode):
            raise TypeError(f"mode must be a FlightMode, got {mode!r}")
        loop = self._require_loop()
        t_sent = loop.time()
        try:
            await self.command_long(mavlink.MAV_CMD_DO_SET_MODE, do_set_mode_params(mode),
                                    timeout_s=timeout_s, settle_s=self.config.ack_settle_s)
        except CommandTimeout:
            st = self.state
            if st.mode is not mode or (st.heartbeat_s or -math.inf) < t_sent:
                raise
            log.warning("%s: no ACK for mode %s but HEARTBEAT shows it", self.name, mode.name)
            return
        t_ack = loop.time()
        await self.wait_for(lambda s: s.mode is mode and (s.heartbeat_s or -math.inf) >= t_ack,
                            self.config.mode_confirm_s, f"HEARTBEAT showing {mode.name}")
        log.info("%s: mode %s", self.name, mode.name)

    async def hold(self) -> None:
        """Switch to HOLD (PX4 AUTO.LOITER), confirmed by HEARTBEAT."""
        await self.set_mode(FlightMode.HOLD)

    async def arm(self, *, timeout_s: float | None = None) -> None:
        """Arm (MAV_CMD_COMPONENT_ARM_DISARM), confirmed by HEARTBEAT.

        On the ground in a mode PX4 will not arm from (LAND/RTL after a landing, an OFFBOARD left
        over from the last flight without setpoints streaming) it switches to HOLD first.
        TEMPORARILY_REJECTED (PX4 not ready yet, ~4 s after boot) is retried with backoff until
        ``timeout_s`` (default ``config.arm_timeout_s``). PX4 disarms again after ~10 s on the
        ground (COM_DISARM_PRFLT): take off promptly.
        """
        loop = self._require_loop()
        deadline = loop.time() + (self.config.arm_timeout_s if timeout_s is None else timeout_s)
        st = self.state
        if st.armed:
            return
        streaming_offboard = st.mode is FlightMode.OFFBOARD and self.setpoint_stream_ok()
        if st.mode not in ARMABLE_MODES and not streaming_offboard:
            log.info("%s: in %s on the ground: switching to HOLD before arming", self.name, st.mode_name)
            await self.set_mode(FlightMode.HOLD, timeout_s=max(deadline - loop.time(), 0.1))
        await self._retry_temporarily_rejected(
            lambda remaining: self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0),
                                                timeout_s=min(remaining, self.config.command_deadline_s)),
            deadline, "arming")
        t_ack = loop.time()
        await self.wait_for(lambda s: bool(s.armed) and (s.heartbeat_s or -math.inf) >= t_ack,
                            max(deadline - loop.time(), self.config.mode_confirm_s),
                            "HEARTBEAT showing armed")
        log.info("%s: armed (PX4 disarms after ~10 s on the ground without a takeoff)", self.name)

    async def disarm(self, force: bool = False) -> None:
        """Disarm (``force`` sends param2 = 21196: disarm even in the air), confirmed by HEARTBEAT.

        PX4 then reverts to the last requested mode (often OFFBOARD); :meth:`arm` handles that.
        """
        await self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                (0.0, codec.FORCE_ARM_DISARM_MAGIC if force else 0.0))
        t_ack = self.now_s()
        await self.wait_for(lambda s: s.armed is False and (s.heartbeat_s or -math.inf) >= t_ack,
                            self.config.mode_confirm_s, "HEARTBEAT showing disarmed")
        log.info("%s: disarmed%s", self.name, " (forced)" if force else "")

    async def takeoff(self, alt_m: float | None = None, *, timeout_s: float | None = None) -> None:
        """MAV_CMD_NAV_TAKEOFF to ``alt_m`` above home (None = PX4's MIS_TAKEOFF_ALT).

        Arms first when needed (also after PX4's auto-disarm on the ground — NAV_TAKEOFF while
        disarmed is ACCEPTED but nothing flies). PX4 wants an AMSL altitude in param7:
        ``home.alt_amsl_m + alt_m`` (home is needed). Returns once HEARTBEAT shows TAKEOFF or the
        landed state leaves ON_GROUND; wait for the altitude with :meth:`wait_for`.
        """
        if alt_m is not None:
            alt_m = float(codec.require_finite("alt_m", alt_m))
            if alt_m <= 0:
                raise ValueError(f"alt_m must be > 0 above home, got {alt_m!r}")
            home = self.state.home
            if home is None:
                raise LinkError(f"{self.name}: takeoff to {alt_m} m needs the home position "
                                "(wait_ready first)")
            alt_amsl_m = home.alt_amsl_m + alt_m
        else:
            alt_amsl_m = math.nan
        if not self.state.armed:
            await self.arm(timeout_s=timeout_s)
        t_sent = self.now_s()
        # param1 pitch 0, param4 yaw NaN (keep heading), param5/6 NaN (here), param7 AMSL altitude
        await self.command_long(mavlink.MAV_CMD_NAV_TAKEOFF,
                                (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, alt_amsl_m),
                                timeout_s=timeout_s)
        await self.wait_for(
            lambda s: (s.heartbeat_s or -math.inf) >= t_sent and bool(s.armed) and (
                s.mode is FlightMode.TAKEOFF or s.landed_state not in (None, _ON_GROUND)),
            self.config.mode_confirm_s, "HEARTBEAT showing TAKEOFF / landed state leaving the ground")
        log.info("%s: taking off to %s", self.name, "MIS_TAKEOFF_ALT" if alt_m is None else f"{alt_m:.1f} m")

    async def land(self) -> None:
        """MAV_CMD_NAV_LAND here, confirmed by HEARTBEAT showing LAND."""
        await self.command_long(mavlink.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, 0.0))
        await self._confirm_modes((FlightMode.LAND,), "LAND")

    async def return_to_launch(self) -> None:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH, confirmed by HEARTBEAT showing RTL (or LAND near home)."""
        await self.command_long(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
        await self._confirm_modes((FlightMode.RTL, FlightMode.LAND), "RTL")

    async def start_offboard(self, *, timeout_s: float | None = None) -> None:
        """Switch to OFFBOARD; the caller must already stream setpoints (:meth:`send_velocity_ned`).

        Refuses (:class:`SetpointStreamError`) unless setpoints have been sent for at least
        ``config.offboard_min_stream_s`` at more than ``config.offboard_min_rate_hz``. Retries
        TEMPORARILY_REJECTED with backoff (re-checking the stream) until ``timeout_s``
        (default ``config.offboard_timeout_s``); success = HEARTBEAT shows OFFBOARD.
        """
        self._require_stream()
        loop = self._require_loop()
        deadline = loop.time() + (self.config.offboard_timeout_s if timeout_s is None else timeout_s)

        async def attempt(remaining: float) -> None:
            self._require_stream()
            try:
                await self.set_mode(FlightMode.OFFBOARD,
                                    timeout_s=min(remaining, self.config.command_deadline_s))
            except LinkTimeout as exc:
                # ACCEPTED but no HEARTBEAT in OFFBOARD (multi-vehicle races): try again if time remains
                if isinstance(exc, CommandTimeout) or deadline - loop.time() <= self.config.mode_confirm_s:
                    raise
                log.warning("%s: OFFBOARD not confirmed (%s), retrying", self.name, exc)
                raise CommandError(mavlink.MAV_CMD_DO_SET_MODE, _TEMP_REJECTED, str(exc)) from exc

        await self._retry_temporarily_rejected(attempt, deadline, "OFFBOARD")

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
        await self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (float(mid), interval_us))

    async def request_message(self, message: int | str) -> None:
        """MAV_CMD_REQUEST_MESSAGE: ask for one ``message`` (it arrives through the mirror/subscriptions)."""
        await self.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, (float(codec.message_id(message)),))

    # ---- offboard setpoints --------------------------------------------------------------------
    def send_velocity_ned(self, vel_ned_m_s, yaw_rate_rad_s: float, yaw_rad: float | None = None) -> None:
        """Send one SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED, type_mask 0x05C7; with
        ``yaw_rad`` 0x01C7: the yaw angle is the setpoint and the rate its feed-forward).

        ``vel_ned_m_s`` (north, east, down) m/s, ``yaw_rate_rad_s`` rad/s, ``yaw_rad`` rad from north.
        NaN/inf raise ``ValueError`` before anything is sent. Stream at > 2 Hz (10–20 Hz typical) while
        in OFFBOARD: PX4 fails safe ~1 s after the last setpoint.
        """
        self._check_fault()
        msg = codec.velocity_ned_setpoint(vel_ned_m_s, yaw_rate_rad_s, target_system=self.target_system,
                                          target_component=self.autopilot_component_id,
                                          time_boot_ms=self._own_time_ms(), yaw_rad=yaw_rad)
        self._send(msg)
        now = self.now_s()
        if self._sp_times and now - self._sp_times[-1] > 1.0 / self.config.offboard_min_rate_hz:
            self._sp_run_start = now
        if self._sp_run_start is None:
            self._sp_run_start = now
        self._sp_times.append(now)

    def setpoint_stream_ok(self) -> bool:
        """Setpoints have been streaming for ≥ ``offboard_min_stream_s`` at > ``offboard_min_rate_hz``."""
        return self._stream_problem() is None

    def send_gimbal_pitch_yaw(self, pitch_rad: float, yaw_rad: float, pitch_rate_rad_s: float = math.nan,
                              yaw_rate_rad_s: float = math.nan, *, yaw_in_earth_frame: bool = True) -> None:
        """GIMBAL_MANAGER_SET_PITCHYAW to the gimbal manager (rad, rad/s; NaN = ignore that field).

        Pitch < 0 looks down; yaw is earth-frame (from north) unless ``yaw_in_earth_frame`` is
        False. Infinite values (or all NaN) raise ``ValueError``.
        """
        self._check_fault()
        self._send(codec.gimbal_pitch_yaw_message(
            pitch_rad, yaw_rad, pitch_rate_rad_s, yaw_rate_rad_s, target_system=self.target_system,
            target_component=self.config.gimbal_manager_component_id, yaw_in_earth_frame=yaw_in_earth_frame))

    def send_gimbal_attitude(self, pitch_rad: float, yaw_rad: float = 0.0,
                             pitch_rate_rad_s: float = math.nan, *, yaw_in_earth_frame: bool = False) -> None:
        """GIMBAL_MANAGER_SET_ATTITUDE to the gimbal manager (what real PX4 acts on; yaw relative to the
        heading unless ``yaw_in_earth_frame``). Non-finite angles raise ``ValueError``."""
        self._check_fault()
        self._send(codec.gimbal_attitude_message(
            pitch_rad, yaw_rad, pitch_rate_rad_s, target_system=self.target_system,
            target_component=self.config.gimbal_manager_component_id, yaw_in_earth_frame=yaw_in_earth_frame))

    def send(self, msg: MAVLinkMessage) -> None:
        """Send any message as our own component (for messages without a helper)."""
        self._check_fault()
        self._send(msg)

    # ---- internals: sending ----------------------------------------------------------------------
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

    def _send_command(self, command: int, params, confirmation: int, component: int | None = None) -> None:
        self._send(codec.command_long(command, params, target_system=self.target_system,
                                      target_component=self.autopilot_component_id if component is None
                                      else component, confirmation=confirmation))

    async def _next_ack(self, queue: asyncio.Queue, until_s: float):
        remaining = until_s - self._require_loop().time()
        if remaining <= 0 and queue.empty():
            return None
        try:
            async with asyncio.timeout(max(remaining, 0.0)):
                item = await queue.get()
        except TimeoutError:
            return None
        if isinstance(item, LinkError):
            raise item
        return item

    async def _retry_temporarily_rejected(self, fn, deadline: float, what: str) -> None:
        loop = self._require_loop()
        delay = self.config.retry_delay_s
        while True:
            remaining = deadline - loop.time()
            try:
                await fn(max(remaining, 0.1))
                return
            except CommandError as exc:
                remaining = deadline - loop.time()
                if exc.result != _TEMP_REJECTED or remaining <= delay:
                    raise
                log.info("%s: %s temporarily rejected, retrying in %.2f s", self.name, what, delay)
            await asyncio.sleep(delay)
            delay = min(delay * 2.0, self.config.retry_delay_max_s)

    async def _confirm_modes(self, modes: tuple[FlightMode, ...], what: str) -> None:
        t_ack = self.now_s()
        await self.wait_for(lambda s: s.mode in modes and (s.heartbeat_s or -math.inf) >= t_ack,
                            self.config.mode_confirm_s, f"HEARTBEAT showing {what}")
        log.info("%s: mode %s", self.name, self.state.mode_name)

    def _stream_problem(self) -> str | None:
        cfg = self.config
        if not self._sp_times or self._sp_run_start is None:
            return "no setpoints sent yet"
        now = self.now_s()
        max_gap = 1.0 / cfg.offboard_min_rate_hz
        if now - self._sp_times[-1] > max_gap:
            return f"last setpoint {now - self._sp_times[-1]:.2f} s ago (stream stopped)"
        if now - self._sp_run_start < cfg.offboard_min_stream_s:
            return f"setpoints streamed for {now - self._sp_run_start:.2f} s only"
        window = cfg.offboard_min_stream_s
        n = sum(1 for t in self._sp_times if t >= now - window)
        if n / window <= cfg.offboard_min_rate_hz:
            return f"setpoint rate {n / window:.1f} Hz"
        return None

    def _require_stream(self) -> None:
        problem = self._stream_problem()
        if problem is not None:
            raise SetpointStreamError(
                f"{self.name}: OFFBOARD needs setpoints streaming for >= "
                f"{self.config.offboard_min_stream_s} s "
                f"at > {self.config.offboard_min_rate_hz} Hz before the switch: {problem}")

    def _check_fault(self) -> None:
        if self._fault is not None:
            raise self._fault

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
            if self._sig_check is not None and not self._signed_autopilot_hb:
                self._send_setup_signing()
            alive = self.link_alive
            if self._alive_logged is not None and alive != self._alive_logged:
                if alive:
                    log.info("%s: link to system %d regained", self.name, self.target_system)
                else:
                    log.warning("%s: link to system %d lost (nothing from it for %.1f s)", self.name,
                                self.target_system, self.state.silence_s(loop.time()))
            if alive or self._alive_logged is not None:
                self._alive_logged = alive
            next_t += period
            await asyncio.sleep(max(next_t - loop.time(), 0.0))

    # ---- internals: receiving ----------------------------------------------------------------------
    def _set(self, now: float, **values) -> None:
        self._fields.update(values)
        for k in values:
            self._updated[k] = now
        self._snapshot = None

    def _notify(self) -> None:
        if not self._waiters:
            return  # nobody in wait_for(): the next one reads the state first anyway
        ev = self._changed
        self._changed = asyncio.Event()
        ev.set()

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

    def _on_message(self, msg: MAVLinkMessage, addr: Address) -> None:
        if self._sig_check is not None and not self._signature_ok(msg):
            return
        if msg.get_srcSystem() == self.target_system:
            self._handle_vehicle_message(msg, addr)
        mtype = msg.get_type()
        for sub in self._subs:
            if (sub.msg_type is None or sub.msg_type == mtype) and sub.matches(msg):
                sub._push(msg)
        for cb in list(self._callbacks):
            if (cb.msg_type is None or cb.msg_type == mtype) and cb.matches(msg):
                try:
                    cb.fn(msg)
                except Exception:  # noqa: BLE001 - a subscriber bug must not kill the link
                    log.exception("%s: message callback for %s failed", self.name, mtype)

    # ---- signing -------------------------------------------------------------------------------------
    def _send_setup_signing(self) -> None:
        """SETUP_SIGNING (256) to the autopilot: our key and timestamp (repeated each heartbeat period
        until the autopilot's HEARTBEATs arrive signed). It travels in clear: provision over a trusted
        link (docs/LINK.md)."""
        key = self.config.signing_key
        assert key is not None
        self._send(mavlink.MAVLink_setup_signing_message(self.target_system, self.autopilot_component_id,
                                                         list(key), signing_timestamp()))

    def _signature_ok(self, msg: MAVLinkMessage) -> bool:
        """Check one received frame; a rejected one is counted (and never handled or delivered)."""
        if msg.get_msgId() < 0:
            return False  # BAD_DATA / unknown: the endpoint counts those
        reason = self._sig_check.check(msg)  # type: ignore[union-attr]
        autopilot_hb = (msg.get_srcSystem() == self.target_system and msg.get_msgId() == 0
                        and msg.get_srcComponent() == self.autopilot_component_id)
        if reason is None:
            if autopilot_hb and not self._signed_autopilot_hb:
                log.info("%s: the autopilot signs its messages (signing verified)", self.name)
            self._signed_autopilot_hb += autopilot_hb
            return True
        if not self.signing_rejected:
            log.warning("%s: dropping a %s frame from %d/%d (%s); signing is required on this link",
                        self.name, msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(), reason)
        self.signing_rejected[reason] += 1
        if autopilot_hb and reason == "unsigned":
            self._unsigned_autopilot_hb += 1
            self._notify()  # wait_ready() decides whether to refuse the vehicle
        return False

    def _signing_summary(self) -> str:
        rej = ", ".join(f"{n} {k}" for k, n in sorted(self.signing_rejected.items())) or "none"
        return f"{self._signed_autopilot_hb} signed autopilot HEARTBEATs, rejected: {rej}"

    def _signing_refusal(self) -> str | None:
        """Why the vehicle is refused under required signing (None: not (yet) decided)."""
        if self._sig_check is None or self._signed_autopilot_hb:
            return None
        if self._unsigned_autopilot_hb >= self.config.signing_refuse_after:
            return (f"{self.name}: signing is required (link_signing) but system {self.target_system} does "
                    f"not sign: {self._unsigned_autopilot_hb} unsigned HEARTBEATs after SETUP_SIGNING "
                    "(PX4 has no MAVLink signing; ArduPilot does — docs/LINK.md)")
        return None

    @property
    def signing_status(self) -> dict[str, object] | None:
        """For status output: None without signing, else verified?, rejections by reason."""
        if self._sig_check is None:
            return None
        return {"required": True, "verified": self._signed_autopilot_hb > 0,
                "rejected_by_reason": dict(sorted(self.signing_rejected.items()))}

    def _handle_vehicle_message(self, msg: MAVLinkMessage, addr: Address) -> None:
        now = self.now_s()
        mtype = msg.get_type()
        comp = msg.get_srcComponent()
        if mtype == "GIMBAL_DEVICE_ATTITUDE_STATUS":  # from the gimbal device or the autopilot
            try:
                yaw, pitch = codec.gimbal_earth_yaw_pitch(msg.q, msg.flags, self._fields.get("yaw_rad"))
            except ValueError:
                return  # NaN quaternion = attitude unknown
            self._set(now, gimbal_pitch_rad=pitch, **({} if yaw is None else {"gimbal_yaw_rad": yaw}))
            self._notify()
        elif comp == self.autopilot_component_id:
            if mtype == "HEARTBEAT":
                if msg.type in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER) or \
                        msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                    return  # not an autopilot's heartbeat
                if not self._check_autopilot_address(addr, now):
                    return
            elif self._autopilot_addr is not None and addr != self._autopilot_addr:
                return  # a second autopilot with our system id: ignore its telemetry
            self._fields["last_message_s"] = now
            self._snapshot = None
            if mtype == "HEARTBEAT":
                self._on_heartbeat(msg, now)
            elif mtype == "COMMAND_ACK":
                self._on_ack(msg)
                return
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
            elif mtype == "TIMESYNC":
                if msg.tc1 == 0 and self._answer_timesync:  # a request: answer with our ns, ts1 echoed
                    self._send(mavlink.MAVLink_timesync_message(int(self.now_s() * 1e9), msg.ts1))
                return
            else:
                return
            self._notify()
        elif mtype == "COMMAND_ACK" and msg.command in self._ack_queues:
            self._on_ack(msg)  # an ACK from another component we addressed (camera, gimbal)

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
            for q in self._ack_queues.values():
                q.put_nowait(self._fault)
            self._notify()
        return False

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

    def _on_ack(self, msg: MAVLinkMessage) -> None:
        if msg.target_system not in (0, self.own_system_id) or \
                msg.target_component not in (0, self.own_component_id):
            return
        q = self._ack_queues.get(msg.command)
        if q is not None:
            q.put_nowait(msg)

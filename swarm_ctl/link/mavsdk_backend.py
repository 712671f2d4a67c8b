"""Second backend: :class:`VehicleLink`'s API over MAVSDK's native binding (``mavsdk.asyncio``).

``--link mavsdk`` selects it (:func:`swarm_ctl.link.open_vehicle_link` imports this module only
then, and this module imports ``mavsdk`` only when a link opens). MAVSDK owns the connection
(its UDP code, system discovery, HEARTBEAT at 1 Hz as our component, TIMESYNC); its
``mavlink_direct`` plugin carries the messages, so every behaviour of
:class:`~swarm_ctl.link.vehicle_link.VehicleLink` — command retries and double-ACK handling,
HEARTBEAT-confirmed modes, the offboard stream check, NaN refusal, the state mirror and
subscriptions — is the same code on both backends.

Wire adaptation (:class:`MavsdkWire`): outgoing pymavlink messages become MAVSDK
``MavlinkMessage`` objects with JSON fields (NaN is sent as JSON ``null``, which libmav decodes
as NaN); incoming ones are rebuilt as pymavlink message objects with their source system and
component, so the link cannot tell the backends apart.

Limits (said, not hidden):

* MAVSDK runs its own threads (the binding's callbacks are handed to the event loop with
  ``call_soon_threadsafe``); sends are one short non-blocking C call each.
* MAVSDK does not expose a message's source address, so duplicate system ids are not detected on
  this backend (MAVSDK logs "New system" for each one).
* MAVSDK needs a concrete port (``udpin://0.0.0.0:14540``; port 0 is refused).
* MAVSDK's ``udpout`` always sends from an ephemeral port (its connection URL has no local port),
  so ``udpout://…?bind=P`` is refused: a restarted agent would be a new peer to PX4, which answers
  only its first one. Listen where PX4 sends instead (``udpin://127.0.0.1:14540+i``).
* MAVSDK issues its own REQUEST_MESSAGE commands at start-up; an ACK of one of those can be taken
  for ours when we send the same command id at that moment (retries cover it).
"""

from __future__ import annotations

import asyncio
import json
import logging
import math

from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.errors import LinkError
from swarm_ctl.link.vehicle_link import VehicleLink
from swarm_ctl.wire.endpoint import Address, EndpointStats
from swarm_ctl.wire.ratelog import RateLimitedLog
from swarm_ctl.wire.url import EndpointUrl, SerialUrl

log = logging.getLogger(__name__)

_SKIP_KEYS = ("message_id", "message_name")


def _json_value(v):
    if isinstance(v, float) and math.isnan(v):
        return None  # libmav reads JSON null as NaN
    if isinstance(v, bytes):
        return v.decode("ascii", "replace").rstrip("\x00")
    if isinstance(v, list | tuple):
        return [_json_value(x) for x in v]
    return v


def to_mavsdk_fields(msg: mavlink.MAVLink_message) -> str:
    """pymavlink message -> MAVSDK ``fields_json`` (NaN -> null). Raises ValueError on inf."""
    fields = {name: _json_value(getattr(msg, name)) for name in msg.fieldnames}
    return json.dumps(fields, allow_nan=False)


def from_mavsdk_message(name: str, fields_json: str, system_id: int,
                        component_id: int) -> mavlink.MAVLink_message | None:
    """MAVSDK message (name, JSON fields, source ids) -> pymavlink message; None if pymavlink
    does not know the message. Missing fields default to 0; JSON null becomes NaN."""
    cls = mavlink.mavlink_map.get(getattr(mavlink, f"MAVLINK_MSG_ID_{name}", -1))
    if cls is None:
        return None
    data = json.loads(fields_json)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    args = []
    for fname, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        v = data.get(fname)
        flen = lengths.get(fname, 0)
        if ftype == "char":
            v = (v or "").encode("ascii", "replace")
        elif flen:
            v = [math.nan if x is None else x for x in (v or [0] * flen)]
        elif v is None:
            v = math.nan if ftype in ("float", "double") and fname in data else 0
        args.append(v)
    msg = cls(*args)
    msg._header = mavlink.MAVLink_header(cls.id, srcSystem=system_id, srcComponent=component_id)
    return msg


def mavsdk_url(u: EndpointUrl) -> str:
    """MAVSDK's spelling of an endpoint URL (the same forms: ``serial:///dev/ttyX:BAUD``)."""
    if isinstance(u, SerialUrl):
        return f"serial://{u.device}:{u.baud}"
    return f"{u.mode}://{u.host}:{u.port}"


class MavsdkWire:
    """The link's wire over one MAVSDK instance (``send``, ``close``, ``local_address``, ``stats``)."""

    def __init__(self, link: VehicleLink) -> None:
        self._link = link
        self._mavsdk = None
        self._direct = None
        self._tasks: list[asyncio.Task] = []
        self.stats = EndpointStats()
        self._faultlog = RateLimitedLog(log)
        u = link.url
        self._url = mavsdk_url(u)
        listens = u.mode in ("udpin", "tcpin")
        self.local_address: Address = u.address if listens or isinstance(u, SerialUrl) else ("0.0.0.0", 0)
        self.remote_address: Address | None = None if listens else u.address

    async def open(self) -> MavsdkWire:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.exceptions import MavsdkConnectionError

        if getattr(self._link.url, "port", None) == 0:
            raise LinkError(f"{self._link.name}: MAVSDK needs a concrete port, got {self._url}")
        if getattr(self._link.url, "bind_port", None) is not None:
            raise LinkError(f"{self._link.name}: MAVSDK cannot bind a udpout's local port "
                            f"({self._link.url}); use udpin:// where the vehicle sends")
        # companion-computer type (HEARTBEAT as MAV_TYPE_ONBOARD_CONTROLLER), our ids
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        cfg.system_id = self._link.own_system_id
        cfg.component_id = self._link.own_component_id
        self._mavsdk = Mavsdk(cfg)
        try:
            await self._mavsdk.add_any_connection(self._url)
        except MavsdkConnectionError as exc:
            self._mavsdk.destroy()
            raise LinkError(f"{self._link.name}: MAVSDK cannot open {self._url}: {exc}") from exc
        self._tasks.append(asyncio.create_task(self._attach(), name=f"{self._link.name}-mavsdk"))
        return self

    async def _find_system(self):
        target = self._link.target_system
        new_systems = self._mavsdk.on_new_system()
        try:
            while True:
                for system in await self._mavsdk.get_systems():
                    if await system.get_system_id() == target:
                        return system
                await anext(new_systems)
        finally:
            await new_systems.aclose()

    async def _attach(self) -> None:
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync

        system = await self._find_system()
        self._direct = MavlinkDirectAsync(system)
        log.info("%s: MAVSDK found system %d", self._link.name, self._link.target_system)
        addr: Address = ("mavsdk", self._link.target_system)
        async for m in self._direct.subscribe_message(""):
            try:
                msg = from_mavsdk_message(m.message_name, m.fields_json, m.system_id, m.component_id)
            except (ValueError, TypeError, KeyError) as exc:
                self._faultlog.fault("bad MAVSDK message", f"{m.message_name}: {exc!r}")
                continue
            if msg is None:
                self._faultlog.fault("unknown message id", m.message_name)
                continue
            self.stats.messages_in += 1
            self._link._on_message(msg, addr)

    def send(self, msg: mavlink.MAVLink_message, sysid: int, compid: int, addr=None) -> None:
        from mavsdk.plugins.mavlink_direct import MavlinkDirectError, MavlinkMessage

        if self._direct is None:
            self.stats.dropped_no_remote += 1
            return
        out = MavlinkMessage(message_name=msg.get_type(), system_id=sysid, component_id=compid,
                             target_system_id=getattr(msg, "target_system", 0),
                             target_component_id=getattr(msg, "target_component", 0),
                             fields_json=to_mavsdk_fields(msg))
        try:
            self._direct._plugin.send_message(out)  # one non-blocking C call (queues the frame)
        except MavlinkDirectError as exc:
            self.stats.send_errors += 1
            self._faultlog.fault("MAVSDK send error", f"{msg.get_type()}: {exc}")
            return
        self.stats.messages_out += 1

    def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        if self._direct is not None:
            self._direct.destroy()
            self._direct = None
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None


class MavsdkVehicleLink(VehicleLink):
    """:class:`VehicleLink` over MAVSDK's native binding (same API; see the module docstring)."""

    backend = "mavsdk"
    _send_heartbeats = False  # MAVSDK sends ours
    _answer_timesync = False  # MAVSDK answers TIMESYNC

    async def _open_wire(self) -> MavsdkWire:
        return await MavsdkWire(self).open()

    async def close(self) -> None:
        wire = self._endpoint
        await super().close()
        if wire is not None:
            tasks = list(wire._tasks)
            for t in tasks:
                try:
                    await t
                except (asyncio.CancelledError, LinkError):
                    pass

"""The agent's link to one PX4 vehicle over MAVLink 2 (asyncio, pymavlink codec via the transport).

:class:`VehicleLink` talks to one autopilot (``target_system``, component 1) and its camera
(component 100) over one endpoint URL (``udpin://0.0.0.0:14540``, ``udpout://host:port``):

* sends HEARTBEAT at 1 Hz as MAV_TYPE_ONBOARD_CONTROLLER from MAV_COMP_ID_ONBOARD_COMPUTER (191);
* commands (COMMAND_LONG) matched to their COMMAND_ACK on the command id, retried with a growing
  per-attempt ACK timeout inside an overall deadline; IN_PROGRESS extends the wait; PX4's double
  ACK of mode commands (ACCEPTED from its MAVLink layer, then the commander's real result a few ms
  later) is handled by keeping the *last* ACK inside a short settle window;
* mode changes are confirmed from a HEARTBEAT received after the ACK, never from the ACK alone;
* a state mirror (:class:`~.telemetry.VehicleState`, frozen snapshot with per-field update times);
* offboard helpers that refuse NaN/inf and a :meth:`VehicleLink.start_offboard` that checks the
  caller has streamed setpoints long and fast enough first (PX4 refuses OFFBOARD otherwise);
* message subscriptions (async iterators or callbacks) filtered by system/component;
* refuses to work when two autopilots with the same system id talk on the link.

It is one object composed of parts, as MAVSDK composes a ``System`` of plugins; its methods keep
one name each and delegate (the logic lives once, in the part):

* :mod:`.core` — :class:`~.core.LinkCore`: connection, heartbeat, send, receive dispatch, readiness;
* :mod:`.command` — COMMAND_LONG ↔ COMMAND_ACK, retries, backoff, the double-ACK settle;
* :mod:`.action` — arm/disarm, takeoff, land, RTL, hold, mode changes confirmed by HEARTBEAT;
* :mod:`.offboard` — the setpoint stream and the checked switch to OFFBOARD;
* :mod:`.gimbal` — gimbal manager setpoints;
* :mod:`.params` — reading the autopilot's parameters (PARAM_REQUEST_READ);
* :mod:`.telemetry` — the state mirror, ``wait_for``, SET_MESSAGE_INTERVAL / REQUEST_MESSAGE;
* :mod:`.subscriptions` — message subscriptions and callbacks;
* :mod:`.signing` — required MAVLink signing on the link.

Typical use (inside a running event loop; the library never creates one)::

    async with VehicleLink("udpin://0.0.0.0:14540", target_system=1) as link:
        await link.wait_ready(timeout_s=20)
        await link.arm()
        await link.takeoff(10.0)
        ...

All times in this package are the event loop's clock (``loop.time()``, seconds) unless the name
says ``time_boot`` (the vehicle's own clock, which the emulator may run faster than real time).
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.link.action import Action
from swarm_ctl.link.config import LinkConfig
from swarm_ctl.link.core import LinkCore
from swarm_ctl.link.gimbal import Gimbal
from swarm_ctl.link.offboard import Offboard
from swarm_ctl.link.params import Params
from swarm_ctl.link.subscriptions import MessageCallback, MessageSubscription
from swarm_ctl.link.telemetry import VehicleState
from swarm_ctl.wire.px4_modes import FlightMode


class VehicleLink(LinkCore):
    """Asyncio MAVLink link to one PX4 vehicle. Construct, then ``await start()`` (or ``async with``).

    ``url``: ``udpin://HOST:PORT`` (bind, answer whoever talks) or ``udpout://HOST:PORT``.
    ``target_system``: the autopilot's MAVLink system id. ``config``: :class:`LinkConfig`.
    ``name``: label in log lines (default ``vehicle<sysid>``).

    The wire is :class:`~swarm_ctl.wire.udp.MavlinkEndpoint`; a subclass may replace it by
    overriding :meth:`_open_wire` (see :mod:`swarm_ctl.link.mavsdk_backend`). Callers use the
    methods below; the parts (``commands``, ``telemetry``, ``subscriptions``, ``signing``,
    ``action``, ``offboard``, ``gimbal``) hold their implementation.
    """

    def __init__(self, url: str, target_system: int, *, config: LinkConfig | None = None,
                 name: str | None = None) -> None:
        super().__init__(url, target_system, config=config, name=name)
        # arm() keeps an OFFBOARD mode over a live stream; start_offboard() switches the mode
        self.action = Action(self, stream_ok=lambda: self.offboard.setpoint_stream_ok())
        self.offboard = Offboard(self, self.action)
        self.gimbal = Gimbal(self)
        self.params = Params(self)

    # ---- state (telemetry) -------------------------------------------------------------------
    @property
    def state(self) -> VehicleState:
        """The latest :class:`VehicleState` snapshot (cheap; rebuilt only after changes)."""
        return self.telemetry.state

    async def wait_for(self, predicate: Callable[[VehicleState], bool], timeout_s: float,
                       what: str) -> VehicleState:
        """Wait until ``predicate(state)`` holds (:meth:`.telemetry.Telemetry.wait_for`)."""
        return await self.telemetry.wait_for(predicate, timeout_s, what)

    async def set_message_interval(self, message: int | str, rate_hz: float | None) -> None:
        """Stream rate: 0 stops, None = default (:meth:`.telemetry.Telemetry.set_message_interval`);
        a rate asked for is watched by :attr:`health` (``health_summary()["starved"]``)."""
        if isinstance(message, str):
            self.health.want(message, rate_hz or 0.0)
        await self.telemetry.set_message_interval(message, rate_hz)

    async def request_message(self, message: int | str) -> None:
        """MAV_CMD_REQUEST_MESSAGE for one ``message`` (:meth:`.telemetry.Telemetry.request_message`)."""
        await self.telemetry.request_message(message)

    async def read_params(self, names, *, timeout_s: float = 3.0) -> dict[str, float]:
        """PARAM_REQUEST_READ for each name; what answered (:meth:`.params.Params.read`)."""
        return await self.params.read(names, timeout_s=timeout_s)

    # ---- subscriptions -----------------------------------------------------------------------
    def subscribe(self, msg_type: str | None, *, component: int | None = None,
                  system: int | None = -1, maxsize: int | None = None) -> MessageSubscription:
        """Stream of messages of ``msg_type`` (:meth:`.subscriptions.Subscriptions.subscribe`)."""
        return self.subscriptions.subscribe(msg_type, component=component, system=system, maxsize=maxsize)

    def add_message_callback(self, msg_type: str | None, callback: MessageCallback, *,
                             component: int | None = None, system: int | None = -1) -> Callable[[], None]:
        """Call ``callback(msg)`` for every matching message; returns the remover
        (:meth:`.subscriptions.Subscriptions.add_message_callback`)."""
        return self.subscriptions.add_message_callback(msg_type, callback, component=component, system=system)

    # ---- commands and actions ----------------------------------------------------------------
    async def command_long(self, command: int, params: tuple[float, ...] | list[float] = (), *,
                           component: int | None = None, timeout_s: float | None = None,
                           retries: int | None = None, settle_s: float = 0.0
                           ) -> mavlink.MAVLink_command_ack_message:
        """COMMAND_LONG, returns its final ACCEPTED COMMAND_ACK (:meth:`.command.Commands.command_long`)."""
        return await self.commands.command_long(command, params, component=component, timeout_s=timeout_s,
                                                retries=retries, settle_s=settle_s)

    async def set_mode(self, mode: FlightMode, *, timeout_s: float | None = None) -> None:
        """DO_SET_MODE confirmed by HEARTBEAT (:meth:`.action.Action.set_mode`)."""
        await self.action.set_mode(mode, timeout_s=timeout_s)

    async def hold(self) -> None:
        """HOLD, confirmed by HEARTBEAT (:meth:`.action.Action.hold`)."""
        await self.action.hold()

    async def arm(self, *, timeout_s: float | None = None) -> None:
        """Arm, HOLD first where PX4 would refuse (:meth:`.action.Action.arm`)."""
        await self.action.arm(timeout_s=timeout_s)

    async def disarm(self, force: bool = False) -> None:
        """Disarm, confirmed by HEARTBEAT (:meth:`.action.Action.disarm`)."""
        await self.action.disarm(force)

    async def takeoff(self, alt_m: float | None = None, *, timeout_s: float | None = None) -> None:
        """NAV_TAKEOFF to ``alt_m`` above home, arming first (:meth:`.action.Action.takeoff`)."""
        await self.action.takeoff(alt_m, timeout_s=timeout_s)

    async def land(self) -> None:
        """NAV_LAND here, confirmed by HEARTBEAT (:meth:`.action.Action.land`)."""
        await self.action.land()

    async def return_to_launch(self) -> None:
        """NAV_RETURN_TO_LAUNCH, confirmed by HEARTBEAT (:meth:`.action.Action.return_to_launch`)."""
        await self.action.return_to_launch()

    # ---- offboard and gimbal -----------------------------------------------------------------
    async def start_offboard(self, *, timeout_s: float | None = None) -> None:
        """OFFBOARD, only over a live setpoint stream (:meth:`.offboard.Offboard.start`)."""
        await self.offboard.start(timeout_s=timeout_s)

    def send_velocity_ned(self, vel_ned_m_s, yaw_rate_rad_s: float, yaw_rad: float | None = None,
                          accel_ne_m_s2=None) -> None:
        """One velocity setpoint (+ an acceleration feed-forward), NaN/inf refused
        (:meth:`.offboard.Offboard.send_velocity_ned`)."""
        self.offboard.send_velocity_ned(vel_ned_m_s, yaw_rate_rad_s, yaw_rad, accel_ne_m_s2)

    def setpoint_stream_ok(self) -> bool:
        """The setpoint stream would satisfy PX4 (:meth:`.offboard.Offboard.setpoint_stream_ok`)."""
        return self.offboard.setpoint_stream_ok()

    def send_gimbal_pitch_yaw(self, pitch_rad: float, yaw_rad: float, pitch_rate_rad_s: float = math.nan,
                              yaw_rate_rad_s: float = math.nan, *, yaw_in_earth_frame: bool = True) -> None:
        """GIMBAL_MANAGER_SET_PITCHYAW, NaN = ignore (:meth:`.gimbal.Gimbal.send_pitch_yaw`)."""
        self.gimbal.send_pitch_yaw(pitch_rad, yaw_rad, pitch_rate_rad_s, yaw_rate_rad_s,
                                   yaw_in_earth_frame=yaw_in_earth_frame)

    def send_gimbal_attitude(self, pitch_rad: float, yaw_rad: float = 0.0,
                             pitch_rate_rad_s: float = math.nan, *, yaw_in_earth_frame: bool = False) -> None:
        """GIMBAL_MANAGER_SET_ATTITUDE (:meth:`.gimbal.Gimbal.send_attitude`)."""
        self.gimbal.send_attitude(pitch_rad, yaw_rad, pitch_rate_rad_s, yaw_in_earth_frame=yaw_in_earth_frame)

    # ---- signing -----------------------------------------------------------------------------
    @property
    def signing_rejected(self) -> collections.Counter[str]:
        """Received frames dropped by the signing check, reason -> count (empty without signing)."""
        return collections.Counter() if self.signing is None else self.signing.rejected

    @property
    def signing_status(self) -> dict[str, object] | None:
        """For status output: None without signing, else verified?, rejections by reason."""
        return None if self.signing is None else self.signing.status

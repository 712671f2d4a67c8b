"""What an agent does with a ground command (:mod:`swarm_ctl.bus.ground`): a pure decision and its ACK.

:func:`respond` maps (action, the agent's state) to the COMMAND_ACK result and the effect:

=========================  =====================================  =========================================
command                    agent state                            result, effect
=========================  =====================================  =========================================
start                      waiting / connecting / init            ACCEPTED, fly (arm, take off, track)
start                      already flying                         ACCEPTED, nothing (idempotent)
start                      ending / ended / failed                DENIED
stop                       any, not failed                        ACCEPTED, end with ``end_action``
                                                                  (nothing if already ending; holding
                                                                  for the ground: the agent ends)
land / rtl / hold          not failed                             ACCEPTED, end with that action now — or,
                                                                  during the end action, switch to it;
                                                                  after a ground hold the agent stays
                                                                  in HOLD for the next command
rtl / hold                 landed                                 DENIED (on the ground)
any                        failed                                 DENIED
DO_PAUSE_CONTINUE(1), …    any                                    UNSUPPORTED
=========================  =====================================  =========================================

Every command is idempotent, so the ground's resends are harmless. Commands reach the agent only
after the bus hub's signature and replay checks: an unsigned, foreign-key or replayed command is
dropped and counted there (``errors_count1`` of the agent's SYS_STATUS), never answered.
:func:`report_loop` sends the agent's status report (:mod:`swarm_ctl.bus.status`) once a second
from connect to its end.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.agent.lifecycle import PHASE_CODES, Phase
from swarm_ctl.agent.safety import Mode, ground_lost
from swarm_ctl.bus.ground import ack_message, action_of, result_name
from swarm_ctl.bus.status import AgentReport, encode_report, report_counters
from swarm_ctl.errors import LinkError

log = logging.getLogger(__name__)

ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
DENIED = mavlink2.MAV_RESULT_DENIED
UNSUPPORTED = mavlink2.MAV_RESULT_UNSUPPORTED

#: HIGH_LATENCY2.custom0 on the bus = index of the control mode
MODE_CODES = {m: i for i, m in enumerate(Mode)}
#: the agent's status report on the bus (HEARTBEAT + HIGH_LATENCY2 + SYS_STATUS), wall-clock period
REPORT_PERIOD_S = 1.0

_BEFORE_FLIGHT = (Phase.INIT, Phase.CONNECTING, Phase.WAITING)
_ENDED = (Phase.LANDED, Phase.HOLDING)


def respond(action: str | None, phase: Phase, stopping: bool) -> tuple[int, str | None]:
    """(MAV_RESULT, effect) of a ground command; effect ``start`` / ``end`` / ``land`` / ``rtl`` /
    ``hold`` (end with that action) or None. ``stopping``: the agent's stop was already requested."""
    if action is None:
        return UNSUPPORTED, None
    if phase is Phase.FAILED:
        return DENIED, None
    if action == "start":
        if stopping or phase in _ENDED:
            return DENIED, None
        return ACCEPTED, ("start" if phase in _BEFORE_FLIGHT else None)
    if action == "stop":
        if phase is Phase.HOLDING:  # holding for the ground: the stop ends the agent (PX4 holds on)
            return ACCEPTED, "end"
        return ACCEPTED, (None if stopping or phase is Phase.LANDED else "end")
    if phase is Phase.LANDED and action != "land":
        return DENIED, None
    return ACCEPTED, action


class GroundCommands:
    """One agent's ground-command handler: decide (:func:`respond`), ACK through ``send``, then
    ``apply(effect)``. ``state()`` returns (phase, stopping)."""

    def __init__(self, name: str, state: Callable[[], tuple[Phase, bool]], apply: Callable[[str], None],
                 send: Callable[[list[mavlink2.MAVLink_message]], None]) -> None:
        self.name = name
        self._state = state
        self._apply = apply
        self._send = send
        #: ``action result`` -> count (status)
        self.handled: Counter[str] = Counter()
        self.last: dict[str, Any] | None = None

    def on_command(self, msg: mavlink2.MAVLink_message) -> None:
        action = action_of(msg)
        phase, stopping = self._state()
        result, effect = respond(action, phase, stopping)
        self._send([ack_message(msg.command, result, msg.get_srcSystem(), msg.get_srcComponent())])
        what = action or f"command {msg.command}"
        self.handled[f"{what} {result_name(result)}"] += 1
        if msg.confirmation == 0 or effect is not None:
            log.info("%s: ground %s from system %d: %s", self.name, what, msg.get_srcSystem(),
                     result_name(result))
        self.last = {"action": what, "result": result_name(result), "from_system": msg.get_srcSystem()}
        if effect is not None:
            self._apply(effect)


class AgentGround:
    """One agent's ground side: its commands (:class:`GroundCommands`, effects applied to the agent),
    the ground's presence (``ground_lost_s``), the ``ground`` part of its status."""

    def __init__(self, agent: Any) -> None:
        self.agent = agent
        self.commands = GroundCommands(agent.name, lambda: (agent.phase, agent.stopping), self.apply,
                                       agent.bus.send)
        agent.bus.on_command = self.commands.on_command

    def apply(self, effect: str) -> None:
        """Carry out a ground command's effect (:func:`respond`)."""
        a = self.agent
        if effect == "start":
            if a.flight.start is not None:
                a.flight.start.set()
        elif effect == "end":
            if a.stopping:
                a.flight.release()  # holding for the ground: the agent ends, PX4 holds on
            else:
                a.request_stop("ground stop")
        else:  # land / rtl / hold now
            a.flight.redirect(effect)
            a.request_stop(f"ground {effect}")

    def age_s(self) -> float | None:
        """Since a ground station was last heard on the bus (wall s); None = never."""
        heard = self.agent.bus.ground_heard_s
        return None if heard is None else max(0.0, time.monotonic() - heard)

    def lost(self) -> bool:
        return ground_lost(self.agent.cfg.failsafe, self.age_s())

    def status(self) -> dict[str, Any]:
        age = self.age_s()
        return {"start": self.agent.cfg.start or "immediate",
                "heard_s_ago": None if age is None else round(age, 1), "lost": self.lost(),
                "commands": dict(self.commands.handled), "last_command": self.commands.last}


def system_status(phase: Phase, control_mode: Mode) -> int:
    """The agent's HEARTBEAT ``system_status`` (MAV_STATE) for the ground."""
    if phase is Phase.FAILED:
        return mavlink2.MAV_STATE_EMERGENCY
    if phase is Phase.WAITING or phase in _BEFORE_FLIGHT:
        return mavlink2.MAV_STATE_STANDBY
    if control_mode in (Mode.LINK_LOST, Mode.END):
        return mavlink2.MAV_STATE_CRITICAL
    return mavlink2.MAV_STATE_ACTIVE


def agent_report(agent: Any) -> AgentReport:
    """The status report of a :class:`~swarm_ctl.agent.agent.VehicleAgent` (read-only snapshot)."""
    st = agent.link.state
    hub = agent.bus.hub
    counters = ({} if hub is None else
                report_counters(hub.rejected, sum(hub.rejected_commands.values())))
    geo = None if st.pos_ned_m is None else agent.bus.to_geodetic(st.pos_ned_m)
    mode = agent.decision.mode
    return AgentReport(
        phase_code=PHASE_CODES[agent.phase], control_mode_code=MODE_CODES[mode],
        vehicle_custom_mode=st.custom_mode, armed=bool(st.armed), vehicle_link_ok=agent.link_ok(),
        failed=agent.phase is Phase.FAILED, sees_target=agent.sees_target,
        waiting_start=agent.phase is Phase.WAITING, ground_lost=agent.ground.lost(),
        neighbours=len(agent.neighbour_ids), battery_pct=st.battery_remaining_pct,
        system_status=system_status(agent.phase, mode),
        lat_deg=None if geo is None else geo[0], lon_deg=None if geo is None else geo[1],
        alt_amsl_m=None if geo is None else geo[2], **counters)


async def report_loop(agent: Any, period_s: float = REPORT_PERIOD_S) -> None:
    """Send the agent's report on the bus every ``period_s`` (wall clock) until cancelled."""
    while True:
        send_report(agent)
        await asyncio.sleep(period_s)


def send_report(agent: Any) -> None:
    with contextlib.suppress(LinkError, ValueError, OSError):
        agent.bus.send(encode_report(agent_report(agent), int(agent.clock.now() * 1000)))

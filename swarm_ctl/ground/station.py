"""The ground station on the swarm bus: commands with per-vehicle ACKs and retries, the agents' reports.

:class:`GroundStation` is one more bus sender (:mod:`swarm_ctl.bus.ground` for the wire format):
its own :class:`~swarm_ctl.bus.BusHub` (the mission key, the same signature and replay checks as
every agent's) and a :class:`~swarm_ctl.bus.SwarmBus` endpoint as system ``system_id``, component 190.
It sends the GCS HEARTBEAT at 1 Hz while open (:meth:`heartbeat_loop`), keeps the agents' status
reports (:mod:`swarm_ctl.bus.status`) and matches COMMAND_ACKs to the vehicles asked.

:meth:`command` sends one COMMAND_LONG per vehicle (addressed to its system id and the agents'
component, all in one datagram), resends to the vehicles that have not answered every ``retry_s``
with ``confirmation`` + 1, and returns per vehicle the result or, after ``timeout_s``, that no
acknowledgement came.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.bus import BusHub, SwarmBus
from swarm_ctl.bus.ground import GROUND_COMPONENT_ID, GROUND_SYSTEM_ID, command_message, ground_heartbeat
from swarm_ctl.bus.status import AgentReport, decode_into
from swarm_ctl.config import SwarmBusConfig

HEARTBEAT_PERIOD_S = 1.0


@dataclass(frozen=True, slots=True)
class CommandOutcome:
    """One vehicle's answer to a ground command: ``result`` (MAV_RESULT) or None = no ACK."""

    system_id: int
    result: int | None
    attempts: int


class _MonotonicClock:
    def now(self) -> float:
        return time.monotonic()


class GroundStation:
    """A ground station on the bus of ``cfg``; ``async with`` (or :meth:`open` / :meth:`close`)."""

    def __init__(self, cfg: SwarmBusConfig, system_id: int = GROUND_SYSTEM_ID) -> None:
        if not 1 <= system_id <= 255:
            raise ValueError("the ground's system id must be in 1..255")
        self.cfg = cfg
        self.system_id = system_id
        self.hub = BusHub(cfg)
        self.bus = SwarmBus(cfg, system_id, 1e9, _MonotonicClock(), hub=self.hub,
                            component_id=GROUND_COMPONENT_ID)
        #: system id -> the agent's latest report (receive times: time.monotonic())
        self.reports: dict[int, AgentReport] = {}
        self._acks: dict[int, dict[int, int]] = {}  # command -> system id -> result
        self._ack_event = asyncio.Event()
        self._heartbeat: asyncio.Task | None = None

    async def open(self, heartbeat: bool = True) -> GroundStation:
        await self.bus.open()
        self.hub.attach(self)
        if heartbeat:
            self._heartbeat = asyncio.create_task(self.heartbeat_loop(), name="ground-heartbeat")
        return self

    async def close(self) -> None:
        if self._heartbeat is not None:
            self._heartbeat.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._heartbeat
            self._heartbeat = None
        self.hub.detach(self)
        self.bus.close()

    async def __aenter__(self) -> GroundStation:
        return await self.open()

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def heartbeat_loop(self) -> None:
        while True:
            self.bus.send([ground_heartbeat()])
            await asyncio.sleep(HEARTBEAT_PERIOD_S)

    # ---- receive ---------------------------------------------------------------------------------
    def on_message(self, m: mavlink2.MAVLink_message) -> None:
        """One accepted bus message (from the hub)."""
        if m.get_srcSystem() == self.system_id:
            return  # our own frames, back through the multicast loop
        if m.get_msgId() == mavlink2.MAVLINK_MSG_ID_COMMAND_ACK:
            if m.target_system in (0, self.system_id) and m.target_component in (0, GROUND_COMPONENT_ID):
                self._acks.setdefault(m.command, {})[m.get_srcSystem()] = m.result
                self._ack_event.set()
            return
        decode_into(self.reports, m, time.monotonic())

    def acks(self, action: str) -> dict[int, int]:
        """The latest COMMAND_ACK result of ``action``'s command per system id (what came so far)."""
        return dict(self._acks.get(command_message(action, 0, 0).command, {}))

    def heard(self) -> dict[int, AgentReport]:
        """The agents heard (their HEARTBEAT), by system id."""
        return {sid: r for sid, r in self.reports.items() if r.heartbeat_t_s is not None}

    async def listen(self, duration_s: float) -> dict[int, AgentReport]:
        await asyncio.sleep(duration_s)
        return self.heard()

    # ---- commands --------------------------------------------------------------------------------
    async def command(self, action: str, system_ids: list[int], *, timeout_s: float = 5.0,
                      retry_s: float = 0.5) -> dict[int, CommandOutcome]:
        """Send ``action`` to each of ``system_ids``; per vehicle its ACK's result or None (no ACK)."""
        if not system_ids:
            raise ValueError("no vehicle to command")
        probe = command_message(action, 0, 0)  # validates the action
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        acks = self._acks.setdefault(probe.command, {})
        for sid in system_ids:
            acks.pop(sid, None)
        attempts = dict.fromkeys(system_ids, 0)
        while True:
            pending = [s for s in system_ids if s not in acks]
            if not pending or loop.time() >= deadline:
                break
            self.bus.send([command_message(action, s, self.cfg.component_id, attempts[s]) for s in pending])
            for s in pending:
                attempts[s] += 1
            resend_at = min(deadline, loop.time() + retry_s)
            while loop.time() < resend_at and any(s not in acks for s in pending):
                self._ack_event.clear()
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(max(0.0, resend_at - loop.time())):
                        await self._ack_event.wait()
        return {s: CommandOutcome(s, acks.get(s), attempts[s]) for s in system_ids}

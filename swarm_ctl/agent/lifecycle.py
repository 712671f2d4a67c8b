"""One vehicle's lifecycle phases and the PX4 flight procedure (arm → take off → OFFBOARD → end action).

Lifecycle (:meth:`VehicleAgent.run`, one ``asyncio.TaskGroup`` per vehicle — a failing task
cancels its siblings, and :meth:`run` raises the first error)::

    connect (link up, HEARTBEAT + local position + home; deadline deadlines.connect_s + position_s)
      → start: ground — wait for the ground's MAV_CMD_MISSION_START (phase waiting; an armed,
        airborne vehicle with accept_airborne is taken over at once)
      → takeoff_mode offboard (default): stream setpoints → arm → OFFBOARD on the ground (retried
        with backoff, confirmed from HEARTBEAT by the link) → straight climb to takeoff_handover_m
      → takeoff_mode navigator: arm → NAV_TAKEOFF → at takeoff_handover_m stream setpoints for
        deadlines.offboard_prestream_s (already streaming with takeoff_prestream) → OFFBOARD
      (or accept an already-airborne vehicle: stream, OFFBOARD) → track
      → on stop / failsafe END: stop streaming and leave OFFBOARD with the end action
        (land | rtl | hold) → wait for landed + disarmed (or HOLD) → done.

:class:`Flight` flies the part after connect (:meth:`Flight.fly`) and owns the phase; the agent
(:class:`~swarm_ctl.agent.agent.VehicleAgent`) connects, runs the control loop that streams the
setpoints, and reads the phase for its status and bus publication.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import time
from collections.abc import Callable, Coroutine
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.agent.clock import VehicleClock
from swarm_ctl.agent.safety import Decision, Mode
from swarm_ctl.config import MissionConfig
from swarm_ctl.errors import CommandError, LinkTimeout, SwarmCtlError
from swarm_ctl.link import VehicleLink
from swarm_ctl.link.offboard import SetpointStreamError

log = logging.getLogger(__name__)


class AgentError(SwarmCtlError):
    """The agent could not fly its vehicle (names the vehicle, the phase and why)."""


class Phase(enum.Enum):
    INIT = "init"
    CONNECTING = "connecting"
    ARMING = "arming"
    TAKEOFF = "takeoff"
    PRESTREAM = "prestream"
    OFFBOARD = "offboard"
    TRACKING = "tracking"
    STOPPING = "stopping"
    LANDED = "landed"
    HOLDING = "holding"
    RTL = "rtl"
    FAILED = "failed"
    WAITING = "waiting"  # for the ground's start (last: the codes on the bus stay those of before)


#: HEARTBEAT.custom_mode on the swarm bus = index of the phase.
PHASE_CODES = {p: i for i, p in enumerate(Phase)}

#: how long an armed vehicle's landed state is waited for before the take-off decision (s, wall)
LANDED_STATE_WAIT_S = 3.0
#: pause between end-action attempts (s); the link's own retries fill each attempt's 5 s
END_RETRY_PAUSE_S = 0.2
#: answers after which the end action is not sent again (the vehicle will not do it)
END_REFUSED_RESULTS = (mavlink2.MAV_RESULT_DENIED, mavlink2.MAV_RESULT_UNSUPPORTED,
                       mavlink2.MAV_RESULT_FAILED)


async def cancel(task: asyncio.Task | None) -> None:
    """Cancel ``task`` and wait for it (no-op for None or a finished task)."""
    if task is None or task.done():
        return
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task


async def until_stopped(stop_event: asyncio.Event, coro):
    """Run ``coro`` unless ``stop_event`` is set first (then None)."""
    task = asyncio.ensure_future(coro)
    stop = asyncio.ensure_future(stop_event.wait())
    try:
        done, _ = await asyncio.wait({task, stop}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        stop.cancel()
    if task in done:
        return task.result()
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError, SwarmCtlError):
        await task
    return None


class Flight:
    """The flight procedure of one vehicle once connected; ``phase`` and ``end_result`` are its state.

    ``control_loop`` starts the setpoint stream (the agent's control loop, run as a task of the
    agent's TaskGroup); ``decision`` gives the failsafe machine's latest decision (its end action
    wins over ``end_action``); ``stop`` is the agent's stop event. ``start``: set = fly (None: at
    once); the agent sets it on the ground's MISSION_START. :meth:`redirect` changes the end action
    while it runs (a ground land / RTL / hold during the end action); after a hold the ground asked
    for, the flight waits in HOLD for a ground land / RTL or :meth:`release` (a stop requested again).
    """

    def __init__(self, cfg: MissionConfig, link: VehicleLink, clock: VehicleClock, name: str,
                 stop: asyncio.Event, control_loop: Callable[[], Coroutine[Any, Any, None]],
                 decision: Callable[[], Decision]) -> None:
        self.cfg = cfg
        self.link = link
        self.clock = clock
        self.name = name
        self.phase = Phase.INIT
        self.end_result: str | None = None
        #: OFFBOARD take-off: straight up until this height above home (None = the law flies)
        self.climb_out_m: float | None = None
        self._stop = stop
        self._control_loop = control_loop
        self._decision = decision
        self.start: asyncio.Event | None = None
        #: the end action being flown (None before the end)
        self.end_action: str | None = None
        self._redirect: str | None = None
        self._redirected = asyncio.Event()
        #: a hold the ground asked for keeps the agent (and its ground commands) until released
        self._hold_from_ground = False
        self._release = asyncio.Event()

    @property
    def waiting(self) -> bool:
        return self.phase is Phase.WAITING

    def redirect(self, action: str) -> None:
        """End with ``action`` (land / rtl / hold): before the end it replaces the end action, during it
        the vehicle switches to it (no-op if it is the one being flown)."""
        if action == "hold":
            self._hold_from_ground = True
        if action != self.end_action:
            self._redirect = action
            self._redirected.set()

    def release(self) -> None:
        """End a ground hold's wait (a stop requested again: SIGTERM, ``mission stop``)."""
        self._release.set()

    async def failure_end_action(self) -> None:
        """After a failure in flight: best effort to leave OFFBOARD with the end action (bounded)."""
        try:
            if self.link.fault is None and self.link.link_alive and self.link.state.armed:
                log.warning("%s: failure in flight: trying the end action (%s)", self.name,
                            self.cfg.end_action)
                async with asyncio.timeout(min(self.cfg.deadlines.stop_s, 30.0)):
                    await self._end()
        except (SwarmCtlError, TimeoutError, OSError) as exc:
            log.error("%s: end action after the failure did not complete: %s", self.name, exc)

    async def _landed_state_known(self, st):
        """An armed vehicle's landed state before deciding to take off: the link is ready on
        HEARTBEAT + position + home, and EXTENDED_SYS_STATE may come a moment later — without it an
        agent restarted in flight took its airborne vehicle for one on the ground (seen once in four
        restarts on the namespace test). Waits up to LANDED_STATE_WAIT_S; the state as it is then."""
        if not st.armed or st.on_ground is not None:
            return st
        try:
            return await self.link.wait_for(lambda s: s.on_ground is not None, LANDED_STATE_WAIT_S,
                                            "the landed state (EXTENDED_SYS_STATE)")
        except LinkTimeout:
            log.warning("%s: armed but no landed state within %.0f s: treated as on the ground", self.name,
                        LANDED_STATE_WAIT_S)
            return self.link.state

    def _take_over(self, st) -> bool:
        """An armed vehicle in the air that ``accept_airborne`` takes as it is (no arm / take-off, and
        no wait for the ground's start: a restarted agent takes its flying vehicle back at once)."""
        airborne = bool(st.armed) and st.on_ground is False and (st.altitude_above_home_m or 0.0) > 1.0
        return airborne and self.cfg.accept_airborne

    async def fly(self, tg: asyncio.TaskGroup) -> None:
        d = self.cfg.deadlines
        alt = self.cfg.mission_altitude_m
        st = self.link.state
        control: asyncio.Task | None = None
        stream_t0 = time.monotonic()
        in_offboard = False  # already in OFFBOARD after the take-off
        st = await self._landed_state_known(st)
        take_over = self._take_over(st)
        if self.start is not None and not self.start.is_set() and not take_over and not self._stop.is_set():
            self.phase = Phase.WAITING
            log.info("%s: ready, waiting for the ground's start (MAV_CMD_MISSION_START)", self.name)
            await until_stopped(self._stop, self.start.wait())
            if self._stop.is_set():
                return await self._end()
            log.info("%s: start from the ground", self.name)
            st = self.link.state
            take_over = self._take_over(st)
        if take_over:
            log.info("%s: already airborne at %.1f m: skipping arm / take-off", self.name,
                     st.altitude_above_home_m)
        elif not self._stop.is_set():
            handover = min(0.9 * alt, self.cfg.takeoff_handover_m)
            in_offboard = self.cfg.takeoff_mode == "offboard"
            if in_offboard:  # the stream is current by the time the vehicle is armed
                self.climb_out_m = handover
                control = tg.create_task(self._control_loop(), name=f"{self.name}-control")
                stream_t0 = time.monotonic()
            self.phase = Phase.ARMING
            try:
                await until_stopped(self._stop, self.link.arm(timeout_s=d.arm_s))
                if self._stop.is_set():
                    return await self._end()
                if in_offboard:
                    # PX4 takes off in OFFBOARD when armed with a climb setpoint (≈ 1 s spool-up);
                    # refused: the vehicle stays on the ground and PX4 disarms it (COM_DISARM_PRFLT)
                    self.phase = Phase.PRESTREAM
                    await self._prestream(stream_t0)
                    if not self._stop.is_set():
                        self.phase = Phase.OFFBOARD
                        await self._enter_offboard()
                    if self._stop.is_set():
                        return await self._end()
                    self.phase = Phase.TAKEOFF
                else:
                    self.phase = Phase.TAKEOFF
                    await until_stopped(self._stop, self.link.takeoff(alt, timeout_s=d.arm_s))
                    if self._stop.is_set():
                        return await self._end()
                    if self.cfg.takeoff_prestream:  # the setpoint stream runs during the climb
                        control = tg.create_task(self._control_loop(), name=f"{self.name}-control")
                        stream_t0 = time.monotonic()
                # navigator: PX4's take-off climbs slowly (MPC_TKO_SPEED); OFFBOARD takes over low
                # and climbs at MPC_Z_VEL_MAX_UP while flying out to the ring (the take-off target
                # stays the mission altitude: if OFFBOARD is refused, PX4 finishes the climb and holds)
                reached = await until_stopped(self._stop, self.link.wait_for(
                    lambda s: (s.altitude_above_home_m or 0.0) >= handover, d.takeoff_s,
                    f"altitude {handover:.1f} m"))
            except CommandError as exc:
                raise AgentError(f"{self.name}: {self.phase.value} failed: {exc}") from None
            except LinkTimeout as exc:
                raise AgentError(f"{self.name}: {self.phase.value} did not complete: {exc}") from None
            finally:
                self.climb_out_m = None
            if reached is None:
                return await self._end()
        if self._stop.is_set():
            return await self._end()
        if not in_offboard:
            # stream setpoints before asking for OFFBOARD (PX4 refuses otherwise)
            self.phase = Phase.PRESTREAM
            if control is None:
                control = tg.create_task(self._control_loop(), name=f"{self.name}-control")
                stream_t0 = time.monotonic()
            await self._prestream(stream_t0)
            if not self._stop.is_set():
                self.phase = Phase.OFFBOARD
                await self._enter_offboard()
        if not self._stop.is_set():
            self.phase = Phase.TRACKING
            log.info("%s: OFFBOARD, tracking", self.name)
            await self._stop.wait()
        await control
        await self._end()

    async def _prestream(self, stream_t0: float) -> None:
        """Let the setpoint stream begun at ``stream_t0`` (monotonic) run long enough for OFFBOARD:
        ``deadlines.offboard_prestream_s`` of vehicle time, at least the link's own (wall-clock)
        stream check."""
        d = self.cfg.deadlines
        prestream_wall_s = max(d.offboard_prestream_s / max(self.clock.speed, 1e-3),
                               1.2 * self.link.config.offboard_min_stream_s)
        remaining_s = prestream_wall_s - (time.monotonic() - stream_t0)
        if remaining_s > 0:
            await until_stopped(self._stop, asyncio.sleep(remaining_s))

    async def _enter_offboard(self) -> None:
        d = self.cfg.deadlines
        deadline = time.monotonic() + d.offboard_s
        delay = 0.25
        while True:
            try:
                await until_stopped(self._stop, self.link.start_offboard(
                    timeout_s=max(0.5, deadline - time.monotonic())))
                return
            except (CommandError, LinkTimeout, SetpointStreamError) as exc:
                if time.monotonic() + delay >= deadline:
                    raise AgentError(f"{self.name}: OFFBOARD refused within {d.offboard_s:.0f} s: "
                                     f"{exc}") from None
                log.warning("%s: OFFBOARD attempt failed (%s); retrying in %.2f s", self.name, exc, delay)
                await asyncio.sleep(delay)
                delay = min(delay * 2, 2.0)

    async def _end_command(self, action: str, deadline_t: float) -> None:
        """The end action's command, sent again until it is confirmed or ``deadline_t`` (vehicle time;
        ``deadlines.stop_s``) passes, unless the vehicle refuses it or is gone: on a lossy link 4
        attempts in 5 s all lost the command or its ACK now and then (measured at 20 % loss each way:
        1 vehicle of 3), and a vehicle left in OFFBOARD without setpoints only falls back to PX4's
        failsafe."""
        send = {"hold": self.link.hold, "rtl": self.link.return_to_launch}.get(action, self.link.land)
        attempt = 0
        while True:
            attempt += 1
            try:
                await send()
                return
            except (CommandError, LinkTimeout) as exc:
                refused = isinstance(exc, CommandError) and exc.result in END_REFUSED_RESULTS
                # a vehicle gone silent (no HEARTBEAT for the link timeout) will not hear it either
                if refused or not self.link.link_alive or self.clock.now() >= deadline_t:
                    raise
                log.warning("%s: end action %s not confirmed (attempt %d: %s); sending it again", self.name,
                            action, attempt, exc)
                await asyncio.sleep(END_RETRY_PAUSE_S)

    async def _end(self) -> None:
        """Leave OFFBOARD with the end action and wait until landed + disarmed (or holding); a
        :meth:`redirect` meanwhile switches to the new action (inside the same ``deadlines.stop_s``)."""
        decision = self._decision()
        action = self.cfg.end_action
        if decision.mode is Mode.END and decision.end_action:
            action = decision.end_action
        self.phase = Phase.STOPPING
        st = self.link.state
        if not st.armed:
            self.phase = Phase.LANDED
            self.end_result = "landed"
            log.info("%s: not armed: nothing to do", self.name)
            return
        timeout = self.cfg.deadlines.stop_s
        deadline = time.monotonic() + timeout
        deadline_t = self.clock.now() + timeout  # the end command's resends (vehicle time)
        while True:
            if self._redirect is not None:  # a ground command chose the action
                action, self._redirect = self._redirect, None
            self.end_action = action
            self._redirected.clear()
            log.info("%s: leaving OFFBOARD: %s", self.name, action)
            try:
                if action == "hold":
                    await self._end_command("hold", deadline_t)
                    self.phase = Phase.HOLDING
                    self.end_result = "holding"
                    if not self._hold_from_ground:
                        return
                    # the ground's hold: stay, a ground land / RTL flies on, a stop request ends it
                    log.info("%s: holding for the ground (land / rtl from the ground, or stop)", self.name)
                    if await until_stopped(self._release, self._redirected.wait()) is None:
                        return
                    self.end_result = None
                    continue
                if action == "rtl":
                    self.phase = Phase.RTL
                    await self._end_command("rtl", deadline_t)
                else:
                    self.phase = Phase.STOPPING
                    await self._end_command("land", deadline_t)
                landed = await until_stopped(self._redirected, self.link.wait_for(
                    lambda s: s.armed is False and s.on_ground is not False,
                    max(0.1, deadline - time.monotonic()), "landed and disarmed"))
            except (CommandError, LinkTimeout) as exc:
                raise AgentError(f"{self.name}: end action {action} did not complete: {exc}") from None
            if landed is not None:
                break
            log.info("%s: end action changed to %s", self.name, self._redirect)
        self.phase = Phase.LANDED
        self.end_result = "landed"
        log.info("%s: landed and disarmed", self.name)

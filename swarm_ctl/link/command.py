"""COMMAND_LONG ↔ COMMAND_ACK: matching, retries with backoff, IN_PROGRESS, PX4's double ACK.

:class:`Commands` is the link's command part: one in-flight command per command id, the ACK
matched on the command id from the target system (addressed to us or broadcast). Attempt k waits
``ack_timeout_s · ack_backoff^k`` for an ACK, then resends with ``confirmation = k``, inside an
overall deadline; IN_PROGRESS stops the resending; with ``settle_s`` the *last* ACK inside that
window wins (PX4 answers mode commands ACCEPTED from its MAVLink layer, then the commander's real
result a few ms later). :meth:`Commands.retry_temporarily_rejected` retries a whole operation on
TEMPORARILY_REJECTED with a growing delay.

Times are the event loop's clock (``loop.time()``, s).
"""

from __future__ import annotations

import asyncio
import collections
import logging
from collections.abc import Awaitable, Callable

from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.errors import CommandError, LinkError, LinkTimeout
from swarm_ctl.link import codec
from swarm_ctl.link.config import LinkConfig

log = logging.getLogger(__name__)

_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
_IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS
_TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED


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


class Commands:
    """The command part of one link.

    ``send(msg)`` sends as our component, ``loop()`` is the link's running loop (raises when the
    link is not started), ``check_fault()`` raises the link's fatal fault if there is one.
    """

    def __init__(self, *, name: str, config: LinkConfig, target_system: int, own_system_id: int,
                 own_component_id: int, send: Callable[[mavlink.MAVLink_message], None],
                 loop: Callable[[], asyncio.AbstractEventLoop], check_fault: Callable[[], None]) -> None:
        self.name = name
        self.config = config
        self.target_system = target_system
        self.own_system_id = own_system_id
        self.own_component_id = own_component_id
        self._send = send
        self._loop = loop
        self._check_fault = check_fault
        self._cmd_locks: dict[int, asyncio.Lock] = collections.defaultdict(asyncio.Lock)
        self._ack_queues: dict[int, asyncio.Queue] = {}

    async def command_long(self, command: int, params: tuple[float, ...] | list[float] = (), *,
                           component: int | None = None, timeout_s: float | None = None,
                           retries: int | None = None, settle_s: float = 0.0
                           ) -> mavlink.MAVLink_command_ack_message:
        """Send COMMAND_LONG and return its final ACCEPTED COMMAND_ACK.

        The ACK is matched on ``command`` from the target system (addressed to us or broadcast).
        Attempt k waits ``min(ack_timeout_s · ack_backoff^k, ack_timeout_max_s)`` for an ACK, then
        resends with ``confirmation = k``; at most ``retries`` resends inside ``timeout_s`` overall.
        IN_PROGRESS stops the resending and waits for the final result until the deadline. With ``settle_s``,
        later ACKs of the same command inside that window replace the first (PX4's double ACK).

        Raises :class:`CommandError` (``result`` = the MAV_RESULT) when refused,
        :class:`CommandTimeout` (a CommandError and a LinkTimeout) when no final ACK came.
        """
        self._check_fault()
        cfg = self.config
        loop = self._loop()
        timeout_s = cfg.command_deadline_s if timeout_s is None else timeout_s
        retries = cfg.command_retries if retries is None else retries
        component = cfg.autopilot_component_id if component is None else component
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
                        self.send_command(command, params, attempt, component)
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
                        wait_s = min(wait_s * cfg.ack_backoff, cfg.ack_timeout_max_s)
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

    def send_command(self, command: int, params, confirmation: int, component: int | None = None) -> None:
        """One COMMAND_LONG, no ACK awaited (``component`` None = the autopilot)."""
        self._send(codec.command_long(command, params, target_system=self.target_system,
                                      target_component=self.config.autopilot_component_id
                                      if component is None else component, confirmation=confirmation))

    async def _next_ack(self, queue: asyncio.Queue, until_s: float):
        remaining = until_s - self._loop().time()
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

    async def retry_temporarily_rejected(self, fn: Callable[[float], Awaitable[object]], deadline: float,
                                         what: str) -> None:
        """``await fn(remaining_s)`` again after TEMPORARILY_REJECTED, waiting ``retry_delay_s``
        doubled each time up to ``retry_delay_max_s``, until ``deadline`` (loop time)."""
        loop = self._loop()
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

    # ---- receive side (called by the link's dispatch) --------------------------------------------
    def awaits_ack(self, command: int) -> bool:
        """A command with this id is in flight (its ACK may come from any component we addressed)."""
        return command in self._ack_queues

    def on_ack(self, msg: mavlink.MAVLink_command_ack_message) -> None:
        """A COMMAND_ACK from the target system: hand it to the command waiting for it."""
        if msg.target_system not in (0, self.own_system_id) or \
                msg.target_component not in (0, self.own_component_id):
            return
        q = self._ack_queues.get(msg.command)
        if q is not None:
            q.put_nowait(msg)

    def fail_pending(self, fault: LinkError) -> None:
        """Make every command in flight raise ``fault``."""
        for q in self._ack_queues.values():
            q.put_nowait(fault)

"""A mission: N vehicle agents in one process, the control socket and the stop logic.

One :class:`~swarm_ctl.agent.agent.VehicleAgent` per vehicle, each its own ``TaskGroup`` (run as a
task of the mission's group, with its failure *contained*: one vehicle failing does not land the
others — it is reported in ``status`` and in the exit code). Many vehicles per process
(``vehicles: [..]`` in one config) and one process per vehicle (one vehicle per config, a distinct
``--name``) both work; the agents meet on the swarm bus either way.

Control socket protocol (JSON lines, :mod:`swarm_ctl.agent.control_socket`):

* ``{"cmd": "status"}`` → ``{"ok": true, "mission": NAME, "pid": PID, "vehicles": [status...]}``
* ``{"cmd": "stop"}``   → every agent leaves OFFBOARD with its end action; the reply comes once every
  vehicle is landed + disarmed (or holding), or after ``deadlines.stop_s``:
  ``{"ok": bool, "reason": str, "vehicles": [...]}``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
from typing import Any

from swarm_ctl.agent.agent import VehicleAgent
from swarm_ctl.agent.control_socket import ControlServer, MissionLock, MissionPaths, runtime_dir
from swarm_ctl.agent.detector import FrameHub
from swarm_ctl.agent.lifecycle import AgentError, Phase
from swarm_ctl.agent.perception import DEFAULT_FRAME_URL
from swarm_ctl.bus import BusHub
from swarm_ctl.config import MissionConfig

log = logging.getLogger(__name__)

OK_END = {"landed", "holding"}


class Mission:
    """Run every vehicle of ``cfg``; ``await run()`` returns the exit code (0 = every vehicle ended well)."""

    def __init__(self, cfg: MissionConfig, *, name: str = "default", runtime: str | None = None,
                 handle_signals: bool = True, agent_kwargs: dict[str, Any] | None = None) -> None:
        cfg.check_one_process()
        self.cfg = cfg
        self.name = name
        self.paths = MissionPaths(runtime_dir(runtime or cfg.runtime_dir), name)
        # one bus socket for all the agents of this process (each datagram parsed once)
        self.bus_hub = BusHub(cfg.bus)
        # tick_phase i/N: the agents' scheduled control ticks are spread over the period
        n = len(cfg.vehicles)
        self.agents = [VehicleAgent(cfg, v, bus_hub=self.bus_hub, tick_phase=i / n, **(agent_kwargs or {}))
                       for i, v in enumerate(cfg.vehicles)]
        self.handle_signals = handle_signals
        self._stop_requested = asyncio.Event()
        self._done = asyncio.Event()
        self._replies_pending = 0
        self.lock = MissionLock(self.paths, [v.url for v in cfg.vehicles])
        self.result_reason = ""
        self._tasks: list[asyncio.Task] = []

    # ---- control -------------------------------------------------------------------------------
    def request_stop(self, reason: str = "mission stop") -> None:
        if not self._stop_requested.is_set():
            log.info("mission %s: stopping (%s)", self.name, reason)
            self._stop_requested.set()
        for a in self.agents:
            a.request_stop(reason)

    def _on_signal(self, name: str) -> None:
        """First SIGINT/SIGTERM = mission stop; a second one abandons the end actions."""
        if not self._stop_requested.is_set():
            self.request_stop(f"signal {name}")
            return
        log.error("mission %s: second %s: abandoning the end actions (vehicles fall back to PX4's "
                  "offboard-loss failsafe)", self.name, name)
        for t in self._tasks:
            t.cancel()

    def status(self) -> dict[str, Any]:
        return {"ok": True, "mission": self.name, "pid": os.getpid(),
                "stopping": self._stop_requested.is_set(), "bus": self.bus_hub.security_report(),
                "vehicles": [{**a.status(), "link_signing": a.link.signing_status} for a in self.agents]}

    def outcome(self) -> tuple[bool, str]:
        bad = [a for a in self.agents if a.end_result not in OK_END]
        if not bad:
            return True, "every vehicle " + "/".join(sorted({a.end_result or "?" for a in self.agents}))
        return False, "; ".join(f"{a.name}: {a.error or a.phase.value}" for a in bad)

    async def _handle(self, req: dict[str, Any]) -> dict[str, Any]:
        cmd = req.get("cmd")
        if cmd == "status":
            return self.status()
        if cmd == "stop":
            self._replies_pending += 1
            try:
                self.request_stop("mission stop (control socket)")
                try:
                    async with asyncio.timeout(self.cfg.deadlines.stop_s):
                        await self._done.wait()
                except TimeoutError:
                    waiting = [a.name for a in self.agents if not a.finished]
                    return {"ok": False, "reason": f"timeout after {self.cfg.deadlines.stop_s:.0f} s waiting "
                                                   f"for {', '.join(waiting)}", **self.status()}
                ok, reason = self.outcome()
                return {**self.status(), "ok": ok, "reason": reason}
            finally:
                self._replies_pending -= 1
        return {"ok": False, "reason": f"unknown command {cmd!r} (status | stop)"}

    # ---- run -----------------------------------------------------------------------------------
    async def _run_agent(self, agent: VehicleAgent) -> None:
        try:
            await agent.run()
        except AgentError as exc:
            log.error("mission %s: %s", self.name, exc)

    async def run(self, ready: asyncio.Event | None = None) -> int:
        """Lock, serve the control socket, fly every vehicle; exit code 0 when all ended well."""
        self.lock.acquire()  # MissionRunning if another mission holds the name or an endpoint
        server = ControlServer(self.paths.sock, self._handle)
        hub = None
        loop = asyncio.get_running_loop()
        installed = []
        try:
            await server.start()
            on_frames = [a for a in self.agents if a.vehicle.video_url is None]  # the rest have video
            if self.cfg.detection.source == "image" and len(on_frames) > 1:
                # one frame socket per process, shared by the agents (frames carry the system id)
                hub = await FrameHub(self.cfg.detection.frame_url or DEFAULT_FRAME_URL).open()
                for a in on_frames:
                    a.frame_hub = hub
            if self.handle_signals:
                for sig in (signal.SIGINT, signal.SIGTERM):
                    with contextlib.suppress(NotImplementedError, RuntimeError):
                        loop.add_signal_handler(sig, self._on_signal, signal.Signals(sig).name)
                        installed.append(sig)
            log.info("mission %s: %d vehicle(s), control socket %s", self.name, len(self.agents),
                     self.paths.sock)
            if ready is not None:
                ready.set()
            async with asyncio.TaskGroup() as tg:
                self._tasks = [tg.create_task(self._run_agent(a), name=f"agent-{a.name}")
                               for a in self.agents]
            self._done.set()
            ok, reason = self.outcome()
            self.result_reason = reason
            log.log(logging.INFO if ok else logging.ERROR, "mission %s ended: %s", self.name, reason)
            # let a pending `mission stop` reply go out before the socket closes
            for _ in range(100):
                if self._replies_pending == 0:
                    break
                await asyncio.sleep(0.02)
            return 0 if ok else 1
        finally:
            for sig in installed:
                loop.remove_signal_handler(sig)
            if hub is not None:
                hub.close()
            self.bus_hub.close()
            await server.close()
            self.lock.release()


def phase_counts(mission: Mission) -> dict[str, int]:
    out: dict[str, int] = {}
    for a in mission.agents:
        out[a.phase.value] = out.get(a.phase.value, 0) + 1
    return out


__all__ = ["Mission", "Phase", "phase_counts"]

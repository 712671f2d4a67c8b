"""``swarm-ctl demo``: the emulated swarm end to end (emulator + N agents over real loopback MAVLink).

One event loop runs, in-process:

* the emulator (:class:`sim_bridge.runner.SimRunner`: N PX4-like vehicles, the ground target, the
  synthetic camera) on free loopback ports (``--default-ports``: PX4 SITL's 14540+i);
* the mission (:class:`swarm_ctl.agent.mission.Mission`: one agent per vehicle, each following the
  vehicle's clock, so ``--speed`` > 1 is flown at 1/Δt of *simulated* time);
* a ground-truth sampler (:class:`swarm_ctl.report.truth.TruthLogger`) reading the emulator's fleet
  and target at its physics time;
* a progress callback (the CLI layer, :mod:`swarm_ctl.demo_cli`, shows a rich table on a TTY, plain
  lines otherwise).

The run ends by itself after ``--duration`` simulated seconds of tracking after OFFBOARD (default
20 s = the paper's 200 iterations at Δt = 0.1 s); the agents then leave OFFBOARD with the end action
(``hold`` by default, ``land`` waits for touchdown) and the results go through the report package:
``runs/<UTC stamp>/`` (or ``--out``) with ``metrics.csv``, ``summary.json``, the PNG figures, the
agents' step logs (``logs/``) and the ground truth (``truth.jsonl``).

``--pure`` runs the pure closed-loop simulation (:func:`swarm_ctl.sim.simulate`) of the same
scenario through the same writer instead.

Limits (``--limits``): ``paper`` (default) widens the vehicles' limits as far as the emulated PX4
parameters allow (MPC_XY_VEL_MAX 20 m/s, MPC_ACC_HOR / MPC_ACC_HOR_MAX 15 m/s², yaw 120 °/s) — the
paper's target speeds up as ‖v_q‖ = t m/s — and gives the agents the same limits and the adaptive IBVS gain of
:func:`swarm_ctl.sim.paper_core_config`, and its target model (constant velocity: the paper's
target's jerk defeats the missions' constant-acceleration default); ``px4`` keeps PX4's defaults on
both sides and the mission defaults.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import shutil
import signal
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarm_ctl.errors import ConfigError, SwarmCtlError

log = logging.getLogger(__name__)

#: The paper's run length: 200 control iterations of Δt = 0.1 s after OFFBOARD.
PAPER_TRACKING_S = 20.0
#: Ground-truth sampling period (simulated s); the report interpolates it onto the control ticks.
TRUTH_PERIOD_S = 0.02
#: Wall seconds between two live-progress updates.
PROGRESS_PERIOD_S = 1.0
#: Emulated PX4 parameters of ``--limits paper`` (the widest the emulator's parameter ranges allow).
#: MPC_TILTMAX_AIR 70°: the airframe's level top speed g·tan 70° / (1.0 /s of drag) = 27 m/s, above the 20
PAPER_PX4_PARAMS = {"MPC_XY_VEL_MAX": 20.0, "MPC_ACC_HOR": 15.0, "MPC_ACC_HOR_MAX": 15.0,
                    "MPC_YAWRAUTO_MAX": 120.0, "MPC_TILTMAX_AIR": 70.0}
#: Agent limits of ``--limits paper`` (match PAPER_PX4_PARAMS; the emulated gimbal turns at 90 °/s).
PAPER_AGENT_LIMITS = {"max_speed_xy_m_s": 20.0, "max_accel_xy_m_s2": 15.0, "max_yaw_rate_deg_s": 120.0,
                      "max_gimbal_rate_deg_s": 90.0}
#: Multicast group prefix of the demo's swarm bus (the last octet follows the bus port).
BUS_GROUP_PREFIX = "239.255.148."
#: Wall-clock deadline for every vehicle to reach tracking (scaled down by ``--speed``, at least 20 s).
STARTUP_TIMEOUT_S = 120.0



class DemoError(SwarmCtlError):
    """The demo could not complete (names the phase and why)."""


@dataclass(frozen=True)
class DemoOptions:
    """Validated options of one demo run (see :func:`add_demo_arguments` for the meaning)."""

    vehicles: int | None = None
    scenario: str | None = None
    speed: float = 1.0
    out_dir: Path = Path("runs")
    run_dir: Path | None = None
    duration_s: float = PAPER_TRACKING_S
    pure: bool = False
    limits: str = "paper"
    end_action: str = "hold"
    default_ports: bool = False
    plots: bool = True
    live: bool | None = None  # None: rich table iff stdout is a TTY
    seed: int | None = None
    point_target: bool = False  # the paper's point target instead of the scenario's box

    def __post_init__(self) -> None:
        if self.vehicles is not None and not 1 <= self.vehicles <= 50:
            raise ConfigError("--vehicles", f"must be in 1..50, got {self.vehicles}")
        if not (math.isfinite(self.speed) and 0 < self.speed <= 50):
            raise ConfigError("--speed", f"must be in (0, 50], got {self.speed}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError("--duration", f"must be > 0, got {self.duration_s}")
        if self.limits not in ("paper", "px4"):
            raise ConfigError("--limits", f"must be 'paper' or 'px4', got {self.limits!r}")
        if self.end_action not in ("hold", "land"):
            raise ConfigError("--end-action", f"must be 'hold' or 'land', got {self.end_action!r}")


@dataclass
class DemoResult:
    """What a run produced: the results directory, the summary and run facts."""

    run_dir: Path
    summary: dict[str, Any]
    paths: Any  # swarm_ctl.report.results_dir.RunPaths
    wall_time_s: float
    facts: dict[str, Any] = field(default_factory=dict)
    record: Any = None  # the swarm_ctl.report.record.RunRecord written (trimmed to duration / Δt)


# ---- command line --------------------------------------------------------------------------------
def load_demo_scenario(opts: DemoOptions):
    """The emulator scenario of ``opts`` (name/path, ``--vehicles`` and ``--seed`` applied)."""
    from sim_bridge.scenario import resolve_scenario, with_vehicle_count
    from swarm_ctl.config import validate

    sc = resolve_scenario(opts.scenario)
    if opts.vehicles is not None and opts.vehicles != sc.vehicles.n:
        sc = with_vehicle_count(sc, opts.vehicles)
    if opts.seed is not None or opts.point_target:
        data = sc.model_dump()
        if opts.seed is not None:
            data["seed"] = opts.seed
        if opts.point_target:
            data["camera"]["box"] = {"length_m": 0.0, "width_m": 0.0, "height_m": 0.0}
        sc = validate(type(sc), data, source="--seed/--point-target")
    return sc


def core_sections(opts: DemoOptions, scenario) -> dict[str, Any]:
    """Camera (the scenario's intrinsics), control and limits sections shared by agents and --pure."""
    from swarm_ctl.sim import paper_core_config

    sections: dict[str, Any] = {"camera": scenario.camera.intrinsics.model_dump()}
    if opts.limits == "paper":
        paper = paper_core_config()
        sections["control"] = paper.control.model_dump()
        sections["limits"] = PAPER_AGENT_LIMITS
        # the paper's target speeds up as ‖v_q‖ = t with kinks: its jerk defeats the missions' CA model
        # (docs/EST.md), so the reproduction keeps the paper case's CV model (other estimator
        # fields keep the mission defaults)
        sections["estimator"] = {"motion_model": paper.estimator.motion_model}
        # the law's yaw rate goes to the gimbal's earth-frame yaw, as in missions: the emulated vehicle's
        # own yaw is PX4's (0.4 s behind the command, and at the paper's 70° of tilt its heading wobbles
        # by tenths of a radian), which does not converge on the paper's target (docs/DEMO.md)
        sections["camera"]["gimbal_yaw_lock"] = True
    return sections


def mission_config(opts: DemoOptions, scenario, base_port: int, bus_port: int, log_dir: Path,
                   runtime: Path):
    """The agents' :class:`~swarm_ctl.config.MissionConfig` for ``scenario`` on ``base_port + i``."""
    from swarm_ctl.config import MissionConfig, validate

    starts = scenario.vehicle_starts()
    data: dict[str, Any] = {
        "vehicles": [{"url": f"udpin://127.0.0.1:{base_port + i}", "system_id": s.system_id,
                      "name": f"uav{s.system_id}"} for i, s in enumerate(starts)],
        "altitude_m": scenario.vehicles.altitude_m,
        "end_action": opts.end_action,
        "log_dir": str(log_dir),
        "runtime_dir": str(runtime),
        "bus": {"port": bus_port, "group": BUS_GROUP_PREFIX + str(bus_port % 250 + 1)},
        **core_sections(opts, scenario),
    }
    return validate(MissionConfig, data, source="demo")


# ---- the emulated run ------------------------------------------------------------------------------
class TruthSampler:
    """Writes the emulator's ground truth (fleet + target at its physics time) every ``period_s``."""

    def __init__(self, runner, path: Path, period_s: float = TRUTH_PERIOD_S) -> None:
        from swarm_ctl.report.truth import TruthLogger

        self.runner = runner
        self.period_s = period_s
        self.logger = TruthLogger(path)
        self._phys_dt = 1.0 / runner.config.scenario.physics.rate_hz
        self._next = 0.0
        self.samples = 0
        self.latest: dict[str, np.ndarray] | None = None

    def physics_time_s(self) -> float:
        """Simulated time of the fleet state (physics steps × physics Δt)."""
        return self.runner.stats.physics_steps * self._phys_dt

    def target_state(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        tgt = self.runner.target
        if tgt.capped:  # a stateful follower: its latest state (updated at the emulator's ticks)
            return np.array(tgt._p, float), np.array(tgt._v, float)
        tm = tgt.motion_time(t)
        if not math.isfinite(tm):
            p, _ = tgt.motion.state(0.0)
            return np.asarray(p, float), np.zeros(3)
        p, v = tgt.motion.state(tm)
        return np.asarray(p, float), np.asarray(v, float)

    def sample(self) -> None:
        t = self.physics_time_s()
        if t + 1e-9 < self._next:
            return
        self._next = t + self.period_s
        f = self.runner.fleet
        tp, tv = self.target_state(t)
        self.logger.write(t, tp, tv, f.pos_ned_m, f.vel_ned_m_s, f.yaw_rad, f.gimbal_yaw_rad,
                          f.gimbal_pitch_rad)
        self.latest = {"t_s": np.array(t), "target_pos_ned_m": tp, "target_vel_ned_m_s": tv,
                       "pos_ned_m": f.pos_ned_m.copy(), "vel_ned_m_s": f.vel_ned_m_s.copy(),
                       "gimbal_yaw_rad": f.gimbal_yaw_rad.copy(),
                       "gimbal_pitch_rad": f.gimbal_pitch_rad.copy()}
        self.samples += 1

    async def run(self, stop: asyncio.Event) -> None:
        speed = self.runner.config.speed
        try:
            while not stop.is_set():
                self.sample()
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(self.period_s / speed / 2):
                        await stop.wait()
        finally:
            self.logger.close()


def progress_rows(mission, truth: TruthSampler | None) -> dict[str, dict[str, Any]]:
    """Per UAV: phase, e_a (agent), speed / position / target (ground truth when known), detected."""
    rows: dict[str, dict[str, Any]] = {}
    latest = truth.latest if truth is not None else None
    for i, a in enumerate(mission.agents):
        st = a.status()
        det = getattr(a, "_last_detection", None)
        fresh = det is not None and a.clock.now() - det.t_s <= 2.0 * a.dt_s
        row: dict[str, Any] = {"phase": st["phase"], "e_a": st["e_a"], "detected": bool(fresh)}
        if latest is not None:
            row["pos_ned_m"] = latest["pos_ned_m"][i].tolist()
            row["meas_vel_ned_m_s"] = latest["vel_ned_m_s"][i].tolist()
            row["target_pos_ned_m"] = latest["target_pos_ned_m"].tolist()
        else:
            row["pos_ned_m"] = st["pos_ned_m"]
            row["meas_vel_ned_m_s"] = None
            row["target_pos_ned_m"] = (st.get("target") or {}).get("pos_ned_m")
        rows[a.name] = row
    return rows


def progress_line(rows: dict[str, dict[str, Any]], t_s: float, fov_deg: float = 80.0) -> str:
    """One plain progress line: sim time, per UAV phase / e_a / speed / range, effective coverage."""
    from swarm_ctl import metrics as M

    parts = [f"t={t_s:6.1f}s"]
    pos, seen, tgt = [], [], None
    for name, r in rows.items():
        p, v, q = r.get("pos_ned_m"), r.get("meas_vel_ned_m_s"), r.get("target_pos_ned_m")
        ea = r.get("e_a")
        sp = "-" if v is None else f"{float(np.linalg.norm(v)):.1f}"
        rng = "-" if p is None or q is None else f"{float(np.linalg.norm(np.subtract(q, p))):.0f}"
        parts.append(f"{name} {r['phase']} e_a={'-' if ea is None else f'{ea:.1e}'} v={sp} d={rng}")
        if p is not None:
            pos.append(np.asarray(p, float))
            seen.append(bool(r.get("detected")))
        if q is not None and tgt is None:
            tgt = np.asarray(q, float)
    if tgt is not None and pos:
        b = M.bearings_from_target(np.array(pos), tgt)
        eff = math.degrees(float(M.effective_view_angle_rad(b, math.radians(fov_deg), valid=np.array(seen))))
        parts.append(f"coverage {eff:.0f}°")
    return " | ".join(parts)


Progress = Callable[[dict[str, dict[str, Any]], float, bool], None]


async def run_emulated(opts: DemoOptions, progress: Progress | None = None,
                       now: Callable[[], float] = time.perf_counter) -> DemoResult:
    """Emulator + agents in this event loop; returns once the results are written."""
    from sim_bridge.ports import PortPlan, consecutive_free_udp_ports, free_udp_ports
    from sim_bridge.runner import RunnerConfig, SimRunner
    from swarm_ctl.agent.lifecycle import Phase
    from swarm_ctl.agent.mission import Mission
    from swarm_ctl.report.converters import from_step_logs
    from swarm_ctl.report.results_dir import new_run_dir, write_run

    wall0 = now()
    sc = load_demo_scenario(opts)
    n = sc.vehicles.n
    run_dir = Path(opts.run_dir) if opts.run_dir is not None else new_run_dir(opts.out_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    log_dir = run_dir / "logs"
    if log_dir.exists():  # step logs are appended to: start clean
        shutil.rmtree(log_dir)
    if opts.default_ports:
        ports = PortPlan()  # PX4 SITL: 14540+i, GCS 14550, local 14580+i / 18570+i
    else:
        ports = PortPlan(base_port=consecutive_free_udp_ports(n), gcs_port=0, local_port_base=0,
                         gcs_local_port_base=0)
    bus_port = free_udp_ports(1)[0]
    params = dict(PAPER_PX4_PARAMS) if opts.limits == "paper" else {}
    runner = SimRunner(RunnerConfig(scenario=sc, speed=opts.speed, ports=ports, param_overrides=params))
    runtime = Path(tempfile.mkdtemp(prefix="swarm-demo-"))  # control socket (short path: AF_UNIX limit)
    try:
        cfg = mission_config(opts, sc, ports.base_port, bus_port, log_dir, runtime)
        mission = Mission(cfg, name=f"demo{ports.base_port}", runtime=str(runtime), handle_signals=False)
    except BaseException:
        shutil.rmtree(runtime, ignore_errors=True)
        raise
    stop_truth = asyncio.Event()
    truth = TruthSampler(runner, run_dir / "truth.jsonl")
    interrupted = asyncio.Event()
    loop = asyncio.get_running_loop()
    installed = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            loop.add_signal_handler(sig, interrupted.set)
            installed.append(sig)
    log.info("demo: %d UAVs, scenario %s, speed %g, ports %d.., bus %d, results %s", n, sc.name,
             opts.speed, ports.base_port, bus_port, run_dir)
    mission_task: asyncio.Task | None = None
    truth_task: asyncio.Task | None = None
    t_track0: float | None = None
    shown_final = False
    show: Callable[..., None] | None = None
    try:
        await runner.start()
        truth_task = asyncio.create_task(truth.run(stop_truth), name="demo-truth")
        mission_task = asyncio.create_task(mission.run(), name="demo-mission")
        agents = mission.agents
        last_progress = -math.inf

        def show(final: bool = False) -> None:
            nonlocal last_progress, shown_final
            if progress is not None and not shown_final and (
                    final or now() - last_progress >= PROGRESS_PERIOD_S):
                last_progress = now()
                shown_final = final
                progress(progress_rows(mission, truth), truth.physics_time_s(), final)

        startup_deadline = now() + max(20.0, STARTUP_TIMEOUT_S / opts.speed)
        while True:  # start-up: every agent tracking in OFFBOARD
            if mission_task.done():
                raise DemoError("the mission ended during start-up: " + _mission_reason(mission))
            if interrupted.is_set():
                raise KeyboardInterrupt
            if all(a.phase is Phase.TRACKING for a in agents):
                break
            if now() > startup_deadline:
                raise DemoError("start-up timed out: "
                                + ", ".join(f"{a.name} {a.phase.value}" for a in agents))
            show()
            await asyncio.sleep(0.01)
        t_track0 = min(a.clock.now() for a in agents)  # vehicle time when the last one started tracking
        t_end = t_track0 + opts.duration_s + 2.5 * cfg.control.dt_s
        log.info("demo: every UAV tracking at t=%.1f s; tracking until t=%.1f s", t_track0, t_end)
        while agents[0].clock.now() < t_end:  # tracking
            if mission_task.done():
                raise DemoError("the mission ended while tracking: " + _mission_reason(mission))
            if interrupted.is_set():
                log.warning("demo: interrupted; stopping the agents and writing what was flown")
                break
            show()
            await asyncio.sleep(0.05)
        show(final=True)
        mission.request_stop("demo finished")
        try:
            async with asyncio.timeout(max(30.0, cfg.deadlines.stop_s / opts.speed)):
                rc = await mission_task
        except TimeoutError:
            raise DemoError("the agents did not stop in time: " + _mission_reason(mission)) from None
        if rc != 0:
            raise DemoError("the mission did not end well: " + _mission_reason(mission))
        end_results = {a.name: a.end_result for a in agents}
    finally:
        if show is not None and not shown_final:  # close a live display on the way out
            with contextlib.suppress(Exception):
                show(final=True)
        for sig in installed:
            loop.remove_signal_handler(sig)
        if mission_task is not None and not mission_task.done():
            mission.request_stop("demo aborted")
            with contextlib.suppress(TimeoutError, asyncio.CancelledError, Exception):
                async with asyncio.timeout(5.0):
                    await mission_task
            if not mission_task.done():
                mission_task.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await mission_task
        stop_truth.set()
        if truth_task is not None:
            with contextlib.suppress(asyncio.CancelledError):
                await truth_task
        else:
            truth.logger.close()
        runner.stop()
        stats = await runner.wait()
        shutil.rmtree(runtime, ignore_errors=True)

    logs = [log_dir / f"{a.name}.jsonl" for a in mission.agents]
    loop_stats = {a.name: a.loop_summary() for a in mission.agents}
    info = {"mode": "emulated", "scenario": sc.name, "seed": sc.seed, "speed": opts.speed,
            "point_target": opts.point_target,
            "limits": opts.limits, "end_action": opts.end_action, "end_results": end_results,
            "base_port": ports.base_port, "tracking_start_sim_s": t_track0,
            "tracking_duration_s": opts.duration_s, "interrupted": interrupted.is_set(),
            "agent_loops": loop_stats}
    # each agent logs about its own vehicle's EKF origin (as on PX4); the truth is in the world frame
    origins = [v.origin_ned_m for v in runner.vehicles]
    record = from_step_logs(logs, truth_path=run_dir / "truth.jsonl", dt_s=cfg.control.dt_s,
                            origin_offsets_ned_m=origins,
                            camera=cfg.camera.model(), desired_distance_m=cfg.control.desired_distance_m,
                            fov_deg=80.0, phases={Phase.TRACKING.value}, info=info,
                            # the paper's u, v: the centre of the target's bounding box, as the camera reports
                            target_box_lwh_m=(sc.camera.box.length_m, sc.camera.box.width_m,
                                              sc.camera.box.height_m))
    record = trim_record(record, int(round(opts.duration_s / cfg.control.dt_s)))
    paths, summary = write_run(record, run_dir=run_dir, plots=opts.plots)
    wall = now() - wall0
    facts = {"sim_time_s": stats.sim_time_s, "speed": opts.speed,
             "achieved_speed": stats.sim_time_s / stats.wall_time_s if stats.wall_time_s > 0 else math.nan,
             "telemetry_on_time": stats.fraction_on_time}
    return DemoResult(run_dir, summary, paths, wall, facts, record)


def _mission_reason(mission) -> str:
    ok, reason = mission.outcome()
    return reason or ("ok" if ok else "unknown")


def trim_record(record, steps: int):
    """The first ``steps`` iterations of ``record`` (all of it if shorter)."""
    from swarm_ctl.report.record import RunRecord

    if record.steps <= steps:
        return record
    s = slice(0, steps)
    return RunRecord(
        t_s=record.t_s[s], uav_pos_ned_m=record.uav_pos_ned_m[s], uav_vel_ned_m_s=record.uav_vel_ned_m_s[s],
        uav_yaw_rad=record.uav_yaw_rad[s], target_pos_ned_m=record.target_pos_ned_m[s],
        target_vel_ned_m_s=record.target_vel_ned_m_s[s], uv_px=record.uv_px[s], dt_s=record.dt_s,
        camera=record.camera, desired_distance_m=record.desired_distance_m, fov_deg=record.fov_deg,
        info=record.info,
        cmd_vel_ned_m_s=None if record.cmd_vel_ned_m_s is None else record.cmd_vel_ned_m_s[s],
        target_est_pos_ned_m=None if record.target_est_pos_ned_m is None else record.target_est_pos_ned_m[s])


# ---- the pure run ----------------------------------------------------------------------------------
def run_pure(opts: DemoOptions, now: Callable[[], float] = time.perf_counter) -> DemoResult:
    """The pure closed-loop simulation of the scenario's start (paper motion), same writer."""
    from swarm_ctl import sim
    from swarm_ctl.config import CoreConfig, validate
    from swarm_ctl.report.converters import from_sim_result
    from swarm_ctl.report.results_dir import new_run_dir, write_run

    wall0 = now()
    sc = load_demo_scenario(opts)
    core = validate(CoreConfig, core_sections(opts, sc), source="demo --pure")
    if sc.target.motion.kind != "paper":
        raise ConfigError("--pure", f"the pure simulation flies the paper's target motion; scenario "
                                    f"{sc.name!r} has {sc.target.motion.kind!r}")
    starts = sc.vehicle_starts()
    steps = int(round(opts.duration_s / core.control.dt_s))
    scenario = sim.Scenario(uav_pos_ned_m=tuple(tuple(float(x) for x in s.pos_ned_m) for s in starts),
                            uav_yaw_rad=tuple(float(s.yaw_rad) for s in starts),
                            gimbal_pitch_rad=float(starts[0].gimbal_pitch_rad),
                            target_pos_ned_m=tuple(float(x) for x in sc.target.motion.start_ned_m),
                            steps=steps)
    result = sim.simulate(core, scenario)
    record = from_sim_result(result, info={"mode": "pure", "scenario": sc.name, "limits": opts.limits})
    run_dir = Path(opts.run_dir) if opts.run_dir is not None else new_run_dir(opts.out_dir)
    paths, summary = write_run(record, run_dir=run_dir, plots=opts.plots)
    return DemoResult(run_dir, summary, paths, now() - wall0, {}, record)


__all__ = ["DemoError", "DemoOptions", "DemoResult", "run_emulated", "run_pure"]

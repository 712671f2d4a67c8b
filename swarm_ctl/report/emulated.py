"""Reference *emulated* sweep runner: ``sim-bridge run`` + ``swarm-ctl mission start`` over MAVLink.

:class:`EmulatedRunner` runs one :class:`~swarm_ctl.report.sweep.RunSpec` end to end through the
public command lines, each in its own process, on free loopback ports:

1. ``sim-bridge run --scenario <motion> --vehicles N --seed <seed> --speed <speed>`` — N emulated
   PX4 vehicles, the target and the synthetic camera (airborne, in HOLD);
2. ``swarm-ctl mission start --config <generated mission.yaml>`` — the N agents (end action
   ``hold``, step logs into a temporary directory, a private swarm-bus port);
3. wait until the first vehicle has logged ``spec.steps`` control ticks in the ``tracking`` phase
   (deadline ``timeout_s`` of wall time), then SIGINT the mission (= ``mission stop``) and the
   emulator, and convert the step logs with :func:`~swarm_ctl.report.converters.from_step_logs`.

Ground truth: the emulator publishes the target as its own MAVLink system (id 200, a ground
rover) on the GCS link. The runner listens there (:class:`TargetTruthListener`) and writes the
target's ``LOCAL_POSITION_NED`` as target-only truth, so range errors and coverage are measured
about the *true* target. Vehicle states and detections come from the agents' logs: GPS-noisy
positions and the detector's pixels, with NaN where a frame was missed. A missed frame counts as
"not converged", so with detection dropout ``converged_iteration`` stays null. When the emulator
can write a full :class:`~swarm_ctl.report.truth.TruthLogger` file, set ``truth_flag`` to the
option that turns it on (e.g. ``"--truth-log"``). The record then also takes the vehicles from
the truth, with true pixel projections.

Scenario names are ``sim-bridge`` scenarios (``configs/*.yaml``: ``paper``, ``figure_eight``,
``random_start``); ``spec.start`` is ignored (the scenario places the vehicles); ``spec.dt_s`` is
the agents' control period (written into the mission file). Run one at a time on a small machine
(``--workers 1``): each run is two processes that run in real time × ``speed``.

    .venv/bin/python tools/sweep.py --runner swarm_ctl.report.emulated:EmulatedRunner --workers 1 \\
        -n 3 --seeds 1 --motions figure_eight --steps 300
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from sim_bridge.ports import consecutive_free_udp_ports
from swarm_ctl.report.converters import from_step_logs
from swarm_ctl.report.record import RunRecord, RunRecordError

log = logging.getLogger(__name__)



def _work_dir(keep_dir, tag: str, prefix: str) -> Path:
    """A fresh directory for one run: ``keep_dir/tag`` (emptied) when kept, else a temporary one."""
    if keep_dir is None:
        return Path(tempfile.mkdtemp(prefix=f"{prefix}-{tag}-"))
    work = Path(keep_dir) / tag
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    return work

class EmulatedRunError(RuntimeError):
    """An emulated run did not produce enough tracking steps (names the run and shows the logs' tail)."""


class TargetTruthListener(threading.Thread):
    """Listens on a loopback UDP port (the emulator's GCS link) and writes every
    ``LOCAL_POSITION_NED`` of system ``target_system_id`` as a target-only truth line
    ``{"t_s", "target_pos_ned_m", "target_vel_ned_m_s"}`` (``t_s`` = its ``time_boot_ms``, the
    emulator's simulated clock, the agents' time base). ``stop()`` ends it and closes the file."""

    def __init__(self, path: str | Path, target_system_id: int = 200, host: str = "127.0.0.1") -> None:
        super().__init__(name="target-truth", daemon=True)
        self.path = Path(path)
        self.target_system_id = int(target_system_id)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, 0))
        self._sock.settimeout(0.2)
        self.port = int(self._sock.getsockname()[1])
        self._stop_evt = threading.Event()
        self.lines = 0

    def run(self) -> None:
        from pymavlink.dialects.v20 import common as mavlink2

        mav = mavlink2.MAVLink(None)
        mav.robust_parsing = True
        try:
            with self.path.open("w") as fh:
                while not self._stop_evt.is_set():
                    try:
                        data, _ = self._sock.recvfrom(65535)
                    except TimeoutError:
                        continue
                    except OSError:
                        break
                    for m in mav.parse_buffer(data) or []:
                        if m.get_srcSystem() != self.target_system_id:
                            continue
                        if m.get_type() == "LOCAL_POSITION_NED":
                            fh.write(json.dumps({"t_s": m.time_boot_ms / 1000.0,
                                                 "target_pos_ned_m": [m.x, m.y, m.z],
                                                 "target_vel_ned_m_s": [m.vx, m.vy, m.vz]}) + "\n")
                            self.lines += 1
        finally:
            self._sock.close()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop_evt.set()
        self.join(timeout_s)


def _tail(path: Path, n: int = 8) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return "(no output)"


def _count_tracking(path: Path) -> int:
    try:
        with path.open() as fh:
            return sum(1 for line in fh if '"phase":"tracking"' in line)
    except OSError:
        return 0


def _stop(proc: subprocess.Popen, grace_s: float) -> None:
    """SIGINT, then SIGTERM, then SIGKILL this one process (never a group or a name)."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            return
        proc.send_signal(sig)
        try:
            proc.wait(timeout=grace_s)
            return
        except subprocess.TimeoutExpired:
            continue


@dataclass(frozen=True)
class EmulatedRunner:
    """Run a spec through the emulator and the agents (see the module docstring).

    ``speed``: emulator simulated seconds per wall second; ``timeout_s``: wall-clock deadline for
    the whole run; ``stop_grace_s``: per-signal wait when stopping; ``keep_dir``: keep each run's
    logs under this directory (else a temporary directory, removed afterwards); ``truth_flag``: the
    emulator option that writes a full ground-truth log (None: not available yet — the target's
    truth is then heard on the GCS link); ``target_system_id``: the scenario's target system.
    """

    speed: float = 1.0
    timeout_s: float = 180.0
    stop_grace_s: float = 10.0
    keep_dir: str | None = None
    truth_flag: str | None = None
    target_system_id: int = 200
    name: str = "emulated"

    def _bin(self, tool: str) -> str:
        cand = Path(sys.executable).with_name(tool)
        return str(cand) if cand.exists() else (shutil.which(tool) or tool)

    def __call__(self, spec) -> RunRecord:
        n = int(spec.n_vehicles)
        tag = f"{spec.motion}_n{n:02d}_s{spec.seed}"
        work = _work_dir(self.keep_dir, tag, "swarm-emu")
        try:
            return self._run(spec, n, tag, work)
        finally:
            if self.keep_dir is None:
                shutil.rmtree(work, ignore_errors=True)

    def _run(self, spec, n: int, tag: str, work: Path) -> RunRecord:
        base = consecutive_free_udp_ports(n)
        bus_port = consecutive_free_udp_ports(1)
        logs = work / "logs"
        mission = {
            "vehicles": [{"url": f"udpin://127.0.0.1:{base + i}", "system_id": i + 1,
                          "name": f"vehicle{i + 1}"} for i in range(n)],
            "end_action": "hold",
            "control": {"dt_s": float(spec.dt_s)},
            "bus": {"port": bus_port, "interface": "127.0.0.1"},
            "log_dir": str(logs),
            "runtime_dir": str(work / "rt"),
        }
        mission_path = work / "mission.yaml"
        mission_path.write_text(json.dumps(mission, indent=1) + "\n")  # JSON is valid YAML
        truth_path = work / "truth.jsonl"
        listener = None
        if self.truth_flag:
            gcs_port = 0
        else:
            truth_path = work / "target_truth.jsonl"
            listener = TargetTruthListener(truth_path, self.target_system_id)
            gcs_port = listener.port
        sim_cmd = [self._bin("sim-bridge"), "run", "--scenario", spec.motion, "--vehicles", str(n),
                   "--seed", str(spec.seed), "--speed", str(self.speed), "--base-port", str(base),
                   "--gcs-port", str(gcs_port), "--local-port-base", "0", "--gcs-local-port-base", "0",
                   "--no-status", "--duration", str(self.timeout_s * self.speed + 60.0)]
        if self.truth_flag:
            sim_cmd += [self.truth_flag, str(truth_path)]
        mission_cmd = [self._bin("swarm-ctl"), "mission", "start", "--config", str(mission_path),
                       "--name", f"sweep-{tag}-{os.getpid()}", "--runtime-dir", str(work / "rt")]
        sim_out, mission_out = work / "sim.log", work / "mission.log"
        log.info("%s: emulator on 127.0.0.1:%d.., bus port %d, logs in %s", tag, base, bus_port, logs)
        with sim_out.open("w") as so, mission_out.open("w") as mo:
            if listener is not None:
                listener.start()
            sim = subprocess.Popen(sim_cmd, stdout=so, stderr=subprocess.STDOUT)
            agents = None
            try:
                agents = subprocess.Popen(mission_cmd, stdout=mo, stderr=subprocess.STDOUT)
                first = logs / "vehicle1.jsonl"
                deadline = time.monotonic() + self.timeout_s
                while _count_tracking(first) < spec.steps:
                    if sim.poll() is not None or agents.poll() is not None or time.monotonic() > deadline:
                        what = ("emulator exited" if sim.poll() is not None else
                                "mission exited" if agents.poll() is not None else
                                f"no {spec.steps} tracking steps within {self.timeout_s:.0f} s")
                        raise EmulatedRunError(
                            f"{tag}: {what} ({_count_tracking(first)} tracking steps)\n"
                            f"--- sim-bridge:\n{_tail(sim_out)}\n--- mission:\n{_tail(mission_out)}")
                    time.sleep(0.25)
            finally:
                if agents is not None:
                    _stop(agents, self.stop_grace_s)
                _stop(sim, self.stop_grace_s)
                if listener is not None:
                    listener.stop()
        paths = [logs / f"vehicle{i + 1}.jsonl" for i in range(n)]
        try:
            have_truth = truth_path.exists() and truth_path.stat().st_size > 0
            record = from_step_logs(paths, truth_path=truth_path if have_truth else None,
                                    phases={"tracking"}, resample_dt_s=float(spec.dt_s),
                                    origin_offsets_ned_m=_origins(spec.motion, n, spec.seed),
                                    info={"runner": self.name, "seed": spec.seed, "motion": spec.motion,
                                          "scenario": spec.motion, "speed": self.speed})
        except RunRecordError as exc:
            raise EmulatedRunError(f"{tag}: step logs unusable: {exc}") from None
        if record.steps > spec.steps:
            record = _head(record, spec.steps)
        return record


def _origins(scenario: str, n: int, seed: int):
    """Each vehicle's EKF origin in the scenario frame (its spawn point on the ground), as
    ``sim-bridge run --scenario S --vehicles N --seed X`` places them: the agents log about those."""
    from sim_bridge.scenario import resolve_scenario, with_vehicle_count
    from swarm_ctl.config import validate

    sc = with_vehicle_count(resolve_scenario(scenario), n)
    sc = validate(type(sc), {**sc.model_dump(), "seed": seed}, source="seed")
    if sc.vehicles.local_origin == "shared":
        return None
    return [[s.pos_ned_m[0], s.pos_ned_m[1], 0.0] for s in sc.vehicle_starts()]


def _head(record: RunRecord, k: int) -> RunRecord:
    """The first ``k`` steps of a record."""
    opt = {name: (None if getattr(record, name) is None else getattr(record, name)[:k])
           for name in ("cmd_vel_ned_m_s", "target_est_pos_ned_m")}
    return RunRecord(t_s=record.t_s[:k], uav_pos_ned_m=record.uav_pos_ned_m[:k],
                     uav_vel_ned_m_s=record.uav_vel_ned_m_s[:k], uav_yaw_rad=record.uav_yaw_rad[:k],
                     target_pos_ned_m=record.target_pos_ned_m[:k],
                     target_vel_ned_m_s=record.target_vel_ned_m_s[:k], uv_px=record.uv_px[:k],
                     dt_s=record.dt_s, camera=record.camera, desired_distance_m=record.desired_distance_m,
                     fov_deg=record.fov_deg, info=record.info, **opt)


@dataclass(frozen=True)
class DemoRunner:
    """Runs a spec through the lead's in-process demo stack (:func:`swarm_ctl.demo.run_emulated`:
    emulator + mission in one event loop, full ground truth from a
    :class:`~swarm_ctl.report.truth.TruthLogger`), so the record's states and pixels are the truth.

    ``spec.motion`` is the scenario, ``spec.n_vehicles`` the vehicle count (the scenario's generated
    layout when it differs), ``spec.seed`` the scenario seed, and ``spec.steps × spec.dt_s`` the
    tracking duration. ``speed``, ``limits`` (``paper`` | ``px4``) and ``point_target`` are passed
    through. Pixels are measured on the centre of the scenario's target box (the camera's
    measurement; the ground point with ``point_target``). This is a sweep worker's entry point, so
    it runs its own event loop (``asyncio.run``). ``keep_dir`` keeps each run's directory (logs,
    truth, and plots if ``plots``); otherwise a temporary directory is used and removed.
    """

    speed: float = 1.0
    limits: str = "paper"
    point_target: bool = False
    keep_dir: str | None = None
    plots: bool = False
    name: str = "emulated"

    def __call__(self, spec) -> RunRecord:
        import asyncio

        from swarm_ctl.demo import DemoOptions, load_demo_scenario, run_emulated

        tag = f"{spec.motion}_n{int(spec.n_vehicles):02d}_s{spec.seed}"
        work = _work_dir(self.keep_dir, tag, "swarm-demo")
        try:
            opts = DemoOptions(vehicles=int(spec.n_vehicles), scenario=spec.motion, speed=self.speed,
                               run_dir=work, duration_s=float(spec.steps) * float(spec.dt_s),
                               limits=self.limits, plots=self.plots, live=False, seed=int(spec.seed),
                               point_target=self.point_target)
            box = load_demo_scenario(opts).camera.box  # the camera's target box: measure on its centre
            asyncio.run(run_emulated(opts))
            logs = sorted((work / "logs").glob("*.jsonl"),
                          key=lambda p: int("".join(c for c in p.stem if c.isdigit()) or 0))
            record = from_step_logs(logs, truth_path=work / "truth.jsonl", dt_s=float(spec.dt_s),
                                    phases={"tracking"},
                                    target_box_lwh_m=(box.length_m, box.width_m, box.height_m),
                                    info={"runner": self.name, "seed": spec.seed, "scenario": spec.motion,
                                          "speed": self.speed, "limits": self.limits,
                                          "point_target": self.point_target})
            return _head(record, int(spec.steps)) if record.steps > spec.steps else record
        finally:
            if self.keep_dir is None:
                shutil.rmtree(work, ignore_errors=True)

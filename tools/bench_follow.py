"""Follow-Me benchmark (issue 10): the figure-eight scenario flown as a new user would, scored by the judge.

Each run: ``sim-bridge run --scenario follow_bench`` (3 vehicles on the ground 20 m south of the
target, figure-eight A = 50 m, 60 s lap, 2 px noise, 10 % misses) with its GCS link pointed at a
:class:`~swarm_ctl.report.recorder.GcsRecorder`; then ``swarm-ctl mission start`` on those vehicles
(the default mission, only the ports and the log directory set, plus any ``--set`` overrides); the
run ends once a full lap after form-up is recorded (or at ``--max-s`` simulated seconds). The
recording is scored by :func:`swarm_ctl.report.judge_recording.judge_recording` and the table printed against
the Follow-Me column, per run and as the median over runs.

    .venv/bin/python tools/bench_follow.py --runs 3 --speed 2                  # gimbal camera
    .venv/bin/python tools/bench_follow.py --runs 3 --speed 2 --camera fixed   # fixed camera at −30°
    .venv/bin/python tools/bench_follow.py --runs 3 --set control.dt_s=0.05 --out runs/follow-dt05
    python tools/bench.py follow          # the same with the defaults (3 runs)

``--backend px4`` flies the same protocol on real PX4 SITL (``$PX4_SITL_DIR``;
PX4 defaults, each vehicle its own home at the scenario's start points, ``sim-bridge camera`` with the
scenario's noise and misses, the car box; ``tests.integration.px4_flight.FOLLOW_BENCH_PLAN``), judged from
PX4's own GCS telemetry. Real time only (≈ 3.5 min per run); form-up counts from all vehicles armed
(PX4 accepts arming once its estimator is ready, ≈ 10 s after boot — PX4's boot, not the controller's).

    PX4_SITL_DIR=/path/to/px4_sitl .venv/bin/python tools/bench_follow.py --backend px4 [--camera fixed]
    PX4_SITL_DIR=… .venv/bin/python tools/bench_follow.py --backend px4 --course stop_and_go --lap-s 100

``--course NAME`` flies a course of the suite (``configs/courses/``, :mod:`bench_courses`) instead of the
figure-eight, on either backend.

Interrupted (Ctrl-C, SIGTERM) or failing, it stops the emulator, the mission, PX4 and the bridge it
started (``tools/_procs.py``); with ``SWARM_CTL_BENCH_LOCK=FILE`` set it holds that lock for its run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import yaml
from _procs import tool_run

from sim_bridge.ports import consecutive_free_udp_ports
from sim_bridge.scenario import load_scenario
from swarm_ctl.report.emulated import _tail
from swarm_ctl.report.judge import CameraMount, JudgeError
from swarm_ctl.report.judge_recording import judge_recording
from swarm_ctl.report.judge_table import format_table, median_result, result_rows
from swarm_ctl.report.recorder import GcsRecorder

ROOT = Path(__file__).resolve().parent.parent


def _bin(tool: str) -> str:
    cand = Path(sys.executable).with_name(tool)
    return str(cand) if cand.exists() else tool


def apply_sets(d: dict, overrides) -> dict:
    """``d`` (a mission as a dict) with each ``DOTTED.KEY=VALUE`` of ``overrides`` set (YAML values)."""
    for item in overrides:
        dotted, _, val = item.partition("=")
        keys = dotted.split(".")
        sub = d
        for k in keys[:-1]:
            sub = sub.setdefault(k, {})
        sub[keys[-1]] = yaml.safe_load(val)
    return d


def course_path(name: str) -> Path:
    """The scenario of a course of the suite (``configs/courses/NAME.yaml``, :mod:`bench_courses`)."""
    return ROOT / "configs" / "courses" / f"{name}.yaml"


def fixed_camera_scenario(scenario: Path, pitch_deg: float, out: Path) -> Path:
    """``scenario`` without a gimbal, the camera fixed at ``pitch_deg``, written to ``out``."""
    sc = yaml.safe_load(scenario.read_text())
    sc["vehicles"].update(gimbal=False, gimbal_pitch_deg=pitch_deg)
    out.write_text(yaml.safe_dump(sc, sort_keys=False))
    return out


def detector_noise_set(scenario: Path) -> list[str]:
    """The mission override telling the estimator the scenario's detection noise, as a user configures
    their detector's (none for a noise-free scenario)."""
    noise = load_scenario(scenario).camera.pixel_noise_px
    return [f"estimator.pixel_noise_px={noise}"] if noise > 0 else []


def run_once(
    work: Path,
    seed: int,
    speed: float,
    max_s: float,
    lap_s: float,
    overrides: list[str],
    scenario: str,
    mount: CameraMount,
    n: int = 3,
) -> dict:
    work.mkdir(parents=True, exist_ok=True)
    base = consecutive_free_udp_ports(n)
    bus = consecutive_free_udp_ports(1)
    mission = {
        "vehicles": [{"url": f"udpin://127.0.0.1:{base + i}", "system_id": i + 1} for i in range(n)],
        "end_action": "hold",
        "bus": {"port": bus, "interface": "127.0.0.1"},
        "log_dir": str(work / "logs"),
        "runtime_dir": str(work / "rt"),
    }
    apply_sets(mission, overrides)
    (work / "mission.yaml").write_text(json.dumps(mission, indent=1) + "\n")
    rec_path = work / "recording.jsonl"
    rec = GcsRecorder(rec_path, time_scale=speed)
    rec.start()
    sim_cmd = [
        _bin("sim-bridge"),
        "run",
        "--scenario",
        scenario,
        "--seed",
        str(seed),
        "--speed",
        str(speed),
        "--base-port",
        str(base),
        "--gcs-port",
        str(rec.port),
        "--local-port-base",
        "0",
        "--gcs-local-port-base",
        "0",
        "--no-status",
        "--duration",
        str(max_s + 120.0),
    ]
    mission_cmd = [
        _bin("swarm-ctl"),
        "mission",
        "start",
        "--config",
        str(work / "mission.yaml"),
        "--name",
        f"bench-follow-{os.getpid()}-{seed}",
        "--runtime-dir",
        str(work / "rt"),
    ]
    t_wall = time.monotonic()
    with (work / "sim.log").open("w") as so, (work / "mission.log").open("w") as mo, tool_run() as procs:
        procs.own(rec, rec.stop)  # stopped last: after the mission, then the emulator
        sim = procs.popen(sim_cmd, stdout=so, stderr=subprocess.STDOUT)
        ids = list(range(1, n + 1)) + [200]
        if not rec.wait_for(lambda c: all(c.get((s, "GLOBAL_POSITION_INT"), 0) > 2 for s in ids), 30.0):
            raise RuntimeError(f"no telemetry from the emulator\n{_tail(work / 'sim.log')}")
        rec.mark("mission_command")
        agents = procs.popen(mission_cmd, stdout=mo, stderr=subprocess.STDOUT)
        # mission start = the mission process is up (its control socket exists): Python's start-up
        # (imports) took up to 22 s on this shared machine, which is not the controller's time
        deadline = time.monotonic() + 90.0
        while not list((work / "rt").glob("*.sock")):
            if agents.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the mission did not start\n{_tail(work / 'mission.log')}")
            time.sleep(0.05)
        rec.mark("mission_start")
        t_end = None
        while True:
            time.sleep(2.0)
            sim_t = rec.now_s() * speed
            if sim.poll() is not None or agents.poll() is not None:
                raise RuntimeError(
                    f"{'emulator' if sim.poll() is not None else 'mission'} exited\n"
                    f"{_tail(work / 'sim.log')}\n{_tail(work / 'mission.log')}"
                )
            if t_end is None and sim_t > 20.0:
                try:
                    r = judge_recording(rec_path, mount=mount, lap_s=lap_s)
                    if r.formup_s is not None:
                        t_end = r.formup_s + lap_s + 2.0
                except JudgeError:
                    pass
            if sim_t >= max_s or (t_end is not None and sim_t >= t_end + 2.0):
                break
    res = judge_recording(rec_path, mount=mount, lap_s=lap_s)
    res.info["wall_s"] = round(time.monotonic() - t_wall, 1)
    res.info["seed"] = seed
    return res


def run_once_px4(work: Path, mount: CameraMount, lap_s: float, overrides: list[str] = (),
                 course: Path | None = None):
    """One run of the protocol on real PX4 SITL (see the module doc), judged like the emulator's."""
    import dataclasses

    sys.path.insert(0, str(ROOT))
    from tests.integration.px4_flight import FOLLOW_BENCH_PLAN, Px4Flight

    work.mkdir(parents=True, exist_ok=True)
    sets = tuple((k, yaml.safe_load(v)) for k, _, v in (item.partition("=") for item in overrides))
    f = Px4Flight(dataclasses.replace(FOLLOW_BENCH_PLAN, mount=mount.kind, mission_set=sets, course=course),
                  work)
    t_wall = time.monotonic()
    with tool_run() as procs:
        procs.own(f)  # PX4, the bridge, the mission: also when interrupted while closing below
        try:
            f.start().fly()
        except AssertionError as exc:
            raise RuntimeError(str(exc)[:2000]) from None
        finally:
            f.close()
            f.dump()
    res = judge_recording(f.recording, mount=mount, lap_s=lap_s)
    stop_s = f.events["stop_t_s"] - f.events["mission_start_t_s"]
    if res.formup_s is None or res.lap_end_s > stop_s:
        raise RuntimeError(f"no full lap after the form-up before mission stop (form-up {res.formup_s} s, "
                           f"stop at {stop_s:.0f} s)")
    res.info["wall_s"] = round(time.monotonic() - t_wall, 1)
    res.info["starved"] = f.starved()
    res.info["health"] = f.health()
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--backend", choices=("emulator", "px4"), default="emulator",
                   help="emulator: sim-bridge run (default); px4: real PX4 SITL (real time)")
    p.add_argument("--seed", type=int, default=10, help="first scenario seed (run k uses seed + k)")
    p.add_argument("--speed", type=float, default=2.0, help="emulator speed (the agents follow vehicle time)")
    p.add_argument("--max-s", type=float, default=160.0, help="simulated seconds at most per run")
    p.add_argument("--lap-s", type=float, default=60.0)
    p.add_argument("--scenario", default=str(ROOT / "configs" / "follow_bench.yaml"))
    p.add_argument("--course", default=None,
                   help="fly a course of the suite (configs/courses/NAME.yaml, tools/bench_courses.py) "
                        "instead: its target and detection errors, the mission told the detector's noise")
    p.add_argument("--camera", choices=("gimbal", "fixed"), default="gimbal",
                   help="gimbal: the scenario's gimbal, judged on its reported attitude; fixed: the scenario "
                        "without a gimbal (vehicles.gimbal false, camera levelled at --pitch-deg), judged so")
    p.add_argument("--pitch-deg", type=float, default=-30.0)
    p.add_argument(
        "--set", action="append", default=[], help="mission override KEY=VALUE (dotted, YAML value)"
    )
    p.add_argument("--out", type=Path, default=None, help="keep each run here (default: runs/follow-<stamp>)")
    args = p.parse_args(argv if argv is not None else (sys.argv[1:] if __name__ == "__main__" else []))
    # absolute: PX4 SITL runs from its own working directory inside it
    out = (args.out or ROOT / "runs" / time.strftime("follow-%Y%m%dT%H%M%S", time.gmtime())).resolve()
    mount = CameraMount(args.camera, args.pitch_deg)
    out.mkdir(parents=True, exist_ok=True)
    if args.course is not None:
        course = course_path(args.course)
        args.scenario = str(course)
        args.set = [*detector_noise_set(course), *args.set]
    if args.camera == "fixed":  # the same scenario without a gimbal: a camera fixed at --pitch-deg
        args.scenario = str(fixed_camera_scenario(Path(args.scenario), args.pitch_deg,
                                                  out / "scenario_fixed.yaml"))
    with tool_run(bench=True):  # $SWARM_CTL_BENCH_LOCK over all the runs
        return _runs(args, out, mount)


def _runs(args: argparse.Namespace, out: Path, mount: CameraMount) -> int:
    """Up to ``--runs`` valid runs (see main), their table and median, written to ``out``."""
    results, starved = [], []
    k = 0
    # a run whose agents lost telemetry (the shared machine starved the emulator) measures the machine,
    # not the controller: it is reported, left out of the median, and replaced (at most --runs extra)
    while len(results) < args.runs and k < 2 * args.runs:
        try:
            if args.backend == "px4":
                r = run_once_px4(out / f"run{k}", mount, args.lap_s, args.set,
                                 None if args.course is None else course_path(args.course))
            else:
                r = run_once(out / f"run{k}", args.seed + k, args.speed, args.max_s, args.lap_s, args.set,
                             args.scenario, mount)
        except (RuntimeError, JudgeError) as exc:
            print(f"run {k}: failed: {exc}", flush=True)
            k += 1
            continue
        if args.backend == "px4":  # PX4 itself late (its HEARTBEAT gaps): the machine, not the controller
            lost = int(bool(r.info["starved"]))
        else:
            lost = (out / f"run{k}" / "mission.log").read_text(errors="replace").count("vehicle link lost")
        r.info["link_lost_events"] = lost
        rows = result_rows(r)
        print(f"run {k} (seed {args.seed + k}, {r.info['wall_s']} s wall, link lost {lost}×): "
              + "; ".join(f"{row[2]}" for row in rows) + ("  [starved: not counted]" if lost else ""),
              flush=True)
        (starved if lost else results).append(r)
        k += 1
    if not results:
        return 1
    print(format_table(results))
    med = median_result(results)
    print("median of runs: " + json.dumps({k: (None if v is None else round(v, 4)) for k, v in med.items()}))
    (out / "results.json").write_text(json.dumps({"overrides": args.set, "median": med,
                                                  "runs": [r.to_dict() for r in results],
                                                  "starved_runs": [r.to_dict() for r in starved]}, indent=1))
    print(f"written to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

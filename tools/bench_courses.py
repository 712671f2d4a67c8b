"""The course suite (issue 18): the swarm on hard courses, each judged from ground truth, median of seeds.

Each course is an emulator scenario in ``configs/courses/`` (3 vehicles on the ground 20 m south of
the target, 3 px noise, 15 % misses): ``figure_eight`` (the Follow-Me figure-eight), ``wandering``
(OU velocity walk), ``stop_and_go`` (3 m/s² braking), ``street_grid`` (90° corners at speed),
``double_back`` (hairpins), ``occlusions`` (every camera blind, single cameras blind) and ``sprint``
(faster than the vehicles' 12 m/s). A run is :func:`bench_follow.run_once` — ``sim-bridge run`` +
``swarm-ctl mission start`` as a user would, the GCS link recorded — judged over ``--window-s``
from the form-up (:func:`swarm_ctl.report.judge.judge_track`).

The table per course (median over the runs): centring median / p95 / worst-UAV p95, slant-range
error median / p95, coverage (fraction of the window at ≥ 99 % of N × 80°, and its minimum), time in
formation, the closest pair, and the physical bound: the target's peak speed and acceleration, and
where they exceed PX4's limits (12 m/s, 5 m/s²) the slot error p95 of an ideal point mass under
those limits (:mod:`swarm_ctl.report.bound`). ``pass`` applies the issue's bar: centring p95
≤ 0.025 and worst-UAV p95 ≤ 0.05, range p95 ≤ 3 m (≤ 1.5 × the bound where the target exceeds the
limits), coverage held (≥ 95 % of the window), no pair closer than ``swarm.min_separation_m``.
Each run's line also gives its late ticks (:func:`late_tick_fraction`): a run whose agents stalled
(a loaded machine, a VM's host stealing CPU) on more than 1 % of their control ticks is flagged, as
it measures the machine rather than the law.

    .venv/bin/python tools/bench_courses.py                          # every course, 3 seeds, speed 2
    .venv/bin/python tools/bench_courses.py --course wandering --runs 1
    .venv/bin/python tools/bench_courses.py --set control.lambda_gain=1.5 --out runs/courses-l15
    python tools/bench.py courses                                    # the same via make bench

The mission is the default mission with ``estimator.pixel_noise_px`` set to the scenario's noise (a
user configures the detector's noise) and any ``--set``. ``--camera fixed`` flies every course
without a gimbal (camera fixed at −30°). Real time: about 1.5 min per run at ``--speed 2`` on a
2-core machine.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from _procs import tool_run
from bench_follow import course_path, detector_noise_set, fixed_camera_scenario, run_once

from sim_bridge.scenario import load_scenario
from sim_bridge.world.target import target_from_config
from swarm_ctl.agent.steplog import read_steps
from swarm_ctl.report.bound import exceeds_limits, slot_follower_error_m
from swarm_ctl.report.judge import CameraMount, JudgeError
from swarm_ctl.report.judge_table import median_result

ROOT = Path(__file__).resolve().parent.parent
COURSES = ("figure_eight", "wandering", "stop_and_go", "street_grid", "double_back", "occlusions", "sprint")
#: the issue's bar
CENTRING_P95, CENTRING_WORST_P95, RANGE_P95_M, BOUND_FACTOR, COVERAGE_HELD = 0.025, 0.05, 3.0, 1.5, 0.95
MIN_SEPARATION_M = 15.0  # swarm.min_separation_m's default
#: a run whose agents were late on more than this fraction of their ticks is flagged
LATE_TICKS_WARN = 0.01


def course_bound(scenario_path: Path, seed: int, duration_s: float, step_s: float = 0.02,
                 skip_s: float = 10.0) -> dict:
    """The course's target path from its scenario (the emulator's own target model, seed's generator)
    and its physical bound (:mod:`swarm_ctl.report.bound`) over ``duration_s`` of motion, leaving out
    the first ``skip_s`` (a start at full speed, e.g. the figure-eight's, is before any form-up)."""
    sc = load_scenario(scenario_path).model_copy(update={"seed": seed})
    target = target_from_config(sc.target, sc.rng("target"))
    target.start(0.0)
    t = np.arange(0.0, duration_s, step_s)
    p = np.array([target.update(float(tk)).pos_ned_m for tk in t])
    t, p = t[t >= skip_s], p[t >= skip_s]
    over, vmax, amax = exceeds_limits(t, p)
    err = slot_follower_error_m(t, p)
    return {"peak_speed_m_s": vmax, "peak_accel_m_s2": amax, "exceeds_limits": over,
            "bound_p95_m": float(np.percentile(err, 95)) if over else 0.0}


def verdict(med: dict, bound: dict) -> tuple[bool, list[str]]:
    """The issue's bar on a course's medians: (passed, what failed)."""
    why = []
    if med["centring_p95"] > CENTRING_P95:
        why.append(f"centring p95 {med['centring_p95']:.3f} > {CENTRING_P95}")
    if med["centring_worst_p95"] > CENTRING_WORST_P95:
        why.append(f"worst-UAV p95 {med['centring_worst_p95']:.3f} > {CENTRING_WORST_P95}")
    limit = BOUND_FACTOR * bound["bound_p95_m"] if bound["exceeds_limits"] else RANGE_P95_M
    limit = max(limit, RANGE_P95_M)
    if med["range_err_p95_m"] > limit:
        why.append(f"range p95 {med['range_err_p95_m']:.1f} m > {limit:.1f} m")
    if med["coverage_fraction"] < COVERAGE_HELD:
        why.append(f"coverage held {med['coverage_fraction']:.2f} < {COVERAGE_HELD}")
    if med["min_separation_m"] < MIN_SEPARATION_M:
        why.append(f"closest pair {med['min_separation_m']:.1f} m < {MIN_SEPARATION_M}")
    return not why, why


def late_tick_fraction(log_dir: Path, period_s: float = 0.1, late_factor: float = 1.5) -> float:
    """The worst vehicle's fraction of tracking ticks that came more than ``late_factor`` control
    periods after the previous one (vehicle time, from the agents' step logs): an agent that stalls
    (a busy machine, a host stealing CPU) flies a slower loop, and its run measures that, not the law.
    0 when no step log has tracking ticks."""
    worst = 0.0
    for path in sorted(log_dir.glob("*.jsonl")):
        t = [row["t_s"] for row in read_steps(path) if row.get("mode") == "track"]
        if len(t) > 1:
            worst = max(worst, float(np.mean(np.diff(t) > late_factor * period_s)))
    return worst


def _f(x, fmt: str) -> str:
    return "—" if x is None else format(x, fmt)


def format_suite(rows: list[dict]) -> str:
    """One markdown table, one row per course (medians over its runs)."""
    head = ("| course | runs | centring med / p95 (worst UAV p95) | range med / p95 | coverage held (min) "
            "| in formation | closest pair | target peak v / a | bound p95 | pass |")
    lines = [head, "|---" * 10 + "|"]
    for r in rows:
        m, b = r["median"], r["bound"]
        lines.append(
            f"| {r['course']} | {r['runs']} | {m['centring_median']:.3f} / {m['centring_p95']:.3f} "
            f"({m['centring_worst_p95']:.3f}) | {m['range_err_median_m']:.1f} / {m['range_err_p95_m']:.1f} m "
            f"| {m['coverage_fraction']:.2f} ({m['coverage_min_deg']:.0f}°) | {m['formed_fraction']:.2f} "
            f"| {m['min_separation_m']:.0f} m "
            f"| {b['peak_speed_m_s']:.1f} m/s / {b['peak_accel_m_s2']:.1f} m/s² "
            f"| {_f(b['bound_p95_m'] if b['exceeds_limits'] else None, '.1f')} "
            f"| {'yes' if r['passed'] else 'no: ' + '; '.join(r['why'])} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--course", action="append", choices=COURSES, help="a course (repeatable; default: all)")
    p.add_argument("--runs", type=int, default=3, help="seeds per course (the median is reported)")
    p.add_argument("--seed", type=int, default=10, help="first seed (run k uses seed + k)")
    p.add_argument("--speed", type=float, default=2.0, help="emulator speed (the agents follow vehicle time)")
    p.add_argument("--window-s", type=float, default=100.0, help="judged window after the form-up (s)")
    p.add_argument("--max-s", type=float, default=170.0, help="simulated seconds at most per run")
    p.add_argument("--camera", choices=("gimbal", "fixed"), default="gimbal")
    p.add_argument("--pitch-deg", type=float, default=-30.0)
    p.add_argument("--set", action="append", default=[], help="mission override KEY=VALUE (dotted, YAML)")
    p.add_argument("--out", type=Path, default=None, help="default: runs/courses-<stamp>")
    args = p.parse_args(argv if argv is not None else (sys.argv[1:] if __name__ == "__main__" else []))
    out = (args.out or ROOT / "runs" / time.strftime("courses-%Y%m%dT%H%M%S", time.gmtime())).resolve()
    out.mkdir(parents=True, exist_ok=True)
    with tool_run(bench=True):
        return _suite(args, out)


def _scenario_for(args: argparse.Namespace, course: str, out: Path) -> Path:
    path = course_path(course)
    if args.camera != "fixed":
        return path
    return fixed_camera_scenario(path, args.pitch_deg, out / f"{course}_fixed.yaml")


def _suite(args: argparse.Namespace, out: Path) -> int:
    mount = CameraMount(args.camera, args.pitch_deg)
    rows = []
    for course in args.course or COURSES:
        scenario = _scenario_for(args, course, out)
        sets = [*detector_noise_set(scenario), *args.set]
        results = []
        for k in range(args.runs):
            seed = args.seed + k
            work = out / course / f"run{k}"
            try:
                r = run_once(work, seed, args.speed, args.max_s, args.window_s, sets, str(scenario),
                             mount)
            except (RuntimeError, JudgeError) as exc:
                print(f"{course} run {k}: failed: {exc}", flush=True)
                continue
            lost = (work / "mission.log").read_text(errors="replace").count("vehicle link lost")
            r.info["link_lost_events"] = lost
            late = r.info["late_tick_fraction"] = late_tick_fraction(work / "logs")
            print(f"{course} run {k} (seed {seed}, {r.info['wall_s']} s wall): centring "
                  f"{r.centring_median:.3f}/{r.centring_p95:.3f} ({r.centring_worst_p95:.3f}), range "
                  f"{r.range_err_median_m:.1f}/{r.range_err_p95_m:.1f} m, "
                  f"in formation {r.formed_fraction:.2f}, "
                  f"form-up {'—' if r.formup_s is None else f'{r.formup_s:.1f} s'}, "
                  f"closest {r.min_separation_m:.0f} m, link lost {lost}×, late ticks {100 * late:.1f} %"
                  + (" — the agents stalled: this run measures the machine, not the law"
                     if late > LATE_TICKS_WARN else ""), flush=True)
            results.append(r)
        if not results:
            rows.append({"course": course, "runs": 0})
            continue
        med = median_result(results)
        bound = course_bound(scenario, args.seed, args.max_s)
        passed, why = verdict(med, bound)
        rows.append({"course": course, "runs": len(results), "median": med, "bound": bound, "passed": passed,
                     "why": why, "results": [r.to_dict() for r in results]})
    done = [r for r in rows if r["runs"]]
    print(f"\ncourse suite, {args.camera} camera, median of {args.runs} seeds, window {args.window_s:.0f} s "
          f"after form-up, overrides {args.set or 'none'}:")
    print(format_suite(done))
    for r in rows:
        if not r["runs"]:
            print(f"{r['course']}: no valid run")
    (out / "results.json").write_text(json.dumps({"overrides": args.set, "camera": args.camera,
                                                  "courses": rows}, indent=1, default=float))
    print(f"written to {out}")
    return 0 if len(done) == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())

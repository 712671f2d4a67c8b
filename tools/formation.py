"""Measure issue 5's formation targets in the pure simulation (docs/FORMATION.md).

    .venv/bin/python tools/formation.py --case still --seeds 10            # targets 1 and 2
    .venv/bin/python tools/formation.py --case figure8 --seeds 10          # the same, target ≤ 8 m/s
    .venv/bin/python tools/formation.py --case robust --seeds 5 -n 3,5,6,10  # target 3
    .venv/bin/python tools/formation.py --case still --swarm paper         # the paper's formation

Per N: coverage time (first t from which effective ≥ 99 % of min(360°, 80° N) holds; mean / worst
over seeds, "never" counts if any seed misses), effective view at 30 s (worst seed), evenness at the
end, slowest UAV's centring time (max(e_x, e_y) < 0.05 and e_a < 1e-3, held), median e_a, closest
pair.  Random starts: annulus 50–400 m about the target, 50 m up, pairs ≥ 30 m apart, level gimbal,
headings redrawn until the target is outside every camera's view.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from sim_bridge.world.target import FigureEightMotion
from swarm_ctl.config import CoreConfig, SwarmConfig
from swarm_ctl.sim import (
    PAPER_SWARM,
    formation_metrics,
    paper_core_config,
    paper_target_velocity,
    random_start_scenario,
    simulate,
)


def _ints(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b) + 1) if b else [int(a)])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", choices=("still", "figure8", "robust", "paper_motion"), default="still")
    ap.add_argument("--swarm", choices=("default", "paper"), default="default",
                    help="default: SwarmConfig() (bearing spread); paper: k = 10, d_U = 200 m only")
    ap.add_argument("--limits", choices=("px4", "paper"), default="px4",
                    help="px4: CoreConfig() limits (12 m/s, 5 m/s²); paper: paper_core_config()'s")
    ap.add_argument("-n", default="3-10", help="UAV counts, e.g. 3-10 or 3,5,6")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--duration", type=float, default=40.0, help="simulated seconds per run")
    ap.add_argument("--max-radius", type=float, default=400.0, help="outer radius of the start annulus (m)")
    args = ap.parse_args(argv)

    swarm = SwarmConfig() if args.swarm == "default" else PAPER_SWARM
    base = CoreConfig() if args.limits == "px4" else paper_core_config()
    cfg = base.model_copy(update={"swarm": swarm})
    steps = int(round(args.duration / cfg.control.dt_s))
    k30 = min(int(round(30.0 / cfg.control.dt_s)), steps - 1)
    print(f"case={args.case} swarm={args.swarm} limits={args.limits} seeds={args.seeds} "
          f"duration={args.duration:g}s start annulus 50-{args.max_radius:g} m")
    print("| N | coverage time s (mean / worst) | effective ° at 30 s (worst) | evenness end (worst) "
          "| centred s (worst UAV, worst seed) | median e_a (worst seed) | closest pair m |")
    print("|---|---|---|---|---|---|---|")
    t0 = time.perf_counter()
    for n in _ints(args.n):
        cov, eff30, even, acq, med, sep = [], [], [], [], [], []
        for seed in range(args.seeds):
            rng = np.random.default_rng(seed if args.case != "robust" else 100 + seed)
            kw: dict = {}
            sim_kw: dict = {}
            if args.case in ("figure8", "robust"):
                kw["target_motion"] = FigureEightMotion(half_length_m=60.0, speed_m_s=8.0)
            if args.case == "paper_motion":
                kw["target_velocity"] = paper_target_velocity
            if args.case == "robust":
                sim_kw = {"estimator": "ukf", "pixel_noise_px": 2.0, "dropout_prob": 0.2, "rng": rng}
            sc = random_start_scenario(n, rng, cfg, steps=steps, max_radius_m=args.max_radius, **kw)
            fm = formation_metrics(simulate(cfg, sc, **sim_kw))
            cov.append(math.inf if fm.coverage_time_s is None else fm.coverage_time_s)
            eff30.append(float(fm.effective_view_deg[k30]))
            even.append(float(fm.evenness[-1]))
            acq.append(math.inf if fm.acquisition_time_s is None else fm.acquisition_time_s)
            med.append(fm.median_e_a)
            sep.append(fm.min_separation_m)
        finite = [c for c in cov if math.isfinite(c)]
        miss = len(cov) - len(finite)
        mean = f"{np.mean(finite):.1f}" if finite else "—"
        worst = "never" if miss else f"{max(cov):.1f}"
        if miss:
            worst += f" ({miss}/{len(cov)} seeds)"
        print(f"| {n} | {mean} / {worst} | {min(eff30):.1f} | {min(even):.3f} | {max(acq):.1f} "
              f"| {max(med):.1e} | {min(sep):.1f} |", flush=True)
    print(f"wall {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The sweep's command line, shared by ``tools/sweep.py`` and the ``swarm-ctl sweep`` subcommand:
:func:`add_arguments` to an :mod:`argparse` parser, :func:`run_from_args` to build the grid, run it
(:func:`~swarm_ctl.report.sweep.run_sweep`) and write the outputs
(:func:`~swarm_ctl.report.sweep_table.write_sweep`)."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from swarm_ctl.report.sweep import BACKENDS, Runner, SimRunner, grid, run_sweep
from swarm_ctl.report.sweep_table import SweepPaths, aggregate, write_sweep

log = logging.getLogger(__name__)

def parse_int_list(text: str) -> list[int]:
    """``"1-10"`` -> 1..10, ``"1,3,5"`` -> [1, 3, 5], mixed ``"1-3,6"`` allowed."""
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        if "-" in part:
            a, b = part.split("-", 1)
            out += list(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    if not out:
        raise ValueError(f"empty integer list {text!r}")
    return out


def _value(text: str) -> Any:
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def parse_options(items: Iterable[str]) -> dict[str, Any]:
    """``["mode=paper", "dropout_prob=0.2"]`` -> ``{"mode": "paper", "dropout_prob": 0.2}``."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, val = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"runner option must be KEY=VALUE, got {item!r}")
        out[key.strip()] = _value(val.strip())
    return out


def load_runner(name: str, options: Mapping[str, Any] | None = None) -> Runner:
    """``"sim"`` -> :class:`SimRunner`; ``"emulated"`` -> :class:`swarm_ctl.report.emulated.DemoRunner`;
    ``"emulated-cli"`` -> :class:`swarm_ctl.report.emulated.EmulatedRunner`; ``"package.module:Class"``
    -> that class; each instantiated with ``**options``."""
    if name == "sim":
        return SimRunner(**dict(options or {}))
    if name == "emulated":  # the demo's in-process stack, full ground truth
        from swarm_ctl.report.emulated import DemoRunner

        return DemoRunner(**dict(options or {}))
    if name == "emulated-cli":  # sim-bridge + swarm-ctl mission as processes, target-only truth
        from swarm_ctl.report.emulated import EmulatedRunner

        return EmulatedRunner(**dict(options or {}))
    if ":" not in name:
        raise ValueError(f"runner must be 'sim' or 'package.module:Class', got {name!r}")
    import importlib

    mod, _, attr = name.partition(":")
    cls = getattr(importlib.import_module(mod), attr)
    return cls(**dict(options or {}))


def add_arguments(parser) -> None:
    """Add the sweep options to an :class:`argparse.ArgumentParser`."""
    parser.add_argument("--vehicles", "-n", default="1-10", help="N values, e.g. 1-10 or 3,6 (default 1-10)")
    parser.add_argument("--seeds", type=int, default=3, help="seeds 0..S-1 per N (default 3)")
    parser.add_argument("--motions", default="paper", help="comma-separated target motions (default paper)")
    parser.add_argument("--start", default="random", choices=("random", "paper", "ring", "scenario"),
                        help="initial placement (sim: random | paper (N <= 3) | ring (the emulator's "
                             "generated layout); emulated: scenario)")
    parser.add_argument("--steps", type=int, default=200, help="steps per run (default 200, as the paper)")
    parser.add_argument("--dt", type=float, default=0.1, help="step Δt in s (default 0.1)")
    parser.add_argument("--runner", default="sim",
                        help="'sim' (pure simulation), 'emulated' (emulator + agents over MAVLink in one "
                             "process, full truth; motions = sim-bridge scenarios; use --workers 1), "
                             "'emulated-cli' (the same as two CLI processes) or package.module:Class")
    parser.add_argument("--opt", action="append", default=[], metavar="KEY=VALUE",
                        help="runner option, repeatable (sim: mode=paper|nullspace, limits=paper|px4, "
                             "estimator=truth|ukf, spread=true|false, pixel_noise_px=2, dropout_prob=0.2, "
                             "velocity_lag_s=0.3; "
                             "emulated: speed=1, limits=paper|px4, point_target=true, keep_dir=DIR, "
                             "plots=true; emulated-cli: speed=1, timeout_s=180, keep_dir=DIR)")
    parser.add_argument("--save-runs", action="store_true",
                        help="also write every run's metrics.csv, summary.json and plots under OUT/runs/")
    parser.add_argument("--backend", default="process", choices=BACKENDS)
    parser.add_argument("--workers", type=int, default=None,
                        help="process-pool size (default: os.cpu_count())")
    parser.add_argument("--address", default=None, help="Ray / Dask scheduler address for those backends")
    parser.add_argument("--out", default=None, help="output directory (default runs/sweep-<UTC stamp>)")
    parser.add_argument("--no-plots", action="store_true")


def run_from_args(args, now: Callable[[], Any] | None = None) -> tuple[SweepPaths, list[dict[str, Any]]]:
    """Build the grid from parsed ``args``, run it and write the outputs; returns paths and the table."""
    from datetime import UTC, datetime

    from swarm_ctl.report.results_dir import utc_stamp

    specs = grid(parse_int_list(args.vehicles), range(args.seeds),
                 [m.strip() for m in args.motions.split(",") if m.strip()], args.start, args.steps, args.dt)
    runner = load_runner(args.runner, parse_options(args.opt))
    t0 = time.perf_counter()
    stamp = utc_stamp((now or (lambda: datetime.now(UTC)))())
    out = Path(args.out) if args.out else Path("runs") / f"sweep-{stamp}"
    rows = run_sweep(runner, specs, backend=args.backend, max_workers=args.workers, address=args.address,
                     progress=lambda d, t, r: log.info("%d/%d N=%s seed=%s %s", d, t, r["n_vehicles"],
                                                       r["seed"], r.get("error") or "ok"),
                     save_dir=(out / "runs").resolve() if args.save_runs else None)
    log.info("%d runs in %.1f s", len(rows), time.perf_counter() - t0)
    paths = write_sweep(rows, out, plots=not args.no_plots, specs=specs, runner=runner)
    return paths, aggregate(rows)

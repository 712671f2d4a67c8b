"""``swarm-ctl demo``'s command-line layer: arguments, the live display and the printed summary.

The demo itself (emulator + agents, the pure fallback, the results directory) is
:mod:`swarm_ctl.demo`; this module only turns arguments into :class:`~swarm_ctl.demo.DemoOptions`
and results into terminal output.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import sys
from pathlib import Path
from typing import Any

from swarm_ctl.demo import (
    PAPER_TRACKING_S,
    DemoOptions,
    DemoResult,
    Progress,
    progress_line,
    run_emulated,
    run_pure,
)
from swarm_ctl.errors import ConfigError, SwarmCtlError

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def add_demo_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The ``demo`` subcommand's options (``swarm_ctl.cli`` adds them to its ``demo`` parser)."""
    p.add_argument("--vehicles", type=int, default=None, metavar="N",
                   help="number of UAVs (default: the scenario's; the paper has 3); "
                        "another count uses the scenario's ring layout")
    p.add_argument("--scenario", default=None,
                   help="scenario name in configs/ or a YAML path (default: paper)")
    p.add_argument("--speed", type=_positive, default=1.0,
                   help="simulated seconds per wall second (default 1 = real time; the agents follow "
                        "the vehicles' clock, so e.g. 4 runs 4x faster)")
    p.add_argument("--duration", type=_positive, default=PAPER_TRACKING_S, metavar="S",
                   help="simulated seconds of tracking after OFFBOARD (default 20 = the paper's "
                        "200 iterations of 0.1 s)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="results directory (default: runs/<UTC stamp>/)")
    p.add_argument("--pure", action="store_true",
                   help="pure closed-loop simulation (no emulator, no MAVLink) of the same scenario")
    p.add_argument("--limits", choices=("paper", "px4"), default="paper",
                   help="'paper': widest emulated PX4 limits (20 m/s, 15 m/s2) for the paper's "
                        "accelerating target; 'px4': PX4 defaults (default: %(default)s)")
    p.add_argument("--end-action", choices=("hold", "land"), default="hold",
                   help="what the vehicles do at the end (default: %(default)s)")
    p.add_argument("--default-ports", action="store_true",
                   help="PX4 SITL's port layout (14540+i) instead of free ports")
    p.add_argument("--seed", type=int, default=None, help="override the scenario seed")
    p.add_argument("--point-target", action="store_true",
                   help="a point target (the paper's) instead of the scenario's box: the camera then "
                        "reports the target point itself, which is what e_x, e_y, e_a are measured on")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument("--no-live", action="store_true", help="plain progress lines even on a TTY")
    return p


def options_from_args(args: argparse.Namespace) -> DemoOptions:
    out = getattr(args, "out", None)
    return DemoOptions(
        vehicles=getattr(args, "vehicles", None), scenario=getattr(args, "scenario", None),
        speed=getattr(args, "speed", 1.0), run_dir=Path(out) if out else None,
        duration_s=getattr(args, "duration", PAPER_TRACKING_S), pure=getattr(args, "pure", False),
        limits=getattr(args, "limits", "paper"), end_action=getattr(args, "end_action", "hold"),
        default_ports=getattr(args, "default_ports", False), plots=not getattr(args, "no_plots", False),
        live=False if getattr(args, "no_live", False) else None, seed=getattr(args, "seed", None),
        point_target=getattr(args, "point_target", False))


def run_demo(args: argparse.Namespace) -> int:
    """``swarm-ctl demo``: run, write the results, print where they are and the summary; exit code."""
    if not getattr(args, "verbose", False):  # the live display is the output; library chatter only if -v
        logging.getLogger().setLevel(logging.WARNING)
    try:
        opts = options_from_args(args)
        if opts.pure:
            result = run_pure(opts)
        else:
            result = asyncio.run(run_emulated(opts, progress=_progress_printer(opts)))
    except SwarmCtlError as exc:
        print(f"swarm-ctl demo: {exc}", file=sys.stderr)
        return EXIT_USAGE if isinstance(exc, ConfigError) else EXIT_FAIL
    except KeyboardInterrupt:
        print("swarm-ctl demo: interrupted", file=sys.stderr)
        return 130
    _print_result(result, opts)
    return EXIT_OK


def _print_result(result: DemoResult, opts: DemoOptions) -> None:
    from swarm_ctl.report.terminal import demo_summary_table, demo_summary_text

    if _use_rich(opts):
        from rich.console import Console

        Console().print(demo_summary_table(result.summary))
        print(f"results: {result.run_dir}")
        print("  " + ", ".join([result.paths.metrics_csv.name, result.paths.summary_json.name]
                               + [p.name for p in result.paths.plots.values()]))
    else:
        print(demo_summary_text(result.summary, result.paths))
    f = result.facts
    extra = [f"wall time {result.wall_time_s:.1f} s"]
    if "sim_time_s" in f:
        extra.append(f"simulated {f['sim_time_s']:.1f} s at speed {f['speed']:g} "
                     f"(achieved {f['achieved_speed']:.2f}x)")
    print(", ".join(extra))


def _use_rich(opts: DemoOptions) -> bool:
    return sys.stdout.isatty() if opts.live is None else opts.live


# ---- scenario / configs --------------------------------------------------------------------------


def _progress_printer(opts: DemoOptions) -> Progress:
    """The CLI's live display: a rich Live table on a TTY, else one plain line per update."""
    if _use_rich(opts):
        from rich.live import Live

        from swarm_ctl.report.terminal import live_table

        state: dict[str, Any] = {"live": None}

        def show(rows, t_s, final) -> None:
            table = live_table(rows)
            table.title = f"swarm · t = {t_s:.1f} s (simulated)"
            if state["live"] is None:
                state["live"] = Live(table, refresh_per_second=4, transient=False)
                state["live"].start()
            else:
                state["live"].update(table)
            if final:
                state["live"].stop()
                state["live"] = None

        return show

    def plain(rows, t_s, final) -> None:
        print(progress_line(rows, t_s), flush=True)

    return plain

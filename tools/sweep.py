#!/usr/bin/env python3
"""Sweep N UAVs × seeds × target motions and reproduce the paper's Figs. 7–8 plus a table.

    .venv/bin/python tools/sweep.py                       # N = 1..10, 3 seeds, paper motion, pure sim
    .venv/bin/python tools/sweep.py -n 3,6 --seeds 5 --motions paper,figure8 --out runs/my-sweep
    .venv/bin/python tools/sweep.py --backend ray --address ray://head:10001   # needs swarm-ctl[cluster]
    .venv/bin/python tools/sweep.py --runner emulated --workers 1 -n 3 --seeds 1 --motions figure_eight \
        --steps 300 --save-runs                            # emulator + agents over MAVLink, real time

Writes runs.csv (one row per run), table.csv / table.md (mean ± std over seeds per N) and
errors_vs_n_*.png / coverage_vs_n_*.png into --out (default runs/sweep-<UTC stamp>). SIGTERM stops a
sweep as Ctrl-C does (the emulated runners stop their emulator and agents); a sweep through an emulated
runner (real time) holds ``$SWARM_CTL_BENCH_LOCK`` when set (``tools/_procs.py``).
"""

from __future__ import annotations

import argparse
import logging
import sys

from _procs import tool_run

from swarm_ctl.cli import run_sweep
from swarm_ctl.report.sweep_cli import add_arguments


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    with tool_run(bench=args.runner != "sim"):
        return run_sweep(args)


if __name__ == "__main__":
    sys.exit(main())

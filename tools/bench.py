"""Run every benchmark module ``tools/bench_*.py`` (each exposes ``main()``) and print its medians.

Benchmarks measure; they never fail on a number (these machines are shared and noisy).
Usage: ``python tools/bench.py [name ...]`` where a name is e.g. ``core`` for ``bench_core.py``.
With ``SWARM_CTL_BENCH_LOCK=FILE`` set, that lock is held over all of them (``tools/_procs.py``).
"""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

from _procs import tool_run

HERE = Path(__file__).resolve().parent


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> int:
    wanted = set(argv if argv is not None else sys.argv[1:])
    with tool_run(bench=True):  # one lock over every benchmark; SIGTERM stops them as Ctrl-C does
        return _run_all(wanted)


def _run_all(wanted: set[str]) -> int:
    paths = sorted(HERE.glob("bench_*.py"))
    failed = 0
    for path in paths:
        name = path.stem.removeprefix("bench_")
        if wanted and name not in wanted:
            continue
        print(f"== {path.name}", flush=True)
        t0 = time.perf_counter()
        try:
            _load(path).main()
        except Exception as exc:  # a broken benchmark is reported, the others still run
            failed += 1
            print(f"!! {path.name} failed: {type(exc).__name__}: {exc}", flush=True)
        print(f"   ({time.perf_counter() - t0:.1f} s)", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

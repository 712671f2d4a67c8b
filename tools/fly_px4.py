"""Fly the real-PX4 test mission and print what the judge says — on PX4 SITL and on the emulator.

The mission of ``tests/integration/test_px4_sitl.py`` (3 vehicles, figure-eight A = 50 m, 60 s lap,
≤ 7.4 m/s, 12 s occlusion, ``mission stop``), judged from the GCS-link recording by
``swarm_ctl.report.judge``.  ``--backend px4`` flies real PX4 SITL (each vehicle its own home) with
``sim-bridge camera``; ``--backend emulator`` flies ``sim-bridge run`` (same vehicle start points,
same target, same occlusion; ``vehicles.gimbal`` false for the fixed mount).  One JSON line per run.

Usage: ``python tools/fly_px4.py --backend px4 emulator --mount fixed gimbal [--links serial,radio,udp]
[--out DIR]``
(real time: holds ``$SWARM_CTL_BENCH_LOCK`` when set; interrupted, it stops PX4, the emulator, the bridge
and the mission it started, ``tools/_procs.py``).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _procs import Children, tool_run  # noqa: E402

from tests.integration.px4_flight import FlightPlan, Px4Flight, summary  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", nargs="+", default=["px4", "emulator"], choices=("px4", "emulator"))
    ap.add_argument("--mount", nargs="+", default=["fixed", "gimbal"], choices=("fixed", "gimbal"))
    ap.add_argument("--links", default="", help="per vehicle udp|serial|radio, comma-separated (PX4 only): "
                    "serial = PX4's mavlink on a pty at 921600, radio = at a 57600-baud radio's budget")
    ap.add_argument("--out", default=None, help="keep recordings and logs here (default: a temp dir)")
    args = ap.parse_args(argv)
    out = Path(args.out or tempfile.mkdtemp(prefix="fly-px4-"))
    with tool_run(bench=True) as procs:
        _fly_all(args, out, procs)
    print(f"recordings in {out}")
    return 0


def _fly_all(args: argparse.Namespace, out: Path, procs: Children) -> None:
    for backend in args.backend:
        for mount in args.mount:
            work = out / f"{backend}-{mount}"
            work.mkdir(parents=True, exist_ok=True)
            links = tuple(x for x in args.links.split(",") if x)
            f = procs.own(Px4Flight(FlightPlan(mount=mount, backend=backend, links=links), work))
            try:
                f.start().fly()
                f.close()
                row = summary(f)
            except Exception as exc:  # noqa: BLE001 - report and go on with the next run
                row = {"backend": backend, "mount": mount, "error": f"{type(exc).__name__}: {exc}"[:400]}
            finally:
                f.close()
                f.dump()
            print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}),
                  flush=True)


if __name__ == "__main__":
    sys.exit(main())

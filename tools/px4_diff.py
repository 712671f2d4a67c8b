"""Compare the emulator (``sim-bridge run``) with the recorded PX4 SITL reference, item by item.

    .venv/bin/python tools/px4_diff.py [--all] [--json OUT]
        [--reference sim_bridge/conformance/data/px4_reference.json]
    .venv/bin/python tools/px4_diff.py --live   # against a live PX4 SITL run instead of the file

Prints "agreement: n / N items" and every item that differs with both values (``--all``: also the
agreeing ones). Items the reference marks unstable (two PX4 runs disagreed) are not compared.
Holds ``$SWARM_CTL_BENCH_LOCK`` when set; SIGTERM stops it as Ctrl-C does, PX4 included (``tools/_procs.py``).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _procs import tool_run  # noqa: E402

from sim_bridge.conformance.groups import observe_emulator, observe_px4  # noqa: E402
from sim_bridge.conformance.reference import REFERENCE_PATH, compare, load_reference, report  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", type=Path, default=REFERENCE_PATH)
    ap.add_argument(
        "--live", action="store_true", help="observe PX4 SITL now instead of reading the reference"
    )
    ap.add_argument("--all", action="store_true", help="list agreeing items too")
    ap.add_argument("--json", type=Path, default=None, help="write the rows as JSON")
    args = ap.parse_args(argv)
    ref = load_reference(args.reference)
    unstable = set(ref.get("unstable", ()))
    with tool_run(bench=True):  # observe_px4 stops its PX4 on the way out (a `with Px4Sitl()`)
        px4 = asyncio.run(observe_px4(ref["groups"])) if args.live else ref["observations"]
        emu = asyncio.run(observe_emulator(ref["groups"]))
    rows = compare(px4, emu, unstable)
    print(report(rows))
    if args.all:
        for r in rows:
            if r["agree"]:
                print(f"same {r['item']}: {json.dumps(r['px4'])}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

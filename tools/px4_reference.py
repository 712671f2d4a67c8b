"""Record real PX4 SITL's behaviour as the emulator's reference:
``sim_bridge/conformance/data/px4_reference.json``.

Runs every probe group of :mod:`sim_bridge.conformance` on freshly booted PX4 SITL instances
(``sim_bridge.px4_sitl``, 3 at a time), twice; items the two runs disagree on are stored as
``unstable`` (left out of comparisons). ``--params`` also rewrites
``sim_bridge/autopilot/data/px4_params.json`` (PX4's listed parameters with types and defaults).
About 5 minutes on a 2-core machine.

    .venv/bin/python tools/px4_reference.py [--runs 2] [--params]
        [--out sim_bridge/conformance/data/px4_reference.json]

Holds ``$SWARM_CTL_BENCH_LOCK`` when set; interrupted (SIGTERM as Ctrl-C), it stops PX4 (``tools/_procs.py``).
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _procs import Children, tool_run  # noqa: E402

from sim_bridge.conformance.groups import GROUPS, dump_params, observe_px4  # noqa: E402
from sim_bridge.conformance.reference import REFERENCE_PATH  # noqa: E402
from sim_bridge.conformance.session import Target  # noqa: E402
from sim_bridge.px4_sitl import Px4Sitl, find_px4_sitl_dir, px4_sitl_missing_reason  # noqa: E402


async def _params(procs: Children) -> list:
    with procs.own(Px4Sitl()) as sitl:
        p = (await asyncio.to_thread(sitl.start, 1))[0]
        return await dump_params(Target(("127.0.0.1", p.api_local), None, p.system_id))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--groups", default=",".join(GROUPS))
    ap.add_argument("--params", action="store_true",
                    help="also rewrite sim_bridge/autopilot/data/px4_params.json")
    ap.add_argument("--out", type=Path, default=REFERENCE_PATH)
    args = ap.parse_args(argv)
    reason = px4_sitl_missing_reason()
    if reason:
        print(f"px4_reference: {reason}", file=sys.stderr)
        return 2
    with tool_run(bench=True) as procs:
        return _record(args, procs)


def _record(args: argparse.Namespace, procs: Children) -> int:
    groups = args.groups.split(",")
    runs = [asyncio.run(observe_px4(groups)) for _ in range(args.runs)]
    obs = runs[0]
    unstable = sorted(
        {k for r in runs[1:] for k in set(obs) | set(r) if obs.get(k, "absent") != r.get(k, "absent")}
    )
    sitl = find_px4_sitl_dir()
    commit = ""
    readme = sitl / "README.md" if sitl else None
    if readme and readme.exists():
        import re

        m = re.search(r"commit `([0-9a-f]{40})`", readme.read_text())
        commit = m.group(1) if m else ""
    doc = {
        "what": "PX4 SITL (SIH quadrotor, default parameters) as seen by sim_bridge.conformance probes",
        "command": "python tools/px4_reference.py",
        "px4_commit": commit,
        "recorded_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%MZ"),
        "runs": args.runs,
        "groups": groups,
        "unstable": unstable,
        "observations": dict(sorted(obs.items())),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"{len(obs)} items, {len(unstable)} unstable between runs -> {args.out}")
    if args.params:
        rows = asyncio.run(_params(procs))
        path = ROOT / "sim_bridge" / "autopilot" / "data" / "px4_params.json"
        path.write_text(json.dumps(rows, separators=(",", ":")) + "\n")
        print(f"{len(rows)} parameters -> {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

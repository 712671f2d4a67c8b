"""Tracking and failsafes through radio-grade links: the 3-UAV emulator mission at 0 / 10 / 20 / 30 %
loss with 80 ± 40 ms of delay on every vehicle link, and at a 57600-baud radio's byte rate with the
vehicle's mavlink at that rate as PX4 is configured for a radio (``-r 5760``: its streams scale
down), with and without the agent's link budget — one JSON line per row, then the table for
docs/RESULTS.md.

Each row flies ``tests/integration/px4_flight.py``'s emulator mission (3 vehicles from the ground,
figure-eight, ``mission stop`` → landed), judged from the emulator's unimpaired GCS link; the radio
is ``sim-bridge run --radio SPEC`` (``sim_bridge.radio``). Per row: centring p95 (pooled, worst
vehicle), range-error p95, form-up time from mission start, link-lost failsafes the agents raised,
``mission stop`` → all landed, what the radios carried (vehicle → agent bytes/s, lost, dropped
because the radio's buffer was full, the deepest backlog), and the link / bus bytes/s per agent
from ``mission status`` while tracking.

Usage: ``python tools/radio_table.py [--rows loss0,loss10,loss20,loss30,cap57600,cap57600budget]
[--out DIR]`` (real time ≈ 2 min a row; holds ``$SWARM_CTL_BENCH_LOCK`` when set).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _procs import tool_run  # noqa: E402

from tests.integration.px4_flight import FlightPlan, Px4Flight, judged, lifecycle_problems  # noqa: E402

DELAY = "delay_ms=80,jitter_ms=40"
#: a SiK radio at 57600 baud, and the vehicle's mavlink configured for it as PX4 is (-b 57600 -r 5760)
RADIO_BYTES_S = 5760.0
#: row name → (radio spec, the vehicle's data rate B/s, the agent's link budget B/s)
ROWS = {
    "loss0": (DELAY, None, None),
    "loss10": (f"loss=0.10,{DELAY}", None, None),
    "loss20": (f"loss=0.20,{DELAY}", None, None),
    "loss30": (f"loss=0.30,{DELAY}", None, None),
    "cap57600": ("baud=57600", RADIO_BYTES_S, None),
    "cap57600budget": ("baud=57600", RADIO_BYTES_S, RADIO_BYTES_S),
}
TRACK_S, JUDGE_S = 45.0, 15.0


def _status_later(f: Px4Flight, out: dict) -> threading.Thread:
    """``mission status --json`` 5 s before the tracking window ends (the link and bus rates then)."""

    def run() -> None:
        while "target start" not in f.events and not f.events.get("stop"):
            time.sleep(0.5)
        t0 = f.events.get("target start")
        if t0 is None:
            return
        time.sleep(max(0.0, t0 + TRACK_S - 5.0 - time.monotonic()))
        res = subprocess.run([sys.executable, "-m", "swarm_ctl.cli", "mission", "status", "--json", "--name",
                              "px4", "--runtime-dir", str(f.work / "rt")], capture_output=True, text=True,
                             timeout=30, cwd=ROOT)
        if res.returncode == 0:
            out["status"] = json.loads(res.stdout)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


def _radio_lines(log: str) -> dict:
    """The emulator's exit lines ``sim-bridge: radio N out: offered … (B/s) …`` per vehicle/direction."""
    out: dict = {}
    for m in re.finditer(r"radio (\d+) (out|in): offered (\d+) \((\d+) B/s\), delivered (\d+) \((\d+) B/s\), "
                         r"lost (\d+), overflow (\d+), max backlog (\d+) B", log):
        sid, d = m.group(1), m.group(2)
        out[f"{sid}.{d}"] = {"offered_B_s": int(m.group(4)), "delivered_B_s": int(m.group(6)),
                             "lost": int(m.group(7)), "overflow": int(m.group(8)),
                             "max_backlog_B": int(m.group(9))}
    return out


def fly_row(name: str, work: Path, procs) -> dict:
    radio, data_rate, budget = ROWS[name]
    plan = FlightPlan(backend="emulator", mount="gimbal", radio=radio, track_s=TRACK_S, judge_s=JUDGE_S,
                      lost_s=0.0, link_budget_bytes_s=budget, data_rate_bytes_s=data_rate)
    f = procs.own(Px4Flight(plan, work))
    probe: dict = {}
    try:
        f.start()
        th = _status_later(f, probe)
        f.fly()
        th.join(timeout=40)
    finally:
        f.close()
        f.dump()
    res = judged(f)
    mission_log = (work / "mission.log").read_text(errors="replace")
    radios = _radio_lines((work / "emulator.log").read_text(errors="replace"))
    vehicles = (probe.get("status") or {}).get("vehicles") or []
    wire = [v.get("wire") or {} for v in vehicles]
    bus = (probe.get("status") or {}).get("bus") or {}
    down = [r for k, r in radios.items() if k.endswith(".out")]
    return {
        "row": name, "radio": radio, "data_rate_B_s": data_rate, "budget_B_s": budget,
        "centring_p95": res.centring_p95, "centring_worst_p95": res.centring_worst_p95,
        "range_err_p95_m": res.range_err_p95_m, "coverage_fraction": res.coverage_fraction,
        "formup_s": res.formup_s,
        "link_lost_events": mission_log.count("lost (nothing from it"),
        "stop_lands_all": not lifecycle_problems(f),
        "down_offered_B_s": max((r["offered_B_s"] for r in down), default=None),
        "down_delivered_B_s": max((r["delivered_B_s"] for r in down), default=None),
        "overflow": sum(r["overflow"] for r in down),
        "max_backlog_B": max((r["max_backlog_B"] for r in down), default=None),
        "link_in_B_s": [w.get("bytes_in_s") for w in wire],
        "link_out_B_s": [w.get("bytes_out_s") for w in wire],
        "starved": [w.get("starved") for w in wire],
        "bus_in_B_s": bus.get("bytes_in_s"), "bus_out_B_s": bus.get("bytes_out_s"),
    }


def _fmt(v, spec: str = ".3f") -> str:
    return "—" if v is None else format(v, spec)


def table(rows: list[dict]) -> str:
    head = ("| link | centring p95 (worst UAV) | range p95 | form-up | link-lost failsafes | stop → landed | "
            "vehicle → agent B/s offered / delivered | radio overflow, max backlog |\n"
            "|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['row']} | error: {r['error'][:80]} |||||||")
            continue
        link = (r["radio"] + (f", vehicle -r {r['data_rate_B_s']:g}" if r["data_rate_B_s"] else "")
                + (f", agent budget {r['budget_B_s']:g} B/s" if r["budget_B_s"] else ""))
        lines.append(
            f"| {link} | {_fmt(r['centring_p95'])} ({_fmt(r['centring_worst_p95'])}) | "
            f"{_fmt(r['range_err_p95_m'], '.1f')} m | {_fmt(r['formup_s'], '.0f')} s | "
            f"{r['link_lost_events']} | {'yes' if r['stop_lands_all'] else 'NO'} | "
            f"{r['down_offered_B_s']} / {r['down_delivered_B_s']} | "
            f"{r['overflow']}, {r['max_backlog_B']} B |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", default=",".join(ROWS), help=f"comma-separated, of {', '.join(ROWS)}")
    ap.add_argument("--out", default=None, help="keep recordings and logs here (default: a temp dir)")
    args = ap.parse_args(argv)
    names = [x for x in args.rows.split(",") if x]
    bad = [x for x in names if x not in ROWS]
    if bad:
        ap.error(f"unknown row(s) {bad}; rows are {', '.join(ROWS)}")
    out = Path(args.out or tempfile.mkdtemp(prefix="radio-table-"))
    rows = []
    with tool_run(bench=True) as procs:
        for name in names:
            work = out / name
            work.mkdir(parents=True, exist_ok=True)
            try:
                row = fly_row(name, work, procs)
            except Exception as exc:  # noqa: BLE001 - report and go on with the next row
                row = {"row": name, "error": f"{type(exc).__name__}: {exc}"[:400]}
            rows.append(row)
            print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}),
                  flush=True)
    print(table(rows))
    print(f"recordings in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

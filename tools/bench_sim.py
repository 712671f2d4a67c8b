"""Benchmarks of the emulator (``sim-bridge``): real-time capacity, CPU, speed-up, memory.

Each measurement runs in a fresh subprocess (clean RSS, no cross-talk) with the default scenario
(``paper``, airborne in HOLD, camera on, GCS link on) resized with ``--vehicles``:

* **held in real time**: fraction of telemetry messages sent before their next slot was due
  (``StreamScheduler`` accounting) at ``--speed 1`` for 10 / 50 / 100 vehicles, and CPU time of
  the process per vehicle (% of one core);
* **faster than real time**: simulated seconds per wall second when free-running
  (``speed = inf``: every telemetry slot is still produced and sent) for 3 and 10 vehicles;
* **memory**: resident set size after start-up with 1 and 100 vehicles, and per extra vehicle.

Medians over ``--repeats`` runs are printed. Numbers are measurements, never pass/fail (the
machine is shared). Usage: ``python tools/bench_sim.py [--repeats 3] [--duration 6] [--streams px4|lean]``
(``--streams``: the default telemetry set, ``px4`` = PX4 SITL's ≈ 800 messages/s per vehicle).
Holds ``$SWARM_CTL_BENCH_LOCK`` when set; interrupted, its measurement child stops (``tools/_procs.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import textwrap
from pathlib import Path

from _procs import tool_run

ROOT = Path(__file__).resolve().parents[1]

_CHILD = textwrap.dedent(
    """
    import asyncio, json, math, resource, sys, time
    from sim_bridge.runner import RunnerConfig, SimRunner
    from sim_bridge.ports import PortPlan, consecutive_free_udp_ports
    from sim_bridge.scenario import resolve_scenario, with_vehicle_count

    n, speed, duration, streams = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]), sys.argv[4]

    def rss_mb():
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
        return math.nan

    async def main():
        sc = with_vehicle_count(resolve_scenario(None), n)
        base = consecutive_free_udp_ports(n)
        gcs = consecutive_free_udp_ports(1)
        ports = PortPlan(base_port=base, gcs_port=gcs, local_port_base=0, gcs_local_port_base=0)
        cfg = RunnerConfig(scenario=sc, speed=speed, duration_s=duration, ports=ports, streams=streams)
        sim = SimRunner(cfg)
        c0 = time.process_time()
        st = await sim.run()
        cpu = time.process_time() - c0
        print(json.dumps(dict(n=n, speed=speed, sim_s=st.sim_time_s, wall_s=st.wall_time_s, cpu_s=cpu,
                              on_time=st.fraction_on_time, sent=st.messages_out, rss_mb=rss_mb(),
                              maxrss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)))

    asyncio.run(main())
    """
)


def _child(n: int, speed: float, duration_s: float, streams: str = "px4") -> dict:
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(n), str(speed), str(duration_s), streams],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=duration_s * 20 + 60,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _median(runs: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in runs)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(prog="bench_sim")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=6.0, help="simulated seconds per real-time run")
    ap.add_argument("--counts", default="10,50,100", help="vehicle counts held in real time")
    ap.add_argument("--streams", default="px4", choices=("px4", "lean"), help="default telemetry set")
    args = ap.parse_args(argv if argv is not None else [])
    with tool_run(bench=True):  # subprocess.run kills its child on the KeyboardInterrupt
        return _measure(args)


def _measure(args: argparse.Namespace) -> dict:
    results: dict = {"real_time": {}, "free_run": {}, "rss": {}}
    load0 = os.getloadavg()[0]
    print(
        f"machine: {os.cpu_count()} cores, load average {load0:.2f} at start (shared machine: other load "
        "steals the event loop's core and shows up as late telemetry)"
    )

    print(f"real time (--speed 1), --streams {args.streams} (offboard + GCS links), camera 20 Hz:")
    for n in [int(x) for x in args.counts.split(",")]:
        runs = [_child(n, 1.0, args.duration, args.streams) for _ in range(args.repeats)]
        on_time = _median(runs, "on_time")
        cpu_pct_per_vehicle = 100 * statistics.median(r["cpu_s"] / r["wall_s"] / n for r in runs)
        rate = statistics.median(r["sent"] / r["wall_s"] for r in runs)
        results["real_time"][n] = dict(
            on_time=on_time, cpu_pct_per_vehicle=cpu_pct_per_vehicle, msgs_per_s=rate
        )
        print(
            f"  {n:4d} vehicles: {100 * on_time:5.1f}% of telemetry on time, "
            f"CPU {cpu_pct_per_vehicle:.2f}% of a core per vehicle, {rate:,.0f} messages/s"
        )

    print("faster than real time (free-running, all telemetry still sent):")
    for n in (3, 10):
        runs = [_child(n, float("inf"), 20.0, args.streams) for _ in range(args.repeats)]
        factor = statistics.median(r["sim_s"] / r["wall_s"] for r in runs)
        results["free_run"][n] = factor
        print(f"  {n:4d} vehicles: {factor:5.1f}x real time")

    print("memory (resident set size):")
    for n in (1, 100):
        runs = [_child(n, 1.0, 1.0, args.streams) for _ in range(args.repeats)]
        results["rss"][n] = _median(runs, "rss_mb")
    per = (results["rss"][100] - results["rss"][1]) / 99
    results["rss_per_extra_vehicle_mb"] = per
    print(f"     1 vehicle : {results['rss'][1]:.1f} MB")
    print(f"   100 vehicles: {results['rss'][100]:.1f} MB  ({per * 1024:.0f} kB per extra vehicle)")
    results["load_average"] = (load0, os.getloadavg()[0])
    print(f"load average at the end: {results['load_average'][1]:.2f}")
    return results


if __name__ == "__main__":
    main(sys.argv[1:])

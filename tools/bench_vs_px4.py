"""Cost per vehicle: one real PX4 SITL (SIH) instance vs the emulator, measured side by side.

Both as a client sees them in real time: PX4 with a client on its API and GCS links (it streams its
full default set to them); ``sim-bridge run --vehicles N`` (default ``px4_sitl`` scenario, PX4's
stream set on both links) with a client socket on each of its remote ports (drained by a thread).
CPU = utime + stime of the process (all threads) over the window, from ``/proc/<pid>/stat``; RSS
from ``/proc/<pid>/status``; the emulator's telemetry on-time fraction from its exit summary.
Medians of ``--repeats`` runs (PX4 measured that often too). With ``SWARM_CTL_BENCH_LOCK=FILE`` it
holds that benchmark lock for the run; interrupted, it stops PX4 and the emulator (``tools/_procs.py``):

    .venv/bin/python tools/bench_vs_px4.py [--vehicles 20,50,100] [--streams px4,lean] \
        [--repeats 3] [--window 20]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import re
import selectors
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _procs import Children, tool_run  # noqa: E402

from sim_bridge.conformance.session import Target, open_session  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / TICK


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


async def measure(pid: int, window_s: float) -> tuple[float, float]:
    c0, t0 = cpu_s(pid), time.monotonic()
    await asyncio.sleep(window_s)  # the measurement window
    return 100 * (cpu_s(pid) - c0) / (time.monotonic() - t0), rss_mb(pid)


async def px4(window_s: float, procs: Children) -> tuple[float, float]:
    from sim_bridge.px4_sitl import Px4Sitl

    with procs.own(Px4Sitl()) as sitl:
        p = (await asyncio.to_thread(sitl.start, 1))[0]
        s = await open_session(Target(("127.0.0.1", p.api_local), ("127.0.0.1", p.gcs_local), p.system_id))
        try:
            await s.wait_ready()
            return await measure(sitl.running[p.instance].proc.pid, window_s)
        finally:
            s.api.close()
            s.gcs.close()


class Sinks:
    """Clients for the emulator's telemetry: sockets on its remote ports, drained by a thread (PX4 is
    measured streaming to live clients too; datagrams to a closed port cost the sender an ICMP)."""

    def __init__(self, ports: list[int]) -> None:
        self.socks = []
        for p in ports:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", p))
            s.setblocking(False)
            self.socks.append(s)
        self.datagrams = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._drain, daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        sel = selectors.DefaultSelector()
        for s in self.socks:
            sel.register(s, selectors.EVENT_READ)
        while not self._stop.is_set():
            for key, _ in sel.select(0.2):
                with contextlib.suppress(BlockingIOError):
                    while True:
                        key.fileobj.recv(65536)
                        self.datagrams += 1
        sel.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for s in self.socks:
            s.close()


async def emulator(n: int, window_s: float, streams: str, procs: Children) -> tuple[float, float, float]:
    from sim_bridge.ports import consecutive_free_udp_ports

    # one block: offboard remotes (n), the shared GCS remote (1), offboard locals (n), GCS locals (n)
    r = consecutive_free_udp_ports(3 * n + 1)
    gr, a, g = r + n, r + n + 1, r + 2 * n + 1
    sinks = Sinks([*range(r, r + n), gr])
    cmd = [
        sys.executable,
        "-m",
        "sim_bridge.cli",
        "run",
        "--vehicles",
        str(n),
        "--streams",
        streams,
        "--local-port-base",
        str(a),
        "--gcs-local-port-base",
        str(g),
        "--base-port",
        str(r),
        "--gcs-port",
        str(gr),
        "--no-status",
    ]
    proc = procs.popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        await asyncio.sleep(6.0)  # start-up (imports, bind), then a steady state
        cpu, rss = await measure(proc.pid, window_s)
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
        sinks.close()
    print("   ", out.strip())  # sim-bridge's summary: messages sent, telemetry on time
    m = re.search(r"([0-9.]+)% on time", out)
    return cpu, rss, float(m.group(1)) if m else float("nan")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", default="20", help="comma-separated vehicle counts")
    ap.add_argument("--window", type=float, default=20.0)
    ap.add_argument("--streams", default="px4", help="comma-separated: px4, lean")
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args(argv)
    counts = [int(x) for x in args.vehicles.split(",")]
    profiles = args.streams.split(",")
    if not set(profiles) <= {"px4", "lean"}:
        ap.error("--streams: px4 and/or lean")
    with tool_run(bench=True) as procs:
        return _measure(args, counts, profiles, procs)


def _measure(args: argparse.Namespace, counts: list[int], profiles: list[str], procs: Children) -> int:
    print(f"load average at start: {os.getloadavg()[0]:.2f}")
    px = [asyncio.run(px4(args.window, procs)) for _ in range(args.repeats)]
    p_cpu, p_rss = statistics.median(c for c, _ in px), statistics.median(r for _, r in px)
    print(f"PX4 SITL, 1 instance: runs {', '.join(f'{c:.1f}' for c, _ in px)} % of a core "
          f"-> median {p_cpu:.1f} %, {p_rss:.1f} MB")
    rows = []
    for streams in profiles:
        for n in counts:
            runs = [asyncio.run(emulator(n, args.window, streams, procs)) for _ in range(args.repeats)]
            cpu = statistics.median(r[0] for r in runs)
            rss = statistics.median(r[1] for r in runs)
            on_time = statistics.median(r[2] for r in runs)
            per = cpu / n
            rows.append((n, streams, cpu, per, p_cpu / per, on_time, rss))
            print(f"emulator, {n} vehicles ({streams}): runs {', '.join(f'{r[0]:.1f}' for r in runs)} % "
                  f"-> median {cpu:.1f} % of a core, {per:.2f} % per vehicle = 1/{p_cpu / per:.0f} of a PX4 "
                  f"instance, {on_time:.1f} % on time, {rss:.0f} MB")
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")
    print("| emulator | CPU (% of a core) | per vehicle | vs one PX4 instance | telemetry on time |")
    for n, streams, cpu, per, ratio, on_time, _ in rows:
        print(f"| {n} vehicles, `--streams {streams}` | {cpu:.0f} % | {per:.2f} % | 1/{ratio:.0f} "
              f"| {on_time:.1f} % |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

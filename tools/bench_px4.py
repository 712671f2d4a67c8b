"""CPU per vehicle: real PX4 SITL (SIH) next to the emulator, measured side by side in one run.

Both run at the same time for the same window: N PX4 SITL instances (``sim_bridge.px4_sitl``, on
the ground, default parameters, a GCS client on each GCS link so the GCS streams flow) and one
``sim-bridge run`` process with N vehicles (``ground_start`` scenario, real time, its offboard and GCS
links streaming to UDP ports this script binds and drains).  CPU = utime + stime from
``/proc/<pid>/stat`` over the window, as % of one core, divided by N.  Prints a line; never fails
on a number.  Without PX4 SITL it says why and measures the emulator alone.

Usage: ``python tools/bench_px4.py [--vehicles N] [--window S]`` (also run by ``make bench``).
Holds ``$SWARM_CTL_BENCH_LOCK`` when set; stops PX4 and the emulator when interrupted (``tools/_procs.py``).
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _procs import tool_run  # noqa: E402

from sim_bridge.ports import consecutive_free_udp_ports  # noqa: E402
from sim_bridge.px4_sitl import Px4Sitl, px4_sitl_missing_reason  # noqa: E402

_TICK = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    """utime + stime of a process (all its threads), seconds."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _TICK


class _Sink:
    """Bound UDP sockets that receive and drop (the emulator's remotes); optionally heartbeat PX4."""

    def __init__(self, bind_ports: list[int], px4_gcs_ports: list[int] = ()) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        self.socks = []
        for port in bind_ports:  # 0 = ephemeral
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", port))
            s.settimeout(0.05)
            self.socks.append(s)
        self.px4 = list(px4_gcs_ports)
        mav = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
        self._hb = mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(
            mav)
        self._stop = threading.Event()
        self.bytes = 0
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            if self.px4 and time.monotonic() >= next_hb:
                next_hb = time.monotonic() + 1.0
                for p in self.px4:  # from the first socket: PX4 latches it as its GCS
                    self.socks[0].sendto(self._hb, ("127.0.0.1", p))
            for s in self.socks:
                try:
                    for _ in range(200):  # bounded, so stop() is seen under a steady stream
                        self.bytes += len(s.recv(65535))
                except (TimeoutError, BlockingIOError):
                    pass

    def close(self) -> None:
        self._stop.set()
        self._t.join(2)
        for s in self.socks:
            s.close()


def measure(n: int, window_s: float, warmup_s: float = 8.0) -> dict:
    out: dict = {"vehicles": n, "window_s": window_s}
    reason = px4_sitl_missing_reason()
    with tool_run(bench=True) as procs:
        px4_pids = []
        if reason is None:
            sitl = procs.own(Px4Sitl())
            ports = sitl.start(n)
            px4_pids = [sitl.running[p.instance].proc.pid for p in ports]
            procs.own(_Sink([0], [p.gcs_local for p in ports]))
        else:
            out["px4"] = f"skipped: {reason}"
        # the emulator's offboard remotes base+i and its GCS remote base+n: bound and drained here
        base = consecutive_free_udp_ports(n + 1)
        procs.own(_Sink([base + k for k in range(n + 1)]))
        emu = procs.popen([sys.executable, "-m", "sim_bridge.cli", "run", "--scenario", "ground_start",
                           "--vehicles", str(n), "--base-port", str(base), "--gcs-port", str(base + n),
                           "--local-port-base", "0", "--gcs-local-port-base", "0",
                           "--no-status"], cwd=ROOT, stdin=subprocess.DEVNULL,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        time.sleep(warmup_s)
        if emu.poll() is not None:
            raise RuntimeError(f"sim-bridge run exited: {emu.stderr.read().decode(errors='replace')[-500:]}")
        pids = {"emulator": [emu.pid], "px4": px4_pids}
        c0 = {k: sum(_cpu_s(p) for p in v) for k, v in pids.items() if v}
        t0 = time.monotonic()
        time.sleep(window_s)
        dt = time.monotonic() - t0
        c1 = {k: sum(_cpu_s(p) for p in v) for k, v in pids.items() if v}
        for k in c0:
            out[f"{k}_cpu_pct_per_vehicle"] = 100.0 * (c1[k] - c0[k]) / dt / n
        out["load_avg_1min"] = os.getloadavg()[0]
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=3)
    ap.add_argument("--window", type=float, default=20.0)
    args = ap.parse_args(argv if argv is not None else [])
    r = measure(args.vehicles, args.window)
    px4 = r.get("px4_cpu_pct_per_vehicle")
    px4_s = f"{px4:.1f} % of a core" if px4 is not None else f"({r.get('px4')})"
    print(f"CPU per vehicle, {r['vehicles']} vehicles side by side for {r['window_s']:.0f} s (load "
          f"{r['load_avg_1min']:.1f}): PX4 SITL (SIH) {px4_s}, emulator "
          f"{r['emulator_cpu_pct_per_vehicle']:.2f} % of a core", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])

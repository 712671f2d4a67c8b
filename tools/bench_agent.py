"""Agent benchmarks (loopback, real processes): latency, CPU, 20 agents in one process, memory.

Runs the emulator (``sim-bridge run``, real time, 50 Hz telemetry) and the product
(``swarm-ctl mission start`` as its own process), and measures from outside:

1. detection → setpoint latency on the wire: a UDP tap between emulator and agent timestamps each
   CAMERA_TRACKING_IMAGE_STATUS it forwards and the first SET_POSITION_TARGET_LOCAL_NED that follows
   (median / p99);
2. CPU per agent at 10 Hz control with 50 Hz telemetry: utime + stime of the mission process from
   ``/proc/<pid>/stat`` over a tracking window, divided by the window and the number of agents;
3. 20 agents in one process: the same, plus every agent's control-loop timing from ``mission status``
   over the measurement window only (steady state, not the start-up): scheduled ticks' lateness
   p50/p99/max, skipped deadlines (counter deltas), delay from a detection's receipt to the tick it
   triggers (an older agent without the ``recent`` summary falls back to its since-start numbers);
4. resident memory (``VmRSS``) of the mission process with 1 and with 20 agents;
5. a bare ``VehicleLink`` (no agent) on the same telemetry, asking for the streams the agent asks
   for: CPU of that process and the messages/s it received (the link's own share).

Telemetry: the agent asks for LOCAL_POSITION_NED and ATTITUDE at ``telemetry_rate_hz`` (50 Hz) and
stops the streams it does not read; the emulator's other streams stay at PX4's defaults.

Usage: ``python tools/bench_agent.py [--window S] [--agents N]`` (from the repository root). Holds
``$SWARM_CTL_BENCH_LOCK`` when set; interrupted, it stops the emulator and the mission (``tools/_procs.py``).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _procs import Children, tool_run  # noqa: E402

from tests.integration.test_agent_harness import (  # noqa: E402  (shared emulator/tap helpers)
    Tap,
    emulator,
    mission_yaml,
    write_scenario,
)
from tests.ports import free_udp_ports  # noqa: E402

CLK_TCK = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _cli(*args: str, rt: Path, timeout: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarm_ctl.cli", "mission", *args, "--runtime-dir", str(rt)],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def _status(rt: Path) -> dict | None:
    r = _cli("status", "--json", rt=rt, timeout=10)
    return json.loads(r.stdout) if r.returncode == 0 else None


def _wait_tracking(rt: Path, timeout_s: float) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        st = _status(rt)
        if st and all(v["phase"] == "tracking" and v["control_mode"] == "track" for v in st["vehicles"]):
            return st
        time.sleep(0.3)
    raise RuntimeError(f"agents not tracking within {timeout_s:.0f} s: {_status(rt)}")


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(round(q / 100 * (len(s) - 1))))] if s else float("nan")


def _latencies(tap_log: list[tuple[float, str]]) -> list[float]:
    """For each forwarded detection, the delay to the first setpoint sent after it (s)."""
    out = []
    pending: float | None = None
    for t, kind in tap_log:
        if kind == "det":
            pending = t
        elif kind == "sp" and pending is not None:
            out.append(t - pending)
            pending = None
    return out


@dataclass
class LatencyTap(Tap):
    """A Tap that also timestamps the detections it forwards (emulator → agent)."""

    log: list[tuple[float, str]] = field(default_factory=list)

    async def open(self) -> LatencyTap:
        import socket

        from pymavlink.dialects.v20 import common as mavlink2

        tap = self
        parse = mavlink2.MAVLink(None)
        parse.robust_parsing = True
        loop = asyncio.get_running_loop()

        class P(asyncio.DatagramProtocol):
            def datagram_received(self, data, addr):
                now = time.perf_counter()
                if addr[1] == tap.agent_port:
                    if data[7:10] == b"\x54\x00\x00":  # MAVLink 2 msgid 84 (little-endian 24 bit)
                        tap.log.append((now, "sp"))
                    if tap._emu is not None:
                        tap._transport.sendto(data, tap._emu)
                else:
                    tap._emu = addr
                    tap._transport.sendto(data, ("127.0.0.1", tap.agent_port))
                    if data[7:10] == b"\x13\x01\x00":  # msgid 275 CAMERA_TRACKING_IMAGE_STATUS
                        tap.log.append((time.perf_counter(), "det"))

        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", self.port))
        self._transport, _ = await loop.create_datagram_endpoint(P, sock=sock)
        return self


def bench_one(window_s: float, tmp: Path, procs: Children) -> dict:
    agent_port, tap_port, bus_port = free_udp_ports(3)
    rt = tmp / "rt1"
    scen = write_scenario(tmp / "scen1.yaml", n=1, start_state="airborne_hold", target_speed_m_s=1.0,
                          camera_rate_hz=10.0)
    cfg = mission_yaml(tmp / "m1.yaml", [agent_port], log_dir=tmp / "logs1", bus_port=bus_port,
                       end_action="hold")
    result: dict = {}

    async def run_tap(proc) -> None:
        tap = await LatencyTap(tap_port, agent_port).open()
        try:
            await asyncio.to_thread(_wait_tracking, rt, 60)
            tap.log.clear()
            c0, t0 = _cpu_s(proc.pid), time.monotonic()
            await asyncio.sleep(window_s)
            c1, t1 = _cpu_s(proc.pid), time.monotonic()
            lat = _latencies(tap.log)
            result.update(latency_ms_median=1e3 * statistics.median(lat), latency_ms_p99=1e3 * _pct(lat, 99),
                          latency_samples=len(lat), cpu_pct_one_agent=100 * (c1 - c0) / (t1 - t0),
                          rss_mb_one_agent=_rss_mb(proc.pid))
            st = await asyncio.to_thread(_status, rt)
            result["loop_one_agent"] = st["vehicles"][0]["loop"] if st else None
        finally:
            tap.close()

    with emulator(scen, tap_port, 1, speed=1.0) as emu:
        procs.adopt(emu)
        proc = procs.popen([sys.executable, "-m", "swarm_ctl.cli", "mission", "start",
                            "--config", str(cfg),
                            "--runtime-dir", str(rt)], cwd=ROOT, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
        try:
            asyncio.run(run_tap(proc))
            _cli("stop", rt=rt, timeout=60)
        finally:
            if proc.poll() is None:
                proc.terminate()
            proc.wait(timeout=30)
    return result


BARE_LINK = """
import asyncio, sys, time
from swarm_ctl.link import VehicleLink
try:
    from swarm_ctl.agent.streams import UNUSED_STREAMS
    GPI_HZ = 1.0
except ImportError:  # an agent version that did not stop any stream (and asked for 5 Hz GPI)
    UNUSED_STREAMS, GPI_HZ = (), 5.0

async def main(port, window):
    async with VehicleLink(f"udpin://127.0.0.1:{port}", 1) as link:
        await link.wait_ready(30)
        for m, hz in [("LOCAL_POSITION_NED", 50.0), ("ATTITUDE", 50.0), ("GLOBAL_POSITION_INT", GPI_HZ)] + [
                (m, 0.0) for m in UNUSED_STREAMS]:
            await link.set_message_interval(m, hz)
        await asyncio.sleep(2.0)
        ep = link.endpoint
        n0, c0, t0 = ep.stats.messages_in + getattr(ep, "skipped", 0), time.process_time(), time.monotonic()
        await asyncio.sleep(window)
        n1, c1, t1 = ep.stats.messages_in + getattr(ep, "skipped", 0), time.process_time(), time.monotonic()
        print((n1 - n0) / (t1 - t0), 100 * (c1 - c0) / (t1 - t0))

try:  # the mission's own event loop choice (uvloop when installed), for a like-for-like number
    from swarm_ctl.agent.cli_mission import run_event_loop
except ImportError:
    run_event_loop = asyncio.run
run_event_loop(main(int(sys.argv[1]), float(sys.argv[2])))
"""


def bench_bare_link(window_s: float, tmp: Path, procs: Children) -> dict:
    """CPU of a process holding only a VehicleLink on the emulator's stream (no agent)."""
    port = free_udp_ports(1)[0]
    scen = write_scenario(tmp / "scen0.yaml", n=1, start_state="airborne_hold", camera_rate_hz=10.0)
    with emulator(scen, port, 1, speed=1.0) as emu:
        procs.adopt(emu)
        r = subprocess.run([sys.executable, "-c", BARE_LINK, str(port), str(window_s)], cwd=ROOT,
                           capture_output=True, text=True, timeout=window_s + 60)
    if r.returncode != 0:
        raise RuntimeError(f"bare link run failed: {r.stderr[-2000:]}")
    rate, cpu = (float(x) for x in r.stdout.split())
    return {"msgs_per_s": rate, "cpu_pct": cpu}


def _loop_window(before: dict | None, after: dict | None) -> dict:
    """Per-vehicle loop timing over the window: counter deltas + the agent's recent-window stats."""
    lb = {v["name"]: v["loop"] for v in (before or {}).get("vehicles", [])}
    out = {"ticks": 0, "missed": 0, "late_p50": [], "late_p99": [], "late_max": [], "trig_p50": [],
           "trig_p99": [], "trig_max": [], "compute": [], "recent": True}
    for v in (after or {}).get("vehicles", []):
        la, l0 = v["loop"], lb.get(v["name"], {"ticks": 0, "missed": 0})
        out["ticks"] += la["ticks"] - l0["ticks"]
        out["missed"] += la["missed"] - l0["missed"]
        out["compute"].append(la["compute_ms_mean"])
        r = la.get("recent")
        if r is None:  # older agent: since-start numbers only
            out["recent"] = False
            out["late_p50"].append(la["late_ms_p50"])
            out["late_p99"].append(la["late_ms_p99"])
            out["late_max"].append(la["late_ms_max"])
            continue
        for key, src in (("late_p50", "late_ms_p50"), ("late_p99", "late_ms_p99"),
                         ("late_max", "late_ms_max"), ("trig_p50", "trigger_delay_ms_p50"),
                         ("trig_p99", "trigger_delay_ms_p99"), ("trig_max", "trigger_delay_ms_max")):
            if r.get(src) is not None:
                out[key].append(r[src])
    return out


def bench_many(n: int, window_s: float, tmp: Path, procs: Children) -> dict:
    ports = free_udp_ports(n)
    bus_port = free_udp_ports(1)[0]
    rt = tmp / "rtn"
    scen = write_scenario(tmp / "scenn.yaml", n=n, start_state="airborne_hold", spacing_m=12.0,
                          target_speed_m_s=1.0, camera_rate_hz=10.0)
    cfg = mission_yaml(tmp / "mn.yaml", ports, log_dir=tmp / "logsn", bus_port=bus_port, end_action="hold")
    with emulator(scen, ports[0], n, speed=1.0) as emu:
        procs.adopt(emu)
        proc = procs.popen([sys.executable, "-m", "swarm_ctl.cli", "mission", "start",
                            "--config", str(cfg),
                            "--runtime-dir", str(rt)], cwd=ROOT, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
        try:
            _wait_tracking(rt, 120)
            time.sleep(2.0)  # let the start-up transient pass
            st0 = _status(rt)
            c0, t0 = _cpu_s(proc.pid), time.monotonic()
            time.sleep(window_s)
            c1, t1 = _cpu_s(proc.pid), time.monotonic()
            st = _status(rt)
            w = _loop_window(st0, st)

            def med(xs: list[float]) -> float:
                return statistics.median(xs) if xs else float("nan")

            out = {"agents": n, "cpu_pct_per_agent": 100 * (c1 - c0) / (t1 - t0) / n,
                   "cpu_pct_process": 100 * (c1 - c0) / (t1 - t0), "rss_mb_process": _rss_mb(proc.pid),
                   "late_ms_p50_median": med(w["late_p50"]),
                   "late_ms_p99_max": max(w["late_p99"], default=float("nan")),
                   "late_ms_max": max(w["late_max"], default=float("nan")),
                   "trigger_ms_p50_median": med(w["trig_p50"]),
                   "trigger_ms_p99_max": max(w["trig_p99"], default=float("nan")),
                   "trigger_ms_max": max(w["trig_max"], default=float("nan")),
                   "window_only": w["recent"],
                   "missed_deadlines_total": w["missed"],
                   "ticks_total": w["ticks"],
                   "compute_ms_mean": med(w["compute"])}
            _cli("stop", rt=rt, timeout=60)
        finally:
            if proc.poll() is None:
                proc.terminate()
            proc.wait(timeout=30)
    lines = [x for x in Path(emu.log_path).read_text(errors="replace").splitlines() if "simulated in" in x]
    out["emulator"] = lines[-1].strip() if lines else "?"
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--window", type=float, default=10.0, help="measurement window per part (s)")
    ap.add_argument("--agents", type=int, default=20, help="agents in the one-process part")
    # tools/bench.py calls main() with its own argv in sys.argv: only parse it when run directly
    args = ap.parse_args(argv if argv is not None else (sys.argv[1:] if __name__ == "__main__" else []))
    with tempfile.TemporaryDirectory(prefix="bench_agent_") as d, tool_run(bench=True) as procs:
        tmp = Path(d)
        bare = bench_bare_link(args.window, tmp, procs)
        print(f"link: bare VehicleLink CPU {bare['cpu_pct']:.2f} % of one core at "
              f"{bare['msgs_per_s']:.0f} messages/s received")
        one = bench_one(args.window, tmp, procs)
        print(f"agent: detection->setpoint latency median {one['latency_ms_median']:.2f} ms, "
              f"p99 {one['latency_ms_p99']:.2f} ms (n={one['latency_samples']})")
        print(f"agent: CPU one agent (10 Hz control, 50 Hz telemetry) {one['cpu_pct_one_agent']:.2f} % "
              "of one core")
        print(f"agent: RSS one-agent process {one['rss_mb_one_agent']:.1f} MB")
        many = bench_many(args.agents, args.window, tmp, procs)
        print(f"agent: {many['agents']} agents in one process: CPU {many['cpu_pct_per_agent']:.2f} % "
              "per agent "
              f"({many['cpu_pct_process']:.1f} % total), RSS {many['rss_mb_process']:.1f} MB")
        scope = "in the window" if many["window_only"] else "since start (old agent)"
        print(f"agent: {many['agents']} agents scheduled-tick lateness {scope}: median p50 "
              f"{many['late_ms_p50_median']:.2f} ms, worst p99 {many['late_ms_p99_max']:.2f} ms, "
              f"max {many['late_ms_max']:.2f} ms; missed deadlines {many['missed_deadlines_total']} of "
              f"{many['ticks_total']} ticks in the window; compute {many['compute_ms_mean']:.2f} ms/tick")
        print(f"agent: {many['agents']} agents detection -> triggered tick: median p50 "
              f"{many['trigger_ms_p50_median']:.2f} ms, worst p99 {many['trigger_ms_p99_max']:.2f} ms, "
              f"max {many['trigger_ms_max']:.2f} ms")
        print(f"agent: (emulator during the 20-agent run: {many['emulator']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Swarm-bus bandwidth: bytes/s per agent with N agents tracking (default 10), measured against the
rates per message kind (``swarm_ctl.bus.budget``), for the default rates and for a radio's budget.

N agents in one ``swarm-ctl mission start`` process fly the emulator (airborne, a slowly moving
target, 10 Hz camera), the bus signed with a fresh key (13 bytes a frame, as on any bus off
loopback). Over a window in steady tracking, the process's bus hub counters (``mission status``)
give the bytes it sent (its N agents) and received; per agent = sent / N / window. The estimate is
the pure model (UDP/IP headers excluded, as the hub counts datagram payloads).

Rows: ``default`` (bus.rate_hz 10, the target estimate with every position, a ray per detection) and
``radio`` (rate_hz 5, target_rate_hz 1, ray_rate_hz 2).

Usage: ``python tools/bench_bus.py [--agents N] [--window S]`` (real time; holds
``$SWARM_CTL_BENCH_LOCK`` when set; interrupted, it stops the emulator and the mission).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _procs import Children, tool_run  # noqa: E402
from bench_agent import _cli, _status, _wait_tracking  # noqa: E402

from swarm_ctl.bus.budget import UDP_IPV4_OVERHEAD_B, bus_bytes_per_agent_s  # noqa: E402
from tests.integration.test_agent_harness import emulator, mission_yaml, write_scenario  # noqa: E402
from tests.ports import free_udp_ports  # noqa: E402

CAMERA_RATE_HZ = 10.0
#: row → bus overrides
ROWS = {"default": {}, "radio": {"rate_hz": 5.0, "target_rate_hz": 1.0, "ray_rate_hz": 2.0}}


def bench_row(name: str, n: int, window_s: float, tmp: Path, procs: Children) -> dict:
    over = ROWS[name]
    ports = free_udp_ports(n)
    bus_port = free_udp_ports(1)[0]
    key = tmp / f"{name}.key"
    subprocess.run([sys.executable, "-m", "swarm_ctl.cli", "keygen", str(key)], check=True, cwd=ROOT,
                   capture_output=True)
    rt = tmp / f"rt-{name}"
    scen = write_scenario(tmp / f"scen-{name}.yaml", n=n, start_state="airborne_hold", spacing_m=12.0,
                          target_speed_m_s=1.0, camera_rate_hz=CAMERA_RATE_HZ)
    bus = {"port": bus_port, "group": f"239.255.146.{bus_port % 250 + 1}",
           "signing": {"key_file": str(key)}, **over}
    extra = "bus: " + json.dumps(bus)
    cfg = mission_yaml(tmp / f"m-{name}.yaml", ports, log_dir=tmp / f"logs-{name}", bus_port=bus_port,
                       end_action="hold")
    text = cfg.read_text()
    kept = [line for line in text.splitlines() if not line.startswith("bus:")]
    cfg.write_text("\n".join([*kept, extra]) + "\n")
    with emulator(scen, ports[0], n, speed=1.0) as emu:
        procs.adopt(emu)
        proc = procs.popen([sys.executable, "-m", "swarm_ctl.cli", "mission", "start", "--config", str(cfg),
                            "--runtime-dir", str(rt)], cwd=ROOT, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
        try:
            _wait_tracking(rt, 120)
            time.sleep(3.0)  # past the start-up transient
            b0, t0 = _status(rt)["bus"], time.monotonic()
            time.sleep(window_s)
            b1, t1 = _status(rt)["bus"], time.monotonic()
            _cli("stop", rt=rt, timeout=60)
        finally:
            if proc.poll() is None:
                proc.terminate()
            proc.wait(timeout=30)
    dt = t1 - t0
    est = bus_bytes_per_agent_s(over.get("rate_hz", 10.0), over.get("target_rate_hz"),
                                over.get("ray_rate_hz"), CAMERA_RATE_HZ, signed=True)
    return {"row": name, "agents": n, **{k: v for k, v in over.items()},
            "sent_B_s_per_agent": (b1["bytes_out"] - b0["bytes_out"]) / dt / n,
            "received_B_s_process": (b1["bytes_in"] - b0["bytes_in"]) / dt,
            "estimate_B_s_per_agent": est["total"] - est["udp"],
            "estimate_with_udp_B_s_per_agent": est["total"],
            "rejected": b1.get("rejected"), "udp_overhead_B": UDP_IPV4_OVERHEAD_B}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=10)
    ap.add_argument("--window", type=float, default=20.0)
    ap.add_argument("--rows", default=",".join(ROWS))
    args = ap.parse_args(argv if argv is not None else (sys.argv[1:] if __name__ == "__main__" else []))
    with tempfile.TemporaryDirectory(prefix="bench_bus_") as d, tool_run(bench=True) as procs:
        for name in [x for x in args.rows.split(",") if x]:
            row = bench_row(name, args.agents, args.window, Path(d), procs)
            print(json.dumps({k: round(v, 1) if isinstance(v, float) else v for k, v in row.items()}),
                  flush=True)
            print(f"bus ({name}): {row['sent_B_s_per_agent']:.0f} B/s per agent sent with {row['agents']} "
                  f"agents (model {row['estimate_B_s_per_agent']:.0f}; "
                  f"{row['estimate_with_udp_B_s_per_agent']:.0f} with UDP/IP headers), "
                  f"{row['received_B_s_process']:.0f} B/s received by the process, "
                  f"{row['rejected']} rejected")
    return 0


if __name__ == "__main__":
    sys.exit(main())

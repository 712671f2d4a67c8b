"""Yaw response of real PX4 SITL (or the emulator) to the agent's offboard setpoint kinds (issue 10).

One offboard flight, hovering with zero velocity, ATTITUDE (yaw, yawspeed at 50 Hz) recorded:

* ``rate_step``   yaw rate only (type_mask 0x05C7, what the agent sends): +0.3 rad/s for 3 s, 0, −0.3, 0;
* ``rate_sine``   yaw rate only, ψ̇_sp = A sin(2π f t), A = 0.3 rad/s, f = 0.25 and 0.5 Hz;
* ``angle_ff``    yaw angle ψ_sp = ψ₀ + (A/ω)(1 − cos ωt) *and* its rate ψ̇_sp as feed-forward
  (type_mask 0x01C7), same sine as ``rate_sine`` at 0.5 Hz;
* ``angle_only``  the same yaw angle without the rate (type_mask 0x09C7).

Per segment it prints the measured yaw-rate gain and lag (fit of ψ̇ to a delayed, scaled ψ̇_sp by
least squares over 0–0.5 s delays) and the RMS yaw error against the integrated setpoint.

    SWARM_CTL_BENCH_LOCK=/path/to/lock .venv/bin/python tools/px4_yaw_response.py [--emulator] [--out FILE]

The emulator's yaw loop is fitted to PX4's recording of this flight
(``--out sim_bridge/conformance/data/px4_yaw_response.json``, thinned to every other sample;
``tools/px4_calibrate.py --replay`` and ``tests/unit/test_replay.py`` replay it through the model).

Real time: with ``SWARM_CTL_BENCH_LOCK`` set it holds that benchmark lock for the flight; interrupted,
it stops PX4 (``tools/_procs.py``).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as M

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _procs import Children, tool_run  # noqa: E402

from sim_bridge.conformance.session import Session, Target, open_session  # noqa: E402

MASK_RATE = 0x05C7    # velocity + yaw rate (agent)
MASK_ANGLE_FF = 0x01C7  # velocity + yaw + yaw rate
MASK_ANGLE = 0x09C7   # velocity + yaw
A_RAD_S = 0.3


def _sp(api, mask: int, yaw: float, yaw_rate: float) -> None:
    api.send(M.MAVLink_set_position_target_local_ned_message(
        0, api.sysid, 1, M.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, 0.0, 0.0, 0.0, 0, 0, 0, yaw, yaw_rate))


def segments() -> list[tuple[str, float, int, object]]:
    """(name, duration s, mask, f(t) -> (yaw offset from segment start, yaw rate))."""
    def step(t):
        r = A_RAD_S if t < 3 else 0.0 if t < 5 else -A_RAD_S if t < 8 else 0.0
        return math.nan, r

    def sine(f):
        w = 2 * math.pi * f
        return lambda t: (A_RAD_S / w * (1 - math.cos(w * t)), A_RAD_S * math.sin(w * t))

    return [
        ("rate_step", 10.0, MASK_RATE, step),
        ("rate_sine_0.25", 8.0, MASK_RATE, sine(0.25)),
        ("rate_sine_0.5", 8.0, MASK_RATE, sine(0.5)),
        ("angle_ff_0.5", 8.0, MASK_ANGLE_FF, sine(0.5)),
        ("angle_only_0.5", 8.0, MASK_ANGLE, sine(0.5)),
        ("rate_sine_1", 6.0, MASK_RATE, sine(1.0)),
        ("angle_ff_1", 6.0, MASK_ANGLE_FF, sine(1.0)),
    ]


async def fly(s: Session) -> dict:
    api = s.api
    await s.take_off_to_hold()
    cur = {"mask": MASK_RATE, "yaw": 0.0, "rate": 0.0}

    async def stream():
        while True:
            _sp(api, cur["mask"], cur["yaw"], cur["rate"])
            await s.sleep(0.05)  # 20 Hz, above the agent's 10 Hz

    task = asyncio.get_running_loop().create_task(stream())
    out: dict = {"segments": []}
    try:
        await asyncio.sleep(0.2)
        for _ in range(5):
            await s.set_mode(6, 0)
            if await api.wait_mode(6, 0, s.wall(2.0)) is not None:
                break
        else:
            raise TimeoutError("OFFBOARD never confirmed")
        await s.sleep(2.0)
        for name, dur, mask, f in segments():
            yaw0 = api.last("ATTITUDE").yaw
            t0 = api.now()
            rows = []
            cur["mask"] = mask
            while (t := s.elapsed(t0)) < dur:
                dyaw, rate = f(t)
                cur["yaw"] = yaw0 + (0.0 if math.isnan(dyaw) else dyaw)
                cur["rate"] = rate
                att = await api.wait_type("ATTITUDE", s.wall(1.0))
                if att is None:
                    continue
                rows.append([round(s.elapsed(t0), 3), att.time_boot_ms,
                             round(math.remainder(att.yaw - yaw0, 2 * math.pi), 5), round(att.yawspeed, 5),
                             None if math.isnan(dyaw) else round(dyaw, 5), round(rate, 5)])
            cur["mask"], cur["rate"], cur["yaw"] = MASK_RATE, 0.0, 0.0
            out["segments"].append({"name": name, "mask": mask, "rows": rows})
            await s.sleep(2.0)
    finally:
        task.cancel()
    await s.set_mode(4, 3)
    await s.command(M.MAV_CMD_NAV_LAND, [0, 0, 0, math.nan, math.nan, math.nan, math.nan])
    return out


def analyse(rec: dict) -> list[dict]:
    """Per segment: rate gain and delay of ψ̇ vs ψ̇_sp (best delayed fit), RMS yaw error vs the
    integrated setpoint (rad), peak |ψ̇|."""
    res = []
    for seg in rec["segments"]:
        r = np.array([[x if x is not None else np.nan for x in row] for row in seg["rows"]], float)
        if len(r) < 20:
            continue
        tb = (r[:, 1] - r[0, 1]) / 1000.0
        rate, sp = r[:, 3], r[:, 5]
        best = (math.inf, 0.0, 0.0)
        for d in np.arange(0.0, 0.6, 0.01):
            spd = np.interp(tb - d, tb, sp, left=0.0)
            g = float(spd @ rate / max(spd @ spd, 1e-9))
            err = float(np.mean((rate - g * spd) ** 2))
            if err < best[0]:
                best = (err, float(d), g)
        sp_yaw = np.cumsum(np.r_[0.0, np.diff(tb)] * sp)  # integral of the rate setpoint
        yerr = np.remainder(r[:, 2] - sp_yaw + math.pi, 2 * math.pi) - math.pi
        res.append({"segment": seg["name"], "rate_delay_s": round(best[1], 3), "rate_gain": round(best[2], 3),
                    "rate_fit_rms_rad_s": round(math.sqrt(best[0]), 4),
                    "yaw_err_rms_deg": round(math.degrees(float(np.sqrt(np.mean(yerr ** 2)))), 2),
                    "yaw_err_max_deg": round(math.degrees(float(np.max(np.abs(yerr)))), 2)})
    return res


async def on_px4(procs: Children) -> dict:
    from sim_bridge.px4_sitl import Px4Sitl

    with procs.own(Px4Sitl()) as sitl:
        p = (await asyncio.to_thread(sitl.start, 1))[0]
        s = await open_session(Target(("127.0.0.1", p.api_local), None, p.system_id))
        try:
            return await fly(s)
        finally:
            s.api.close()


async def on_emulator() -> dict:
    from sim_bridge.ports import PortPlan, consecutive_free_udp_ports
    from sim_bridge.runner import RunnerConfig, SimRunner
    from sim_bridge.scenario import resolve_scenario, with_vehicle_count

    cfg = RunnerConfig(scenario=with_vehicle_count(resolve_scenario("px4_sitl"), 1), speed=1.0,
                       ports=PortPlan(base_port=consecutive_free_udp_ports(1), gcs_port=0, local_port_base=0,
                                      gcs_local_port_base=0))
    async with SimRunner(cfg) as sim:
        s = await open_session(Target(sim.endpoint_addresses()[0]["offboard"], None, 1, 1.0))
        try:
            return await fly(s)
        finally:
            s.api.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--emulator", action="store_true", help="fly the emulator instead of PX4 SITL")
    ap.add_argument("--out", type=Path, help="write the raw recording (JSON)")
    ap.add_argument("--analyse", type=Path, help="only analyse a recording written by --out")
    args = ap.parse_args(argv)
    if args.analyse:
        rec = json.loads(args.analyse.read_text())
    else:
        with tool_run(bench=True) as procs:
            rec = asyncio.run(on_emulator() if args.emulator else on_px4(procs))
        if args.out:
            args.out.write_text(json.dumps(rec, separators=(",", ":")) + "\n")
    for row in analyse(rec):
        print(json.dumps(row))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

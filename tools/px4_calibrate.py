"""Velocity, yaw and climb step responses of real PX4 SITL vs the emulator (issue 9, calibration).

One scripted offboard flight (take-off, then velocity-NED + yaw setpoints at 20 Hz): north 2 m/s,
stop, east 5 m/s, stop, climb 1.5 m/s, stop, descend 1 m/s, stop, yaw +90°, yaw back, land. The
vehicle's own LOCAL_POSITION_NED / ATTITUDE (time_boot_ms) are recorded at 10 Hz per step.
``--cruise``: the cruise flight instead (east 8 m/s for 12 s, stop, north 4 m/s, a 90° turn to east
4 m/s, stop): speed at a car's pace, its braking tail, a corner. ``--ramp``: the ramp flight (east
0 → 8 m/s at 3 m/s², 8 s cruise, back to rest at 3 m/s²): a setpoint that follows a braking car.
``--cruise-ff``: the cruise flight with the drag fed forward (every setpoint carries the horizontal
acceleration 1.0 /s · v_sp, as the agent's ``control.drag_feedforward_1_s`` sends it). ``--top-speed``:
east 12 m/s (MPC_XY_VEL_MAX) held 15 s, then a stop — SIH's airframe tops out at ≈ 10 m/s level.

    # PX4 SITL -> sim_bridge/conformance/data/px4_step_responses.json (--cruise / --ramp / --cruise-ff:
    # px4_cruise_steps.json / px4_ramp_steps.json / px4_cruise_ff_steps.json / px4_top_speed_steps.json)
    .venv/bin/python tools/px4_calibrate.py --record [--cruise | --ramp | --cruise-ff | --top-speed]
    .venv/bin/python tools/px4_calibrate.py [--cruise | --ramp | --cruise-ff | --top-speed]  # vs the emulator
    .venv/bin/python tools/px4_calibrate.py --replay   # every recording through the model, offline

``--replay`` flies every recorded flight's setpoints through the emulator's vehicle model alone (no
MAVLink, no real time; :mod:`sim_bridge.conformance.replay`) and prints the RMS of the horizontal
velocity error against PX4's recording — the number the model's two fitted constants were chosen by —
and the yaw rate's against PX4's recorded yaw response (``tools/px4_yaw_response.py``), the yaw loop's.

``tests/integration/test_sim_calibration.py`` flies the same steps on the emulator (4× real time)
and asserts the metrics against the recorded PX4 values (:func:`sim_bridge.conformance.steps.step_metrics`).
Real time: holds ``$SWARM_CTL_BENCH_LOCK`` when set; interrupted, it stops PX4 (``tools/_procs.py``).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _procs import Children, tool_run  # noqa: E402

from sim_bridge.conformance.session import Target  # noqa: E402
from sim_bridge.conformance.steps import FLIGHTS, record_steps, record_steps_on_emulator  # noqa: E402


async def on_px4(procs: Children, steps, drag_ff_1_s: float = 0.0) -> dict:
    from sim_bridge.px4_sitl import Px4Sitl

    with procs.own(Px4Sitl()) as sitl:
        p = (await asyncio.to_thread(sitl.start, 1))[0]
        return await record_steps(Target(("127.0.0.1", p.api_local), None, p.system_id), steps, drag_ff_1_s)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--record", action="store_true", help="fly PX4 SITL and write the data file")
    ap.add_argument("--speed", type=float, default=2.0, help="emulator speed for the comparison")
    kind = ap.add_mutually_exclusive_group()
    kind.add_argument("--cruise", action="store_true",
                      help="the cruise flight (8 m/s, its stop, a 90° turn at 4 m/s) -> "
                      "px4_cruise_steps.json")
    kind.add_argument("--ramp", action="store_true",
                      help="the ramp flight (0 -> 8 m/s -> 0 at 3 m/s²) -> px4_ramp_steps.json")
    kind.add_argument("--cruise-ff", action="store_true",
                      help="the cruise flight with the drag fed forward (a_ff = 1.0 /s · v_sp) -> "
                      "px4_cruise_ff_steps.json")
    kind.add_argument("--top-speed", action="store_true",
                      help="east 12 m/s (MPC_XY_VEL_MAX) held 15 s, then a stop: the airframe's level top "
                      "speed -> px4_top_speed_steps.json")
    ap.add_argument("--replay", action="store_true",
                    help="every recorded flight through the vehicle model alone: velocity RMS error")
    args = ap.parse_args(argv)
    if args.replay:
        import json

        from sim_bridge.conformance.reference import YAW_RESPONSE_DATA_PATH
        from sim_bridge.conformance.replay import replay_all, replay_yaw_response, yaw_rate_rms_rad_s

        for name, rms in replay_all().items():
            print(f"{name:12s} horizontal velocity RMS error {rms:.3f} m/s")
        yaw = json.loads(YAW_RESPONSE_DATA_PATH.read_text())
        print(f"{'yaw':12s} yaw rate RMS error {yaw_rate_rms_rad_s(yaw, replay_yaw_response(yaw)):.3f} rad/s")
        return 0
    with tool_run(bench=True) as procs:
        return _run(args, procs)


def _run(args: argparse.Namespace, procs: Children) -> int:
    name = ("cruise" if args.cruise else "ramp" if args.ramp else "cruise_ff" if args.cruise_ff
            else "top_speed" if args.top_speed else "steps")
    steps, data, metrics, drag_ff = FLIGHTS[name]
    flag = "" if name == "steps" else f" --{name.replace('_', '-')}"
    if args.record:
        rec = asyncio.run(on_px4(procs, steps, drag_ff))
        rec["command"] = "python tools/px4_calibrate.py --record" + flag
        rec["metrics"] = metrics(rec)
        data.write_text(json.dumps(rec, separators=(",", ":")) + "\n")
        print(f"{sum(len(s['rows']) for s in rec['steps'])} samples -> {data}")
        return 0
    px4 = json.loads(data.read_text())
    emu = metrics(asyncio.run(record_steps_on_emulator(args.speed, steps, drag_ff)))
    print(f"{'metric':36s} {'PX4':>8s} {'emulator':>9s}")
    for k, v in px4["metrics"].items():
        print(f"{k:36s} {v:8.2f} {emu.get(k, math.nan):9.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

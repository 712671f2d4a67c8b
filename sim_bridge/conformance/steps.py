"""Calibration: velocity / yaw step responses (``tools/px4_calibrate.py`` records PX4's into
``sim_bridge/conformance/data/`` — one file per flight of :data:`FLIGHTS`; tests compare the emulator's)."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.conformance.reference import (
    CRUISE_FF_STEP_DATA_PATH,
    CRUISE_STEP_DATA_PATH,
    RAMP_STEP_DATA_PATH,
    STEP_DATA_PATH,
    TOP_SPEED_STEP_DATA_PATH,
)
from sim_bridge.conformance.session import Session, Target, open_session

M = mavlink2

#: (name, duration s, (vn, ve, vd), yaw offset from the start heading, rad)
STEPS = (
    ("hover", 2.0, (0.0, 0.0, 0.0), 0.0),
    ("north_2", 5.0, (2.0, 0.0, 0.0), 0.0),
    ("stop_north", 4.0, (0.0, 0.0, 0.0), 0.0),
    ("east_5", 5.0, (0.0, 5.0, 0.0), 0.0),
    ("stop_east", 5.0, (0.0, 0.0, 0.0), 0.0),
    ("climb_1_5", 3.0, (0.0, 0.0, -1.5), 0.0),
    ("stop_climb", 2.0, (0.0, 0.0, 0.0), 0.0),
    ("descend_1", 3.0, (0.0, 0.0, 1.0), 0.0),
    ("stop_descend", 2.0, (0.0, 0.0, 0.0), 0.0),
    ("yaw_plus_90", 4.0, (0.0, 0.0, 0.0), math.pi / 2),
    ("yaw_back", 4.0, (0.0, 0.0, 0.0), 0.0),
)
#: cruise speed, its braking tail and a 90° turn (the course suite's manoeuvres at a car's speed)
CRUISE_STEPS = (
    ("hover", 2.0, (0.0, 0.0, 0.0), 0.0),
    ("east_8", 12.0, (0.0, 8.0, 0.0), 0.0),
    ("stop_east8", 8.0, (0.0, 0.0, 0.0), 0.0),
    ("north_4", 8.0, (4.0, 0.0, 0.0), 0.0),
    ("turn_east4", 8.0, (0.0, 4.0, 0.0), 0.0),
    ("stop4", 6.0, (0.0, 0.0, 0.0), 0.0),
)


#: MPC_XY_VEL_MAX's 12 m/s held 15 s, then a stop: the airframe's level top speed (SIH's ≈ 10 m/s)
TOP_SPEED_STEPS = (
    ("hover", 2.0, (0.0, 0.0, 0.0), 0.0),
    ("east_12", 15.0, (0.0, 12.0, 0.0), 0.0),
    ("stop12", 8.0, (0.0, 0.0, 0.0), 0.0),
)


def ramp_steps(speed_m_s: float = 8.0, accel_m_s2: float = 3.0, cruise_s: float = 8.0,
               rest_s: float = 6.0, dt_s: float = 0.1) -> tuple:
    """East ``0 → speed_m_s`` at ``accel_m_s2`` (the setpoint raised every ``dt_s``), a cruise, the same
    ramp back to rest, a rest: how a setpoint that follows a braking car looks (the course suite's
    stop-and-go)."""
    n = math.ceil(speed_m_s / (accel_m_s2 * dt_s))
    dv = accel_m_s2 * dt_s
    up = tuple((f"up{k}", dt_s, (0.0, round(min(speed_m_s, dv * (k + 1)), 3), 0.0), 0.0) for k in range(n))
    down = tuple((f"down{k}", dt_s, (0.0, round(max(0.0, speed_m_s - dv * (k + 1)), 3), 0.0), 0.0)
                 for k in range(n))
    return (("hover", 2.0, (0.0, 0.0, 0.0), 0.0), *up, ("cruise", cruise_s, (0.0, speed_m_s, 0.0), 0.0),
            *down, ("rest", rest_s, (0.0, 0.0, 0.0), 0.0))


#: 0 → 8 m/s at 3 m/s², 8 s at 8 m/s, back to rest at 3 m/s², 6 s at rest
RAMP_STEPS = ramp_steps()


async def fly_steps(s: Session, steps=STEPS, drag_ff_1_s: float = 0.0) -> dict:
    """A calibration flight (``steps``: one of :data:`FLIGHTS`) on one vehicle; 10 Hz samples of each
    step in vehicle time. ``drag_ff_1_s`` > 0 sends the horizontal acceleration feed-forward
    ``drag_ff_1_s · v_sp`` with every setpoint (the agent's drag feed-forward)."""
    api = s.api
    await s.take_off_to_hold()
    yaw0 = api.last("ATTITUDE").yaw
    sp = {"v": (0.0, 0.0, 0.0), "yaw": yaw0}

    async def stream():
        while True:
            vn, ve, vd = sp["v"]
            acc = (drag_ff_1_s * vn, drag_ff_1_s * ve) if drag_ff_1_s > 0 else None
            api.setpoint_velocity(vn, ve, vd, sp["yaw"], acc)
            await s.sleep(0.05)

    task = asyncio.get_running_loop().create_task(stream())
    out: dict = {"yaw0_rad": yaw0, "drag_ff_1_s": drag_ff_1_s, "steps": []}
    try:
        await asyncio.sleep(0.2)
        for _ in range(5):  # confirm from HEARTBEAT, retry (a loaded machine can lose a command)
            await s.set_mode(6, 0)
            if await api.wait_mode(6, 0, s.wall(2.0)) is not None:
                break
        else:
            raise TimeoutError("OFFBOARD never confirmed")
        for name, dur, v, dyaw in steps:
            sp["v"], sp["yaw"] = v, yaw0 + dyaw
            lp0 = api.last("LOCAL_POSITION_NED")
            rows = []
            t_end = lp0.time_boot_ms + dur * 1000
            next_ms = lp0.time_boot_ms
            # a gap in the stream (a stalled process: a loaded machine, a garbage-collector pass) must not
            # end the step early: wait on to the step's end in vehicle time, for at most 5 s more than
            # the step lasts; a gap across the end is closed by the first sample after it (the setpoint
            # is still this step's until the loop moves on); a recording that still stops short is refused
            deadline = api.now() + s.wall(dur) + 5.0
            while api.now() < deadline:
                lp = await api.wait_type("LOCAL_POSITION_NED", s.wall(1.0))
                if lp is None:
                    continue
                over = lp.time_boot_ms > t_end
                if over and rows and rows[-1][0] >= dur - 0.15:
                    break
                if lp.time_boot_ms >= next_ms or over:
                    att = api.last("ATTITUDE")
                    rows.append(
                        [
                            round((lp.time_boot_ms - lp0.time_boot_ms) / 1000, 2),
                            round(lp.x - lp0.x, 3),
                            round(lp.y - lp0.y, 3),
                            round(lp.z - lp0.z, 3),
                            round(lp.vx, 3),
                            round(lp.vy, 3),
                            round(lp.vz, 3),
                            round(math.remainder(att.yaw - yaw0, 2 * math.pi), 4),
                        ]
                    )
                    next_ms += 100
                if over:
                    break
            if not rows or rows[-1][0] < dur - 0.3:
                raise TimeoutError(f"step {name!r}: LOCAL_POSITION_NED recorded only to "
                                   f"{rows[-1][0] if rows else 0.0:.1f} s of {dur:g} s")
            out["steps"].append(
                {"name": name, "duration_s": dur, "sp_vel_ned_m_s": v, "sp_dyaw_rad": dyaw, "rows": rows}
            )
            gaps = [b[0] - a[0] for a, b in zip(rows, rows[1:], strict=False)]
            out["max_gap_s"] = max([out.get("max_gap_s", 0.0), *gaps])
    finally:
        task.cancel()
    await s.set_mode(4, 3)
    await s.command(M.MAV_CMD_NAV_LAND, [0, 0, 0, math.nan, math.nan, math.nan, math.nan])
    await api.wait(
        lambda m: (
            m.get_type() == "HEARTBEAT"
            and m.get_srcComponent() == 1
            and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        ),
        s.wall(30.0),
    )
    return out


def step_metrics(rec: dict) -> dict[str, float]:
    """Per step: speed along the setpoint at 1/2/3 s and at the end, distance at the end; yaw error."""
    out: dict[str, float] = {}
    for st in rec["steps"]:
        rows, name, v = st["rows"], st["name"], st["sp_vel_ned_m_s"]
        if not rows:
            continue

        def at(t: float, rows=rows):
            return min(rows, key=lambda row: abs(row[0] - t))

        mag = math.hypot(*v)
        u = [c / mag for c in v] if mag > 0 else None
        for t in (1.0, 2.0, 3.0, st["duration_s"]):
            r = at(t)
            if u is not None:
                out[f"{name}.speed_{t:g}s"] = round(u[0] * r[4] + u[1] * r[5] + u[2] * r[6], 2)
            else:
                out[f"{name}.speed_{t:g}s"] = round(math.hypot(r[4], r[5], r[6]), 2)
            if st["sp_dyaw_rad"] or name == "yaw_back":
                out[f"{name}.yaw_err_{t:g}s_deg"] = round(
                    math.degrees(abs(math.remainder(r[7] - st["sp_dyaw_rad"], 2 * math.pi))), 1
                )
        r = rows[-1]
        out[f"{name}.dist_m"] = round(math.hypot(r[1], r[2], r[3]), 2)
    return out


async def record_steps(target: Target, steps=STEPS, drag_ff_1_s: float = 0.0) -> dict:
    s = await open_session(target)
    try:
        return await fly_steps(s, steps, drag_ff_1_s)
    finally:
        s.api.close()
        if s.gcs is not None:
            s.gcs.close()


async def record_steps_on_emulator(speed: float = 1.0, steps=STEPS, drag_ff_1_s: float = 0.0) -> dict:
    """:func:`record_steps` on one freshly started emulated vehicle (PX4 SITL's default scenario)."""
    from sim_bridge.ports import PortPlan, consecutive_free_udp_ports
    from sim_bridge.runner import RunnerConfig, SimRunner
    from sim_bridge.scenario import resolve_scenario, with_vehicle_count

    cfg = RunnerConfig(
        scenario=with_vehicle_count(resolve_scenario("px4_sitl"), 1),
        speed=speed,
        ports=PortPlan(base_port=consecutive_free_udp_ports(1), gcs_port=0, local_port_base=0,
                       gcs_local_port_base=0),
    )
    async with SimRunner(cfg) as sim:
        return await record_steps(Target(sim.endpoint_addresses()[0]["offboard"], None, 1, speed), steps,
                                  drag_ff_1_s)


RAMP_TIMES_S = (1.0, 2.0, 3.0, 5.0, 8.0, 10.5, 12.0, 13.5, 15.0, 18.0)


def ramp_metrics(rec: dict, times_s=RAMP_TIMES_S) -> dict[str, float]:
    """A ramp flight's horizontal speed at ``times_s`` from the first ramp step (the steps' rows joined
    into one series)."""
    series: list[tuple[float, float]] = []
    t0 = 0.0
    for st in rec["steps"]:
        if st["name"] == "hover":
            continue
        series += [(t0 + row[0], math.hypot(row[4], row[5])) for row in st["rows"]]
        t0 += st["duration_s"]
    if not series:
        return {}
    return {f"ramp.speed_{t:g}s": round(min(series, key=lambda p: abs(p[0] - t))[1], 2) for t in times_s}


class Flight(NamedTuple):
    """A calibration flight: its steps, PX4's recording of them, and the metrics compared."""

    steps: tuple
    px4_data: Path
    metrics: Callable[[dict], dict[str, float]]
    #: the acceleration feed-forward sent with every setpoint, a_ff = drag_ff_1_s · v_sp (0 = none)
    drag_ff_1_s: float = 0.0


#: the calibration flights by name (``tools/px4_calibrate.py [--cruise | --ramp | --cruise-ff |
#: --top-speed]``; each is a test of tests/integration/test_sim_calibration.py)
FLIGHTS = {
    "steps": Flight(STEPS, STEP_DATA_PATH, step_metrics),
    "cruise": Flight(CRUISE_STEPS, CRUISE_STEP_DATA_PATH, step_metrics),
    "ramp": Flight(RAMP_STEPS, RAMP_STEP_DATA_PATH, ramp_metrics),
    "cruise_ff": Flight(CRUISE_STEPS, CRUISE_FF_STEP_DATA_PATH, step_metrics, 1.0),
    "top_speed": Flight(TOP_SPEED_STEPS, TOP_SPEED_STEP_DATA_PATH, step_metrics),
}

"""Replay a recorded PX4 SITL calibration flight through the emulator's vehicle model, offline.

The flight's velocity setpoints (and the drag feed-forward it carried) drive one airborne
:class:`~sim_bridge.world.dynamics.Fleet` vehicle in OFFBOARD at the emulator's physics rate, with
no MAVLink and no real time; the result is a recording in the format of
:func:`sim_bridge.conformance.steps.fly_steps` (rows every 0.1 s of each step), so the flight's own
metrics apply. :func:`horizontal_rms_m_s` compares it with PX4's recording sample by sample: the
RMS of the horizontal velocity error over every sample of every step, the number the model's two
fitted constants (``latency_s``, ``rate_tau_s``) were chosen by (docs/SIM.md "Kinematic model").
Vertical steps and yaw are replayed (their setpoints are sent) but not compared here.
"""

from __future__ import annotations

import json
import math

import numpy as np

from sim_bridge.conformance.steps import FLIGHTS
from sim_bridge.world.dynamics import Fleet, ResponseModel

SAMPLE_S = 0.1


def replay_flight(flight: str, response: ResponseModel | None = None, physics_hz: float = 50.0) -> dict:
    """The calibration flight ``flight`` (a key of :data:`FLIGHTS`) flown by the model (module doc)."""
    steps, _, _, drag_ff = FLIGHTS[flight]
    f = Fleet(np.array([[0.0, 0.0, -10.0]]), np.zeros(1), response=response)
    f.on_ground[:] = False
    f.motors_on[:] = True
    f.sp_shaped_xy[:] = False  # OFFBOARD
    f.sp_pos_ned_m[:] = np.nan
    dt = 1.0 / physics_hz
    per_sample = max(1, round(SAMPLE_S / dt))
    rec: dict = {"steps": [], "physics_hz": physics_hz}
    for name, dur, v, dyaw in steps:
        f.sp_vel_ned_m_s[0] = v
        f.sp_acc_ned_m_s2[0] = (drag_ff * v[0], drag_ff * v[1], math.nan) if drag_ff > 0 else math.nan
        f.sp_yaw_rad[0] = dyaw
        p0 = f.pos_ned_m[0].copy()
        rows = [[0.0, 0.0, 0.0, 0.0, *map(float, f.vel_ned_m_s[0]), float(f.yaw_rad[0])]]
        for k in range(1, int(round(dur / dt)) + 1):
            f.step(dt)
            if k % per_sample == 0:
                d = f.pos_ned_m[0] - p0
                rows.append([round(k * dt, 2), *map(float, d), *map(float, f.vel_ned_m_s[0]),
                             float(f.yaw_rad[0])])
        rec["steps"].append({"name": name, "duration_s": dur, "sp_vel_ned_m_s": list(v), "sp_dyaw_rad": dyaw,
                             "rows": rows})
    return rec


def horizontal_rms_m_s(px4: dict, model: dict) -> float:
    """RMS of ``‖v_xy,PX4 − v_xy,model‖`` over the samples both recordings have (matched by step and
    time to 0.1 s)."""
    err = []
    for sp, sm in zip(px4["steps"], model["steps"], strict=True):
        at = {round(r[0], 1): r for r in sm["rows"]}
        for r in sp["rows"]:
            m = at.get(round(r[0], 1))
            if m is not None:
                err.append(math.hypot(r[4] - m[4], r[5] - m[5]))
    if not err:
        raise ValueError("the recordings share no sample")
    return float(np.sqrt(np.mean(np.square(err))))


def replay_all(response: ResponseModel | None = None) -> dict[str, float]:
    """:func:`horizontal_rms_m_s` of every calibration flight, by name."""
    return {name: horizontal_rms_m_s(json.loads(fl.px4_data.read_text()), replay_flight(name, response))
            for name, fl in FLIGHTS.items()}

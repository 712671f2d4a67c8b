"""Replay a recorded PX4 SITL calibration flight through the emulator's vehicle model, offline.

The flight's velocity setpoints (and the drag feed-forward it carried) drive one airborne
:class:`~sim_bridge.world.dynamics.Fleet` vehicle in OFFBOARD at the emulator's physics rate, with
no MAVLink and no real time; the result is a recording in the format of
:func:`sim_bridge.conformance.steps.fly_steps` (rows every 0.1 s of each step), so the flight's own
metrics apply. :func:`horizontal_rms_m_s` compares it with PX4's recording sample by sample: the
RMS of the horizontal velocity error over every sample of every step, the number the model's two
fitted constants (``latency_s``, ``rate_tau_s``) were chosen by (docs/SIM.md "Kinematic model").
Vertical steps and yaw are replayed (their setpoints are sent) but not compared here.

:func:`replay_yaw_response` does the same for PX4's recorded yaw response (``tools/px4_yaw_response.py``):
its yaw-rate and yaw-angle setpoints through the model's yaw loop, compared by
:func:`yaw_rate_rms_rad_s` — the number the yaw loop's constants were fitted by.
"""

from __future__ import annotations

import json
import math

import numpy as np

from sim_bridge.conformance.steps import FLIGHTS
from sim_bridge.world.dynamics import Fleet, ResponseModel

SAMPLE_S = 0.1
#: OFFBOARD's yaw-rate limit: MC_YAWRATE_MAX (PX4's default 200 °/s; the commander sets it in OFFBOARD)
OFFBOARD_YAW_RATE_MAX_RAD_S = math.radians(200.0)


def _offboard_vehicle(response: ResponseModel | None) -> Fleet:
    """One airborne vehicle in OFFBOARD (setpoints flown as they come, MC_YAWRATE_MAX), no position term."""
    f = Fleet(np.array([[0.0, 0.0, -10.0]]), np.zeros(1), response=response)
    f.on_ground[:] = False
    f.motors_on[:] = True
    f.sp_shaped_xy[:] = False
    f.max_yaw_rate_rad_s[:] = OFFBOARD_YAW_RATE_MAX_RAD_S
    f.sp_pos_ned_m[:] = np.nan
    return f


def replay_flight(flight: str, response: ResponseModel | None = None, physics_hz: float = 50.0) -> dict:
    """The calibration flight ``flight`` (a key of :data:`FLIGHTS`) flown by the model (module doc)."""
    steps, _, _, drag_ff = FLIGHTS[flight]
    f = _offboard_vehicle(response)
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


#: type masks of the yaw-response flight that carry a yaw angle / a yaw rate (tools/px4_yaw_response.py)
_YAW_ANGLE_MASKS = (0x01C7, 0x09C7)
_YAW_RATE_MASKS = (0x05C7, 0x01C7)


def replay_yaw_response(px4: dict, response: ResponseModel | None = None,
                        physics_hz: float = 50.0) -> list[np.ndarray]:
    """Per segment of PX4's yaw-response recording, the model's yaw rate (rad/s) at the recording's
    samples, one hovering vehicle in OFFBOARD fed the segment's setpoints as they were at each sample."""
    out = []
    dt = 1.0 / physics_hz
    for seg in px4["segments"]:
        rows = seg["rows"]
        t_s = (np.array([r[1] for r in rows], float) - rows[0][1]) / 1000.0
        f = _offboard_vehicle(response)
        angle, rate = seg["mask"] in _YAW_ANGLE_MASKS, seg["mask"] in _YAW_RATE_MASKS
        n = int(t_s[-1] / dt) + 1
        flown = np.empty(n)
        for k in range(n):
            j = min(int(np.searchsorted(t_s, k * dt)), len(rows) - 1)
            f.sp_yaw_rad[0] = rows[j][4] if angle else math.nan
            f.sp_yaw_rate_rad_s[0] = rows[j][5] if rate else 0.0
            f.step(dt)
            flown[k] = f.yaw_rate_rad_s[0]
        out.append(np.interp(t_s, np.arange(n) * dt, flown))
    return out


def yaw_rate_rms_rad_s(px4: dict, model: list[np.ndarray]) -> float:
    """RMS of ``ψ̇_PX4 − ψ̇_model`` over every sample of every segment."""
    err = np.concatenate([m - np.array([r[3] for r in seg["rows"]], float)
                          for seg, m in zip(px4["segments"], model, strict=True)])
    return float(np.sqrt(np.mean(np.square(err))))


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

"""The emulator's velocity, climb and yaw step responses match real PX4 SITL's recorded ones.

``sim_bridge/conformance/data/px4_step_responses.json`` was recorded on PX4 SITL by ``tools/px4_calibrate.py
--record`` (one offboard flight: north 2 m/s, stop, east 5 m/s, stop, climb 1.5 m/s, stop, descend
1 m/s, stop, yaw +90°, yaw back); here the same flight runs on the emulator at 2× real time
(metrics in the vehicle's own time) and every metric must be within tolerance of PX4's.
"""

from __future__ import annotations

import asyncio
import json

import pytest

from sim_bridge.conformance.reference import STEP_DATA_PATH
from sim_bridge.conformance.steps import record_steps_on_emulator, step_metrics

#: a timing measurement (response 1 s after each step): it needs the machine to itself — in the parallel
#: part of `make test` one step started 1 s late once (east 5 m/s: 0.0 m/s at 1 s, PX4 3.1)
pytestmark = pytest.mark.realtime
PX4 = json.loads(STEP_DATA_PATH.read_text())
#: not modelled (docs/SIM.md): PX4's slow braking tail (0.2–0.6 m/s for seconds after a stop) and its
#: hover drift (≈ 0.1 m/s); the emulator stops within ≈ 2 s and hovers still. Since the emulator brakes
#: at PX4's 5 m/s² (MPC_ACC_HOR_MAX) the tail shows 1 s after the 5 m/s stop too (PX4 1.13 m/s, the
#: emulator 0.71; at 3 m/s² the missing tail had been hidden by braking too softly)
KNOWN_DIFFERENT = (
    "hover.",
    "stop_east.speed_1",
    "stop_east.dist",
    "stop_north.speed_2",
    "stop_north.speed_3",
    "stop_north.speed_4",
    "stop_north.dist",
    "stop_east.speed_2",
    "stop_east.speed_3",
    "stop_east.speed_5",
    "stop_climb.speed_2",
    "stop_climb.speed_3",
    "stop_descend.dist",
    "yaw_plus_90.speed",
    "yaw_plus_90.dist",
    "yaw_back.speed",
    "yaw_back.dist",
)


def tolerance(name: str, px4: float) -> float:
    if "yaw_err" in name:
        return 12.0  # degrees
    if name.endswith("dist_m"):
        return max(0.6, 0.25 * abs(px4))
    return max(0.35, 0.2 * abs(px4))  # m/s


@pytest.mark.timeout(120)
def test_step_responses_match_px4():
    emu = step_metrics(asyncio.run(asyncio.wait_for(record_steps_on_emulator(2.0), 100)))
    bad = {
        k: (v, emu.get(k))
        for k, v in PX4["metrics"].items()
        if not k.startswith(KNOWN_DIFFERENT) and (emu.get(k) is None or abs(emu[k] - v) > tolerance(k, v))
    }
    assert not bad, f"metric: (PX4, emulator) {bad}"
    assert len([k for k in PX4["metrics"] if not k.startswith(KNOWN_DIFFERENT)]) >= 30

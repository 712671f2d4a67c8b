"""The emulator's velocity, climb and yaw step responses match real PX4 SITL's recorded ones.

``sim_bridge/conformance/data/px4_step_responses.json`` was recorded on PX4 SITL by ``tools/px4_calibrate.py
--record`` (one offboard flight: north 2 m/s, stop, east 5 m/s, stop, climb 1.5 m/s, stop, descend
1 m/s, stop, yaw +90°, yaw back), ``px4_cruise_steps.json`` by ``--record --cruise`` (east 8 m/s
for 12 s, stop, north 4 m/s, a 90° turn to east 4 m/s, stop), ``px4_ramp_steps.json`` by ``--record --ramp``
(0 → 8 m/s → 0 at 3 m/s²), ``px4_cruise_ff_steps.json`` by ``--record --cruise-ff`` (the cruise
flight with the drag fed forward, a_ff = 1.0 /s · v_sp), ``px4_top_speed_steps.json`` by ``--record
--top-speed`` (east 12 m/s held 15 s, stop); here the same flights run on the
emulator at 2× real time (metrics in the vehicle's own time) and every metric must be within
tolerance of PX4's.
"""

from __future__ import annotations

import asyncio
import json

import pytest

from sim_bridge.conformance.steps import FLIGHTS, record_steps_on_emulator

#: a timing measurement (response 1 s after each step): it needs the machine to itself — in the parallel
#: part of `make test` one step started 1 s late once (east 5 m/s: 0.0 m/s at 1 s, PX4 3.1)
pytestmark = pytest.mark.realtime
PX4 = json.loads(FLIGHTS["steps"].px4_data.read_text())
PX4_CRUISE = json.loads(FLIGHTS["cruise"].px4_data.read_text())
PX4_RAMP = json.loads(FLIGHTS["ramp"].px4_data.read_text())
PX4_CRUISE_FF = json.loads(FLIGHTS["cruise_ff"].px4_data.read_text())
PX4_TOP_SPEED = json.loads(FLIGHTS["top_speed"].px4_data.read_text())
#: not modelled (docs/SIM.md): PX4's hover drift (≈ 0.1 m/s); the emulator hovers still. PX4's distance
#: after the 5 m/s stop (3.5 m) is less than its own reported velocity integrates to (≈ 4.3 m: its
#: position estimate lags its velocity estimate); the emulator matches the speeds and so the 4.3 m
KNOWN_DIFFERENT = (
    "hover.",
    "stop_east.dist",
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


#: with the drag fed forward, PX4's reported position does not follow its own velocity after the stop from
#: 8 m/s: it flies back at 0.3–0.6 m/s for 5 s yet its position stays within 0.6 m (5.05 m at the end),
#: where the emulator's position integrates its velocity (2.4 m); and 1 s after that stop PX4 is at
#: 1.11 m/s, the emulator 0.6–0.7 (its tilt swings back a few hundredths of a second sooner)
KNOWN_DIFFERENT_FF = ("stop_east8.speed_1", "stop_east8.dist", "stop4.dist")


#: a recording with a hole longer than this (vehicle s; samples every 0.1 s) measured a stalled test
#: process, not the emulator (in CI, 0.7–2.7 s holes twice, from GC passes over the probe client's
#: then unbounded log: probe_client.LOG_MAX)
MAX_GAP_S = 0.35


def mismatches(flight: str, px4: dict, known: tuple[str, ...] = ()) -> dict:
    """The flight on the emulator (2× real time): each metric outside :func:`tolerance` of PX4's,
    ``{metric: (PX4, emulator)}`` (those of :data:`KNOWN_DIFFERENT` and ``known`` left out). A
    recording with a hole (:data:`MAX_GAP_S`) is flown once more; a second one fails the test."""
    steps, _, metrics, drag_ff = FLIGHTS[flight]
    for _ in range(2):
        rec = asyncio.run(asyncio.wait_for(record_steps_on_emulator(2.0, steps, drag_ff), 100))
        if rec["max_gap_s"] <= MAX_GAP_S:
            break
        print(f"{flight}: the recording has a {rec['max_gap_s']:.2f} s hole (a stalled machine): again")
    assert rec["max_gap_s"] <= MAX_GAP_S, f"{flight}: a {rec['max_gap_s']:.2f} s hole in the recording"
    emu = metrics(rec)
    return {
        k: (v, emu.get(k))
        for k, v in px4["metrics"].items()
        if not k.startswith(KNOWN_DIFFERENT + known)
        and (emu.get(k) is None or abs(emu[k] - v) > tolerance(k, v))
    }


@pytest.mark.timeout(240)
def test_step_responses_match_px4():
    bad = mismatches("steps", PX4)
    assert not bad, f"metric: (PX4, emulator) {bad}"
    assert len([k for k in PX4["metrics"] if not k.startswith(KNOWN_DIFFERENT)]) >= 30


@pytest.mark.timeout(240)
def test_cruise_braking_and_turn_match_px4():
    bad = mismatches("cruise", PX4_CRUISE)
    assert not bad, f"metric: (PX4, emulator) {bad}"
    assert len([k for k in PX4_CRUISE["metrics"] if not k.startswith(KNOWN_DIFFERENT)]) >= 24


@pytest.mark.timeout(240)
def test_a_ramping_setpoint_matches_px4():
    bad = mismatches("ramp", PX4_RAMP)
    assert not bad, f"metric: (PX4, emulator) {bad}"
    assert len(PX4_RAMP["metrics"]) == 10


@pytest.mark.timeout(240)
def test_the_drag_feed_forward_matches_px4():
    """PX4 adds a setpoint's acceleration to its velocity loop's output; fed the drag it reaches 8 m/s
    in ≈ 2 s instead of trailing by 0.5 m/s after 12 s — the emulator's feed-forward model must match."""
    bad = mismatches("cruise_ff", PX4_CRUISE_FF, KNOWN_DIFFERENT_FF)
    assert not bad, f"metric: (PX4, emulator) {bad}"
    compared = [k for k in PX4_CRUISE_FF["metrics"] if not k.startswith(KNOWN_DIFFERENT + KNOWN_DIFFERENT_FF)]
    assert len(compared) >= 20
    # and the feed-forward is what made the difference: PX4 without it is ≥ 1.5 m/s slower at 2 s
    assert PX4_CRUISE_FF["metrics"]["east_8.speed_2s"] > PX4_CRUISE["metrics"]["east_8.speed_2s"] + 1.5


@pytest.mark.timeout(240)
def test_the_level_top_speed_and_the_stop_from_it_match_px4():
    """An east 12 m/s setpoint (MPC_XY_VEL_MAX) held 15 s: SIH's quadx levels off at ≈ 10 m/s, its 45°
    tilt against its drag (PX4: 9.96 m/s), then stops from there."""
    bad = mismatches("top_speed", PX4_TOP_SPEED)
    assert not bad, f"metric: (PX4, emulator) {bad}"
    assert len([k for k in PX4_TOP_SPEED["metrics"] if not k.startswith(KNOWN_DIFFERENT)]) >= 10
    assert PX4_TOP_SPEED["metrics"]["east_12.speed_15s"] < 10.5

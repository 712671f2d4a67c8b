"""The emulator's vehicle model against every recorded PX4 SITL calibration flight, offline
(sim_bridge.conformance.replay): the flights' own setpoints through the model, sample by sample."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from sim_bridge.conformance.replay import horizontal_rms_m_s, replay_all, replay_flight
from sim_bridge.conformance.steps import FLIGHTS
from sim_bridge.world.dynamics import ResponseModel


@pytest.fixture(scope="module")
def base_rms() -> dict[str, float]:
    """The model's defaults replayed against every recording (once for the module: ≈ 3 s)."""
    return replay_all()


def test_the_model_follows_every_recorded_px4_flight(base_rms):
    """Replayed, the horizontal velocity is within 0.25 m/s RMS of PX4 SITL's on every flight (measured
    0.11 / 0.16 / 0.22 / 0.17 / 0.23: steps, cruise, ramp, the drag fed forward, top speed)."""
    rms = base_rms
    assert set(rms) == set(FLIGHTS)
    assert max(rms.values()) < 0.25, rms


def test_the_fit_is_not_free_a_wrong_drag_or_no_latency_is_worse(base_rms):
    """The model's numbers are PX4's and SIH's; the replay can tell them apart: SIH's drag halved, or
    the latency dropped, follows PX4's recordings worse."""
    base = base_rms
    half_drag = replay_all(ResponseModel(drag_1_s=0.5))
    assert half_drag["top_speed"] > 2 * base["top_speed"] and half_drag["cruise"] > base["cruise"]
    no_latency = replay_all(dataclasses.replace(ResponseModel(), latency_s=0.0))
    assert sum(no_latency.values()) > sum(base.values())


def test_a_replay_is_a_recording_of_the_flight(base_rms):
    rec = replay_flight("top_speed")
    assert [s["name"] for s in rec["steps"]] == [s[0] for s in FLIGHTS["top_speed"].steps]
    m = FLIGHTS["top_speed"].metrics(rec)
    assert 9.5 < m["east_12.speed_15s"] <= 9.81  # g·tan 45° / 1.0 /s = 9.807 (PX4 SITL 9.96)
    px4 = json.loads(FLIGHTS["top_speed"].px4_data.read_text())
    assert horizontal_rms_m_s(px4, rec) == pytest.approx(base_rms["top_speed"])
    with pytest.raises(ValueError):
        horizontal_rms_m_s(px4, {"steps": [{**s, "rows": []} for s in rec["steps"]]})


def test_the_yaw_loop_follows_px4s_recorded_yaw_response():
    """PX4's yaw-rate steps and sines and its yaw angle with and without the rate fed forward, replayed
    through the model's yaw loop: within 0.04 rad/s RMS of PX4's yaw rate (measured 0.030); the yaw
    flown as commanded, at once (the model before the yaw loop), is 8× further off (0.25)."""
    from sim_bridge.conformance.reference import YAW_RESPONSE_DATA_PATH
    from sim_bridge.conformance.replay import replay_yaw_response, yaw_rate_rms_rad_s

    px4 = json.loads(YAW_RESPONSE_DATA_PATH.read_text())
    assert yaw_rate_rms_rad_s(px4, replay_yaw_response(px4)) < 0.04
    instant = ResponseModel(kp_yaw_1_s=2.8, yaw_rate_tau_s=1e-6, yaw_latency_s=0.0, yaw_heading_lag_s=0.0)
    assert yaw_rate_rms_rad_s(px4, replay_yaw_response(px4, instant)) > 0.15


@pytest.mark.parametrize("flight", ["cruise", "cruise_ff"])
def test_the_heading_swings_in_a_turn_at_cruise_as_on_px4(flight):
    """A 90° turn at 4 m/s (north to east, the yaw angle held): PX4 tilts along the shortest arc and
    its heading swings ±0.09 rad (±0.14 with the drag fed forward) before its yaw loop takes it back.
    Replayed — nothing in the model fitted to it — the swing's peaks are within 25 % of PX4's and the
    heading within 0.025 rad RMS over the turn's first 4 s (measured 0.014 / 0.019)."""
    rec = replay_flight(flight)
    px4 = json.loads(FLIGHTS[flight].px4_data.read_text())
    step = [s for s in px4["steps"] if s["name"] == "turn_east4"][0]
    model = {round(r[0], 1): r[7] for r in [s for s in rec["steps"] if s["name"] == "turn_east4"][0]["rows"]}
    pairs = [(r[7], model[round(r[0], 1)]) for r in step["rows"] if r[0] <= 4.0 and round(r[0], 1) in model]
    p, m = np.array(pairs).T
    assert len(p) > 35
    assert abs(m.max() - p.max()) < 0.25 * p.max() and abs(m.min() - p.min()) < 0.25 * -p.min()
    assert float(np.sqrt(np.mean((m - p) ** 2))) < 0.025

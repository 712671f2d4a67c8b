"""The emulator's vehicle model against every recorded PX4 SITL calibration flight, offline
(sim_bridge.conformance.replay): the flights' own setpoints through the model, sample by sample."""

from __future__ import annotations

import dataclasses
import json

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

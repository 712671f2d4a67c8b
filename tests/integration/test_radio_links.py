"""Three UAVs from the ground track a moving target through radio-grade links: 15 % of the packets
lost each way and 80 ± 40 ms of delay (so packets reorder) on every vehicle link of the emulator
(``sim-bridge run --radio``), judged from the emulator's unimpaired GCS link; ``mission stop``
lands all. Real time (the radio's delays are wall-clock), so it runs alone (``realtime``)."""

from __future__ import annotations

import pytest

from tests.integration.px4_flight import FlightPlan, flown, judged, lifecycle_problems

pytestmark = [pytest.mark.timeout(400), pytest.mark.realtime]

RADIO = "loss=0.15,delay_ms=80,jitter_ms=40"
PLAN = FlightPlan(backend="emulator", mount="gimbal", radio=RADIO, track_s=45.0, judge_s=15.0, lost_s=0.0)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    yield from flown(PLAN, tmp_path_factory.mktemp("radio"))


def test_a_lossy_delayed_swarm_arms_flies_offboard_and_lands_on_stop(flight):
    assert lifecycle_problems(flight) == [], flight.tail()
    log = (flight.work / "mission.log").read_text(errors="replace")
    assert "lost (nothing from it" not in log, "a spurious link-lost at 15 % loss"


def test_tracking_through_the_radio(flight):
    res = judged(flight)
    print(f"radio {RADIO}: centring p95 {res.centring_p95:.3f} (worst vehicle {res.centring_worst_p95:.3f}), "
          f"range error p95 {res.range_err_p95_m:.1f} m, coverage {100 * res.coverage_fraction:.0f} %")
    assert res.centring_p95 < 0.05
    assert res.range_err_p95_m < 10.0
    assert res.coverage_fraction >= 0.95

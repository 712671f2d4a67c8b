"""Real PX4 SITL over a serial line: PX4's own mavlink module on one end of a pty cable, the agent's
``serial://`` endpoint on the other — as a companion computer wired to a flight controller's TELEM port.

Two vehicles in one flight (2 PX4 + the camera bridge + the agents ≈ 1 core): vehicle 1 on a
921600-baud line (``mavlink start -d … -b 921600 -r 80000``), vehicle 2 at a **telemetry radio's
budget** (``-b 57600 -r 5760``, the line paced to 5760 B/s), where PX4 scales its streams down to fit
and the agent must stop what it does not read so that its control loop still gets fresh position and
attitude. arm → take off → OFFBOARD → track a figure-eight target → ``mission stop`` → landed and
disarmed, judged from PX4's own GCS telemetry (never the agents' logs). Runs alone (``realtime``);
skipped, with the reason, without PX4 SITL.
"""

from __future__ import annotations

import pytest

from sim_bridge.px4_sitl import px4_sitl_missing_reason
from tests.integration.px4_flight import FlightPlan, flown, judged, lifecycle_problems

_MISSING = px4_sitl_missing_reason()
pytestmark = [pytest.mark.skipif(_MISSING is not None, reason=f"real PX4 SITL not available: {_MISSING}"),
              pytest.mark.timeout(400), pytest.mark.realtime]

PLAN = FlightPlan(mount="fixed", homes_ne_m=((0.0, 0.0), (45.0, 0.0)), links=("serial", "radio"),
                  track_s=48.0, judge_s=15.0, lost_s=0.0)  # form-up ≈ 30 s from the target start


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    yield from flown(PLAN, tmp_path_factory.mktemp("px4-serial"))


def test_both_serial_links_arm_take_off_offboard_and_land(flight):
    assert set(flight.serial_urls) == {1, 2}
    assert all(u.startswith("serial:///dev/pts/") for u in flight.serial_urls.values())
    assert lifecycle_problems(flight) == [], flight.tail()


def test_tracking_over_serial_and_over_a_radio_budget(flight):
    res = judged(flight)
    print(f"serial + radio: centring p95 {res.centring_p95:.3f} "
          f"(worst vehicle {res.centring_worst_p95:.3f}), "
          f"range error p95 {res.range_err_p95_m:.1f} m, in view {res.in_view_fraction:.2f}")
    why = flight.health()
    assert res.in_view_fraction >= 0.95, why
    assert res.centring_worst_p95 <= 0.05, why
    assert res.range_err_p95_m <= 10.0, why

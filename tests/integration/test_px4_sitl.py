"""Real PX4 SITL (SIH): 3 vehicles, the camera bridge and the agents fly a whole mission.

arm → take-off → OFFBOARD → track a figure-eight target (A = 50 m, 60 s lap, ≤ 7.4 m/s, starting
≈ 26 m from the vehicles) → every camera occluded (lost target) → ``mission stop`` → landed +
disarmed, judged from **PX4's own telemetry** on its GCS links (the judge's recorder; the target's
ground truth from the bridge), never from the agents' logs.  Both camera mounts: ``fixed`` on
default PX4 (no gimbal: the bridge's levelled camera at −30° along the heading) and ``gimbal``
(MNT_MODE_IN=4 MNT_MODE_OUT=2: the bridge is PX4's MAVLink gimbal device).  The two flights run one
after the other (fresh PX4 instances each, every vehicle with its own home) in one module-scoped
fixture, asserted by several tests.  One flight is 3 PX4 + 3 agents + bridge + recorder ≈ 1.2 cores
(measured); two at once starved this 2-core machine (PX4 sensor timeouts, centring 0.08), so they
never overlap, and ``make test`` runs this module alone (marker ``realtime``) after the parallel
part of the suite.  Skipped, with the reason, without PX4 SITL.
"""

from __future__ import annotations

import pytest

from sim_bridge.px4_sitl import px4_sitl_missing_reason
from tests.integration.px4_flight import (
    FlightPlan,
    Px4Flight,
    judged,
    lifecycle_problems,
    lost_target_max_distance_m,
    min_separation_m,
)

_MISSING = px4_sitl_missing_reason()
pytestmark = [pytest.mark.skipif(_MISSING is not None, reason=f"real PX4 SITL not available: {_MISSING}"),
              pytest.mark.timeout(600), pytest.mark.realtime]
MOUNTS = ("fixed", "gimbal")


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    """Both flights, one after the other; every process is stopped whatever happens."""
    fl = {m: Px4Flight(FlightPlan(mount=m), tmp_path_factory.mktemp(f"px4-{m}")) for m in MOUNTS}
    errors: dict[str, Exception] = {}
    try:
        for m, f in fl.items():
            try:
                f.start().fly()
            except Exception as exc:  # noqa: BLE001 - reported per mount by the tests
                errors[m] = exc
            finally:
                f.close()
                f.dump()
        yield fl, errors
    finally:  # also on a pytest timeout / Ctrl-C: kill everything
        for f in fl.values():
            f.close()


@pytest.fixture(params=MOUNTS)
def flight(request, flights) -> Px4Flight:
    fl, errors = flights
    if request.param in errors:
        raise errors[request.param]
    return fl[request.param]


def test_lifecycle_arm_takeoff_offboard_stop_landed_disarmed(flight):
    """Every vehicle reached the altitude, flew OFFBOARD, and `mission stop` left it landed + disarmed."""
    assert lifecycle_problems(flight) == [], flight.tail()


# ---- judged by swarm_ctl.report.judge from the same recording ---------------------------------------
def _print_judged(flight, res) -> None:
    print(f"{flight.plan.mount}: centring p95 {res.centring_p95:.3f} (worst vehicle "
          f"{res.centring_worst_p95:.3f}), range error p95 {res.range_err_p95_m:.1f} m, coverage ≥ "
          f"{res.coverage_ideal_deg:.0f}° in {100 * res.coverage_fraction:.0f} % (min "
          f"{res.coverage_min_deg:.0f}°), in view {res.in_view_fraction:.2f}")


def _valid_measurement(flight: Px4Flight) -> None:
    """Tracking quality is only measurable when PX4 ran in real time (not on a starved machine)."""
    why = flight.starved()
    if why:
        pytest.skip(why)


def test_tracking_range_and_coverage(flight):
    """Last 30 s before the occlusion: range error p95 ≤ 10 m, 3 × 80° coverage, target in view."""
    res = judged(flight)
    _print_judged(flight, res)
    _valid_measurement(flight)
    why = flight.health()
    assert res.range_err_p95_m <= 10.0, why
    assert res.coverage_ideal_deg == 240.0 and res.coverage_fraction >= 0.95, why
    assert res.in_view_fraction >= 0.99, why


def test_tracking_centring(flight):
    """Centring max(|e_x|, |e_y|) p95 ≤ 0.05 over the last 30 s (pooled over the three cameras)."""
    res = judged(flight)
    _valid_measurement(flight)
    assert res.centring_p95 <= 0.05, flight.health()


def test_no_pair_closer_than_the_minimum_separation(flight):
    sep = min_separation_m(flight)
    print(f"{flight.plan.mount}: min separation over the flight {sep:.1f} m")
    assert sep >= flight.plan.min_separation_m


def test_lost_target_stays_within_2_dq_of_the_last_confirmed_position(flight):
    d, n = lost_target_max_distance_m(flight)
    print(f"{flight.plan.mount}: occlusion: max distance from the last confirmed position {d:.0f} m")
    _valid_measurement(flight)
    assert n > 10 and d <= 2 * flight.plan.d_q_m

"""tools/bench_loop.py: the law and the UKF flying the emulator's PX4-calibrated vehicle model on a course."""

from __future__ import annotations

import numpy as np

from tests.support import load_tool


def _bench_loop():
    return load_tool("bench_loop")


def test_the_fleet_model_flies_velocity_setpoints_within_the_tilt_limit():
    loop = _bench_loop()
    v = loop.FleetVehicles(np.array([[0.0, 0.0, -50.0]]), np.zeros(1))
    pos, vel, yaw = v.step(np.array([[8.0, 0.0, 0.0]]), np.array([0.1]), 0.1)
    assert 0.0 < vel[0, 0] <= 9.81 * 0.1                 # g·tan(MPC_TILTMAX_AIR 45°) over one control step
    for _ in range(9):
        pos, vel, yaw = v.step(np.array([[8.0, 0.0, 0.0]]), np.array([0.1]), 0.1)
    assert 3.5 < vel[0, 0] < 5.5                          # PX4 SITL: 4.20 m/s 1 s into an 8 m/s step
    assert pos[0, 2] == -50.0 and yaw[0] > 0.0           # airborne, yawing at the rate setpoint


def test_stop_and_go_a_setpoint_slewed_at_the_vehicles_limit_trails_further():
    """The claim behind limits.setpoint_accel_xy_m_s2 (docs/RESULTS.md section 7), in the loop: on the
    stop-and-go course the ring holds its range better with the mission's 20 m/s² slew than with the
    vehicle's own 5 m/s², and with the true target better than with the estimate (without the lead
    feed-forward, which takes back part of a slewed setpoint's lag)."""
    loop = _bench_loop()
    no_lead = "control.lead_feedforward_gain=0"
    slow = loop.run_course("stop_and_go", 10, ["limits.setpoint_accel_xy_m_s2=5", no_lead], duration_s=70.0,
                           skip_s=25.0)
    fast = loop.run_course("stop_and_go", 10, [no_lead], duration_s=70.0, skip_s=25.0)
    truth = loop.run_course("stop_and_go", 10, [], duration_s=70.0, skip_s=25.0, estimator="truth")
    assert fast["range_p95_m"] < 0.8 * slow["range_p95_m"]
    assert truth["range_p95_m"] < fast["range_p95_m"]
    assert fast["in_view"] > 0.99 and fast["centring_p95"] < 0.05
    assert truth["vel_err_p95_m_s"] < 1e-9 < fast["vel_err_p95_m_s"]


def test_from_the_courses_own_start_the_ring_spreads_and_then_holds_its_coverage():
    """``start='course'``: the three vehicles begin bunched 20 m south of the target (gaps of 27°, 27°,
    306°), so the coverage is short at first; once the spread has put them on their slots it is held."""
    loop = _bench_loop()
    early = loop.run_course("figure_eight", 10, [], duration_s=60.0, skip_s=0.0, start="course")
    late = loop.run_course("figure_eight", 10, [], duration_s=60.0, skip_s=40.0, start="course")
    assert early["coverage_min_deg"] < 200.0 and early["coverage_held"] < 0.9
    assert late["coverage_held"] == 1.0 and late["coverage_min_deg"] >= 0.99 * 240.0


def test_a_bunched_start_spreads_near_the_target_when_the_depth_keeps_the_spreads_arc():
    """control.depth_keeps_spread_arc (the missions' default): from the sprint course's bunched start
    (20 m behind a 6 m/s target, bearings 27° apart) the outward range correction is held to what
    keeps the arc to each spread slot from growing, so the ring spreads while it is small: more of
    the time from 10 s on at full coverage, and a higher minimum, than flying out to the ring first."""
    loop = _bench_loop()
    kw = {"duration_s": 40.0, "skip_s": 10.0, "start": "course"}
    off = loop.run_course("sprint", 10, ["control.depth_keeps_spread_arc=false"], **kw)
    on = loop.run_course("sprint", 10, [], **kw)
    assert on["coverage_held"] > off["coverage_held"] + 0.03
    assert on["coverage_min_deg"] > off["coverage_min_deg"] + 10.0
    assert on["centring_p95"] < 0.05 and on["in_view"] > 0.99

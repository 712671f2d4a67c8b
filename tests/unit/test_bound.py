"""The course suite's physical bound (swarm_ctl.report.bound) and its verdict (tools/bench_courses.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim_bridge.world.route import RouteMotion
from sim_bridge.world.target import FigureEightMotion, StopAndGoMotion
from swarm_ctl.errors import GeometryError
from swarm_ctl.report.bound import exceeds_limits, slot_follower_error_m, target_kinematics, top_speed_m_s
from tests.support import load_tool


def _path(motion, seconds: float, step_s: float = 0.02):
    t = np.arange(0.0, seconds, step_s)
    return t, motion.state(t)[0]


def test_within_the_limits_the_slot_is_held_exactly():
    for motion in (FigureEightMotion(half_length_m=50.0, speed_m_s=7.4),
                   StopAndGoMotion(speed_m_s=6.0, accel_m_s2=3.0, go_s=8.0, stop_s=4.0)):
        t, p = _path(motion, 120.0)
        t, p = t[t > 1.0], p[t > 1.0]  # the figure-eight starts at full speed
        over, vmax, amax = exceeds_limits(t, p)
        assert not over and vmax < 9.8 and amax < 5.0
        assert slot_follower_error_m(t, p).max() < 0.05


def test_the_airframes_thrust_bounds_acceleration_at_speed():
    """3 m/s² at 8 m/s needs g·tan 45° − 1.0 /s · 8 m/s = 1.8 m/s² more than SIH's airframe has: the
    stop-and-go car pulling away to 8 m/s exceeds the limits, by a few centimetres of slot error;
    without drag (a point mass at 9.8 m/s²) it would not."""
    t, p = _path(StopAndGoMotion(speed_m_s=8.0, accel_m_s2=3.0, go_s=8.0, stop_s=4.0), 120.0)
    assert exceeds_limits(t, p)[0] and not exceeds_limits(t, p, drag_1_s=0.0)[0]
    assert 0.0 < slot_follower_error_m(t, p).max() < 0.5
    assert top_speed_m_s() == pytest.approx(9.80665) and top_speed_m_s(drag_1_s=0.0) == 12.0


def test_faster_than_the_vehicles_the_slot_error_is_the_lost_ground():
    # 14 m/s for 200 m against a 9.8 m/s top speed: (14 − 9.8) m/s × 200/14 s ≈ 60 m lost, less what the
    # vehicle gains while the target accelerates and brakes; regained after
    sprint = RouteMotion(((0.0, 0.0), (100.0, 0.0), (300.0, 0.0), (700.0, 0.0)),
                         leg_speeds_m_s=(6.0, 14.0, 6.0), accel_m_s2=2.5)
    t, p = _path(sprint, sprint.duration_s)
    over, vmax, _ = exceeds_limits(t, p)
    assert over and vmax == pytest.approx(14.0, abs=0.01)
    err = slot_follower_error_m(t, p)
    assert 45.0 < err.max() < 62.0
    assert err[-1] < 0.5  # caught up once the target slowed down
    # braking harder than the vehicles can: a slot error while the target outbrakes them
    hard = StopAndGoMotion(speed_m_s=10.0, accel_m_s2=8.0, go_s=5.0, stop_s=5.0)
    t, p = _path(hard, 30.0)
    assert exceeds_limits(t, p)[0] and slot_follower_error_m(t, p).max() > 1.0


def test_bad_paths_are_refused():
    with pytest.raises(GeometryError):
        target_kinematics([0.0, 1.0], np.zeros((2, 3)))
    with pytest.raises(GeometryError):
        target_kinematics([0.0, 1.0, 1.0], np.zeros((3, 3)))
    with pytest.raises(GeometryError):
        slot_follower_error_m(np.arange(5.0), np.zeros((5, 3)), max_speed_m_s=0.0)


def _bench_courses():
    return load_tool("bench_courses")


def test_every_course_builds_and_the_verdict_applies_the_issue_bar():
    bc = _bench_courses()
    for course in bc.COURSES:
        b = bc.course_bound(bc.course_path(course), 10, 60.0)
        # the courses' targets accelerate at ≤ 3 m/s²; only the sprint is faster than the vehicles (the
        # 8-10 m/s courses ask a little more thrust at speed than SIH has: centimetres of slot error)
        assert b["peak_accel_m_s2"] <= 3.0 + 1e-6, course
        assert (b["bound_p95_m"] > 10.0) == (course == "sprint"), course
        assert b["bound_p95_m"] < 2.0 or course == "sprint", course
    good = {"centring_p95": 0.02, "centring_worst_p95": 0.04, "range_err_p95_m": 2.5,
            "coverage_fraction": 1.0, "min_separation_m": 90.0}
    within = {"exceeds_limits": False, "bound_p95_m": 0.0}
    assert bc.verdict(good, within) == (True, [])
    passed, why = bc.verdict({**good, "range_err_p95_m": 4.0, "min_separation_m": 10.0}, within)
    assert not passed and len(why) == 2 and "range p95 4.0 m > 3.0 m" in why[0]
    # beyond the limits the bar is 1.5 × the bound
    assert bc.verdict({**good, "range_err_p95_m": 25.0}, {"exceeds_limits": True, "bound_p95_m": 19.0})[0]
    assert not bc.verdict({**good, "range_err_p95_m": 30.0}, {"exceeds_limits": True, "bound_p95_m": 19.0})[0]


def test_late_ticks_are_the_worst_vehicles_fraction_of_stalled_control_periods(tmp_path):
    bc = _bench_courses()
    assert bc.late_tick_fraction(tmp_path) == 0.0  # no logs
    steady = [{"t_s": 0.1 * k, "mode": "track"} for k in range(101)]
    stalled = [{"t_s": 0.1 * k, "mode": "track"} for k in range(50)]
    stalled += [{"t_s": 5.5, "mode": "search"}, {"t_s": 6.0, "mode": "track"}]  # 4.9 -> 6.0: one late tick
    stalled += [{"t_s": 6.0 + 0.1 * k, "mode": "track"} for k in range(1, 49)]  # 98 intervals in all
    for name, rows in (("vehicle1", steady), ("vehicle2", stalled)):
        (tmp_path / f"{name}.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert bc.late_tick_fraction(tmp_path) == pytest.approx(1 / 98)
    assert bc.late_tick_fraction(tmp_path, late_factor=20.0) == 0.0

"""Target motions: kinematics (ṗ = v by finite differences), closed forms, caps, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.scenario import resolve_scenario
from sim_bridge.world.target import (
    CircleMotion,
    FigureEightMotion,
    LineMotion,
    PaperMotion,
    RandomWalkMotion,
    StopAndGoMotion,
    Target,
    TargetMotion,
    motion_from_config,
    target_from_config,
)
from swarm_ctl.errors import GeometryError


def _motions():
    return [
        PaperMotion(),
        LineMotion((10.0, -5.0, 0.0), math.radians(30), 4.0),
        CircleMotion((5.0, 5.0, 0.0), 40.0, 6.0, 0.3, True),
        CircleMotion((0.0, 0.0, 0.0), 40.0, 6.0, 0.3, False),
        FigureEightMotion((0.0, 0.0, 0.0), 60.0, 8.0, math.radians(20)),
        RandomWalkMotion(np.random.default_rng(5)),
        StopAndGoMotion((0.0, 0.0, 0.0), math.radians(-45), 5.0, 2.0, 4.0, 3.0),
    ]


@pytest.mark.parametrize("motion", _motions(), ids=lambda m: type(m).__name__)
def test_velocity_is_derivative_of_position_and_on_ground(motion: TargetMotion):
    assert isinstance(motion, TargetMotion)
    t = np.linspace(0.05, 40.0, 801)
    h = 1e-4
    p, v = motion.state(t)
    assert p.shape == (t.size, 3) and v.shape == (t.size, 3)
    assert np.all(p[:, 2] == 0.0) and np.all(v[:, 2] == 0.0)
    fd = (motion.state(t + h)[0] - motion.state(t - h)[0]) / (2 * h)
    np.testing.assert_allclose(fd, v, atol=2e-3 * max(1.0, np.abs(v).max()))


@pytest.mark.parametrize("motion", _motions(), ids=lambda m: type(m).__name__)
def test_scalar_and_vector_queries_agree(motion: TargetMotion):
    t = np.array([0.0, 1.3, 7.7, 19.0])
    p, v = motion.state(t)
    for i, ti in enumerate(t):
        ps, vs = motion.state(float(ti))
        assert ps.shape == (3,)
        np.testing.assert_allclose(ps, p[i], atol=1e-9)
        np.testing.assert_allclose(vs, v[i], atol=1e-9)


def test_paper_velocity_and_closed_form_integral():
    m = PaperMotion()
    t = np.linspace(0.0, 30.0, 30001)
    p, v = m.state(t)
    np.testing.assert_allclose(v[:, 0], np.abs(t * np.sin(t)), atol=1e-12)
    np.testing.assert_allclose(v[:, 1], np.abs(t * np.cos(t)), atol=1e-12)
    # trapezoidal integral of the velocity reproduces the closed form
    dt = t[1] - t[0]
    integ = np.concatenate([[[0, 0]], np.cumsum(0.5 * (v[1:, :2] + v[:-1, :2]) * dt, axis=0)])
    np.testing.assert_allclose(p[:, :2], integ, atol=2e-3)
    # ∫0^kπ s|sin s| ds = π k²
    np.testing.assert_allclose(m.state(3 * np.pi)[0][0], 9 * np.pi, atol=1e-9)
    np.testing.assert_allclose(m.state(0.0)[0], [0, 0, 0], atol=1e-12)


def test_before_start_rests_at_start():
    for m in _motions():
        p, v = m.state(-3.0)
        np.testing.assert_allclose(p, m.state(0.0)[0], atol=1e-12)
        np.testing.assert_allclose(v, 0.0)


def test_circle_and_figure_eight_geometry():
    c = CircleMotion((5.0, 5.0, 0.0), 40.0, 6.0, 0.0, True)
    p, v = c.state(np.linspace(0, 100, 500))
    np.testing.assert_allclose(np.linalg.norm(p[:, :2] - [5, 5], axis=1), 40.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 6.0, atol=1e-9)
    # clockwise seen from above: from north (phase 0) it heads east
    assert c.state(0.0)[1][1] > 0
    f = FigureEightMotion((0.0, 0.0, 0.0), 60.0, 8.0, 0.0)
    t = np.linspace(0, 2 * np.pi / f.omega_rad_s, 5001)
    p, v = f.state(t)
    assert np.linalg.norm(v, axis=1).max() == pytest.approx(8.0, rel=1e-6)
    assert np.abs(p[:, 0]).max() == pytest.approx(60.0, rel=1e-4)
    np.testing.assert_allclose(p[-1], p[0], atol=1e-6)  # closed lap


def test_stop_and_go_profile():
    m = StopAndGoMotion((0.0, 0.0, 0.0), 0.0, 5.0, 2.0, 4.0, 3.0)
    period = 2 * 2.5 + 4.0 + 3.0
    t = np.linspace(0, 3 * period, 3001)
    p, v = m.state(t)
    speed = np.linalg.norm(v, axis=1)
    assert speed.max() == pytest.approx(5.0)
    acc = np.abs(np.diff(speed)) / (t[1] - t[0])
    assert acc.max() <= 2.0 + 1e-6
    # standing still during the stop phase; distance per period s (t_a + go)
    tau = np.mod(t, period)
    assert np.all(speed[(tau > 9.05) & (tau < 11.95)] == 0.0)
    assert m.state(period)[0][0] == pytest.approx(5.0 * (2.5 + 4.0))
    assert np.all(np.diff(p[:, 0]) >= -1e-12)


def test_random_walk_deterministic_and_order_independent():
    a = RandomWalkMotion(np.random.default_rng(42))
    b = RandomWalkMotion(np.random.default_rng(42))
    c = RandomWalkMotion(np.random.default_rng(43))
    t = np.linspace(0, 300, 777)
    pa, va = a.state(t)
    # b is queried in another order (late first): same path
    pb_late, _ = b.state(t[::-1])
    np.testing.assert_allclose(pb_late[::-1], pa)
    assert not np.allclose(c.state(t)[0], pa)
    assert np.linalg.norm(va, axis=1).max() <= a.max_speed_m_s + 1e-9
    assert np.linalg.norm(va, axis=1).max() > 1.0  # it does move


def test_uncapped_target_is_the_motion_and_clock_offset():
    t = Target(PaperMotion(), start_on_first_offboard=True)
    s = t.update(5.0)
    assert not s.started and math.isnan(s.t_motion_s)
    np.testing.assert_allclose(s.pos_ned_m, 0.0)
    t.start(10.0)
    t.start(20.0)  # first call wins
    assert t.clock_offset_s == 10.0
    s = t.update(13.0)
    assert s.t_motion_s == pytest.approx(3.0)
    p, v = PaperMotion().state(3.0)
    np.testing.assert_allclose(s.pos_ned_m, p)
    np.testing.assert_allclose(s.vel_ned_m_s, v)
    assert s.heading_rad == pytest.approx(math.atan2(v[1], v[0]))


def test_caps_limit_speed_and_acceleration_and_follow_path():
    tgt = Target(PaperMotion(), max_speed_m_s=6.0, max_accel_m_s2=2.0)
    dt = 0.02
    vel = []
    for k in range(int(40 / dt)):
        vel.append(tgt.update(k * dt).vel_ned_m_s)
    vel = np.array(vel)
    assert np.linalg.norm(vel, axis=1).max() <= 6.0 + 1e-9
    assert (np.linalg.norm(np.diff(vel, axis=0), axis=1) / dt).max() <= 2.0 + 1e-6
    slow = Target(LineMotion((0, 0, 0), 0.0, 3.0), max_speed_m_s=6.0, max_accel_m_s2=2.0)
    for k in range(int(30 / dt)):
        s = slow.update(k * dt)
    # within the caps the follower converges onto the motion
    assert s.pos_ned_m[0] == pytest.approx(3.0 * (int(30 / dt) - 1) * dt, abs=0.2)
    assert s.vel_ned_m_s[0] == pytest.approx(3.0, abs=0.05)


def test_factories_from_scenarios():
    for name in ("paper", "ground_start", "figure_eight", "random_start"):
        sc = resolve_scenario(name)
        tgt = target_from_config(sc.target, sc.rng("target"))
        assert tgt.system_id == sc.target.system_id
        assert tgt.start_on_first_offboard == (sc.target.start == "on_first_offboard")
    sc = resolve_scenario("random_start")
    m1 = motion_from_config(sc.target, sc.rng("target"))
    m2 = motion_from_config(sc.target, sc.rng("target"))
    np.testing.assert_allclose(m1.state(50.0)[0], m2.state(50.0)[0])


def test_non_finite_time_refused():
    with pytest.raises(GeometryError):
        PaperMotion().state(float("nan"))

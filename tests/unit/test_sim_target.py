"""Target motions: kinematics (ṗ = v by finite differences), closed forms, caps, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.scenario import Scenario, load_scenario, resolve_scenario
from sim_bridge.world.target import (
    CircleMotion,
    FigureEightMotion,
    LineMotion,
    PaperMotion,
    RandomWalkMotion,
    RouteMotion,
    StopAndGoMotion,
    Target,
    TargetMotion,
    motion_from_config,
    target_from_config,
)
from swarm_ctl.config import validate
from swarm_ctl.errors import ConfigError, GeometryError


def _motions():
    return [
        PaperMotion(),
        LineMotion((10.0, -5.0, 0.0), math.radians(30), 4.0),
        CircleMotion((5.0, 5.0, 0.0), 40.0, 6.0, 0.3, True),
        CircleMotion((0.0, 0.0, 0.0), 40.0, 6.0, 0.3, False),
        FigureEightMotion((0.0, 0.0, 0.0), 60.0, 8.0, math.radians(20)),
        RandomWalkMotion(np.random.default_rng(5)),
        StopAndGoMotion((0.0, 0.0, 0.0), math.radians(-45), 5.0, 2.0, 4.0, 3.0),
        RouteMotion(((0.0, 0.0), (60.0, 0.0), (60.0, 60.0), (0.0, 60.0)), 8.0, closed=True),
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


# --- route: a car on a street route -------------------------------------------------------------------

SQUARE = ((0.0, 0.0), (100.0, 0.0), (100.0, 100.0), (0.0, 100.0))


def _filleted(verts, r: float):
    """Independent ideal path of a polyline with 90° corners rounded by radius r: straights (a, b) and
    arcs (centre, d_in, d_out)."""
    verts = np.asarray(verts, float)
    straights, arcs, start = [], [], verts[0]
    for j in range(1, len(verts) - 1):
        din = (verts[j] - verts[j - 1]) / np.linalg.norm(verts[j] - verts[j - 1])
        dout = (verts[j + 1] - verts[j]) / np.linalg.norm(verts[j + 1] - verts[j])
        straights.append((start, verts[j] - r * din))
        arcs.append((verts[j] - r * din + r * dout, din, dout))
        start = verts[j] + r * dout
    straights.append((start, verts[-1]))
    return straights, arcs


def _distance_to_path(p, straights, arcs, r: float):
    """Distance of points p (K, 2) from the ideal path, and whether the nearest piece is an arc."""
    best = np.full(len(p), np.inf)
    on_arc = np.zeros(len(p), bool)
    for a, b in straights:
        ab = b - a
        u = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
        d = np.linalg.norm(p - (a + u[:, None] * ab), axis=1)
        on_arc &= ~(d < best)
        best = np.minimum(best, d)
    for c, din, dout in arcs:
        q = p - c
        in_sector = (q @ din >= -1e-9) & (q @ -dout >= -1e-9)
        d = np.where(in_sector, np.abs(np.linalg.norm(q, axis=1) - r), np.inf)
        on_arc |= d < best
        best = np.minimum(best, d)
    return best, on_arc


def _fd_accels(m: RouteMotion, dt: float = 1e-3):
    t = np.arange(0.0, m.duration_s + 1.0, dt)
    p, v = m.state(t)
    speed = np.linalg.norm(v[:, :2], axis=1)
    a = (v[2:, :2] - v[:-2, :2]) / (2 * dt)
    vm = v[1:-1, :2]
    moving = speed[1:-1] > 0.5
    lat = np.abs(vm[:, 0] * a[:, 1] - vm[:, 1] * a[:, 0])[moving] / speed[1:-1][moving]
    return t, p, v, speed, np.abs(np.diff(speed)) / dt, lat


def test_route_square_stays_on_legs_and_fillets_within_limits():
    r, a_lat, acc, cruise = 10.0, 3.0, 2.0, 12.0
    m = RouteMotion(SQUARE, cruise, turn_radius_m=r, max_lat_accel_m_s2=a_lat, accel_m_s2=acc)
    assert m.length_m == pytest.approx(300.0 - 2 * (2 * r - math.pi * r / 2), abs=1e-9)
    t, p, v, speed, long_acc, lat = _fd_accels(m)
    straights, arcs = _filleted(SQUARE, r)
    dist, on_arc = _distance_to_path(p[:, :2], straights, arcs, r)
    assert dist.max() < 0.01
    assert np.all(p[:, 2] == 0.0) and np.all(v[:, 2] == 0.0)
    # speed ≤ the leg speed everywhere, ≤ √(a_lat r) on the fillets; both are reached
    assert speed.max() <= cruise + 1e-9 and speed.max() == pytest.approx(cruise)
    assert on_arc.sum() > 100
    assert speed[on_arc].max() <= math.sqrt(a_lat * r) + 1e-9
    assert speed[on_arc].max() == pytest.approx(math.sqrt(a_lat * r), rel=1e-6)
    # |dv/dt| ≤ accel (braking too) and v²/r ≤ a_lat, by finite differences
    assert long_acc.max() <= acc + 1e-6 and long_acc.max() > 0.99 * acc
    assert lat.max() <= a_lat * 1.01 and lat.max() > 0.95 * a_lat
    # velocity = ṗ, along the path
    fd = (p[2:] - p[:-2]) / (2 * (t[1] - t[0]))
    np.testing.assert_allclose(fd, v[1:-1], atol=1e-3)


def test_route_starts_and_ends_at_rest():
    m = RouteMotion(SQUARE, 10.0)
    for t0 in (-5.0, 0.0):
        p, v = m.state(t0)
        np.testing.assert_allclose(p, [0.0, 0.0, 0.0], atol=1e-12)
        np.testing.assert_allclose(v, 0.0, atol=1e-12)
    for t1 in (m.duration_s, m.duration_s + 0.5, m.duration_s + 1e4):
        p, v = m.state(t1)
        np.testing.assert_allclose(p, [0.0, 100.0, 0.0], atol=1e-9)
        np.testing.assert_allclose(v, 0.0, atol=1e-12)
    # it leaves gently (½ a t²) and moves all the way
    p, v = m.state(1.0)
    assert p[0] == pytest.approx(0.5 * 2.0 * 1.0**2, rel=1e-6) and v[0] == pytest.approx(2.0, rel=1e-6)
    assert np.all(np.linalg.norm(m.state(np.linspace(0.1, m.duration_s - 0.1, 500))[1], axis=1) > 0)


def test_route_closed_two_laps_comes_back_to_the_start_twice():
    r = 10.0
    m = RouteMotion(SQUARE, 10.0, turn_radius_m=r, closed=True, laps=2)
    corner_cut = 2 * r - math.pi * r / 2
    assert m.length_m == pytest.approx(2 * 400.0 - 7 * corner_cut, abs=1e-9)  # start and end not filleted
    t, p, v, speed, long_acc, lat = _fd_accels(m, dt=1e-2)
    verts = list(SQUARE) * 2 + [SQUARE[0]]
    straights, arcs = _filleted(verts, r)
    assert _distance_to_path(p[:, :2], straights, arcs, r)[0].max() < 0.01
    near = np.linalg.norm(p[:, :2], axis=1) < 5.0   # the junction fillet passes r(√2 − 1) from the corner
    visits = np.count_nonzero(np.diff(near.astype(int)) == 1)
    assert near[0] and visits == 2
    np.testing.assert_allclose(p[-1], [0.0, 0.0, 0.0], atol=1e-9)
    # mid-way the junction corner at the start point is driven through on its fillet, not stopped at
    mid = (t > m.duration_s / 4) & (t < 3 * m.duration_s / 4)
    k = np.flatnonzero(mid)[np.argmin(np.linalg.norm(p[mid, :2], axis=1))]
    assert np.linalg.norm(p[k, :2]) == pytest.approx(r * (math.sqrt(2) - 1), abs=0.01)
    assert speed[k] == pytest.approx(math.sqrt(3.0 * r), rel=1e-3)
    assert lat.max() <= 3.0 * 1.01 and long_acc.max() <= 2.0 + 1e-6


def test_route_leg_speeds_respected():
    pts = ((0.0, 0.0), (200.0, 0.0), (200.0, 200.0))
    m = RouteMotion(pts, 99.0, leg_speeds_m_s=(6.0, 12.0), turn_radius_m=20.0)
    t = np.linspace(0.0, m.duration_s, 20001)
    p, v = m.state(t)
    speed = np.linalg.norm(v, axis=1)
    first = p[:, 1] < 1e-9                     # still on the first leg (east = 0)
    second = p[:, 0] > 200.0 - 1e-9            # on the second leg
    assert speed[first].max() == pytest.approx(6.0) and speed[first].max() <= 6.0 + 1e-9
    assert speed[second].max() == pytest.approx(12.0) and speed[second].max() <= 12.0 + 1e-9
    # the fillet: min(6, 12, √(3·20) = 7.7) = 6
    assert speed[~first & ~second].max() <= 6.0 + 1e-9


def test_route_bad_geometry_names_the_corner():
    with pytest.raises(GeometryError, match=r"corner 1 \(points_ne_m.1\) is a U-turn.*two corners"):
        RouteMotion(((0.0, 0.0), (50.0, 0.0), (0.0, 0.0)), 5.0)
    with pytest.raises(GeometryError, match=r"corner 2 \(points_ne_m.2\).*turn_radius_m"):
        RouteMotion(((0.0, 0.0), (50.0, 0.0), (50.0, 50.0), (45.0, 50.0)), 5.0)
    with pytest.raises(GeometryError, match="at least 2"):
        RouteMotion(((0.0, 0.0),), 5.0)
    with pytest.raises(GeometryError, match="leg_speeds_m_s"):
        RouteMotion(SQUARE, 5.0, leg_speeds_m_s=(5.0, 5.0))


def _route_scenario(**motion) -> Scenario:
    sc = validate(Scenario, {"target": {"start": "immediately", "motion": {"kind": "route", **motion}}})
    assert isinstance(sc, Scenario)
    return sc


def test_route_scenario_parsing_and_errors_name_the_field(tmp_path):
    sc = _route_scenario(points_ne_m=[[0, 0], [100, 0], [100, 100], [0, 100]], leg_speeds_m_s=[5, 8, 10, 6],
                         turn_radius_m=15, closed=True, laps=2)
    mc = sc.target.motion
    assert mc.kind == "route" and mc.points_ne_m[2] == (100.0, 100.0) and mc.laps == 2
    assert (mc.speed_m_s, mc.max_lat_accel_m_s2, mc.accel_m_s2) == (8.0, 3.0, 2.0)  # defaults
    tgt = target_from_config(sc.target, sc.rng("target"))
    assert isinstance(tgt.motion, RouteMotion) and tgt.motion.turn_radius_m == 15.0
    assert tgt.motion.leg_speeds_m_s == (5.0, 8.0, 10.0, 6.0) and tgt.motion.closed
    s = tgt.update(20.0)
    np.testing.assert_allclose(s.pos_ned_m, tgt.motion.state(20.0)[0])
    y = tmp_path / "route.yaml"
    y.write_text("target:\n  start: immediately\n  motion:\n    kind: route\n"
                 "    points_ne_m: [[0, 0], [80, 0], [80, 60]]\n    speed_m_s: 9\n")
    assert isinstance(motion_from_config(load_scenario(y).target), RouteMotion)
    assert _route_scenario(points_ne_m=[[0, 0], [10, 0]]).target.motion.turn_radius_m == 10.0
    bad = [
        ({"points_ne_m": [[0, 0]]}, r"target\.motion\.route\.points_ne_m.*at least 2 points"),
        ({"points_ne_m": [[0, 0], [0, 0]]}, r"points_ne_m.*point 1 equals point 0"),
        ({"points_ne_m": [[0, 0], [50, 0], [0, 0]]}, r"points_ne_m\.1.*U-turn needs two corners"),
        ({"points_ne_m": [[0, 0], [50, 0], [50, 12]]}, r"corner 1 \(points_ne_m\.1\).*turn_radius_m"),
        ({"points_ne_m": [[0, 0], [50, 0], [50, 50]], "leg_speeds_m_s": [5]}, r"leg_speeds_m_s: 1 speeds"),
        ({"points_ne_m": [[0, 0], [50, 0]], "leg_speeds_m_s": [-1]}, r"leg_speeds_m_s\.0"),
        ({"points_ne_m": [[0, 0], [50, 0]], "speed_m_s": 0}, r"speed_m_s"),
        ({"points_ne_m": [[0, 0], [50, 0]], "turn_radius_m": 0}, r"turn_radius_m"),
        ({"points_ne_m": [[0, 0], [50, 0]], "laps": 2}, r"laps.*closed: true"),
        ({"points_ne_m": [[0, 0], [50, 0], [50, 50], [0, 0]], "closed": True}, r"do not repeat the first"),
        ({"points_ne_m": [[0, 0], [50, 0]], "speed": 3}, r"target\.motion\.route\.speed"),
    ]
    for motion, pattern in bad:
        with pytest.raises(ConfigError, match=pattern):
            _route_scenario(**motion)

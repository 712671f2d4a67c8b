"""Predator–prey swarm term: stable sign, neighbour range, vectorisation, hard separation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_ctl.config import SwarmConfig
from swarm_ctl.control.swarm import (
    separation_velocity,
    swarm_and_separation,
    swarm_velocities,
    swarm_velocity,
)
from swarm_ctl.errors import GeometryError

CFG = SwarmConfig()  # k = 10, d_U = 200 m, γ = 1000 m


def _pair(distance_m: float, cfg: SwarmConfig = CFG) -> np.ndarray:
    """Velocity of UAV 0 at the origin with UAV 1 at ``distance_m`` north."""
    return swarm_velocity(np.zeros(3), np.array([[distance_m, 0.0, 0.0]]), cfg)


@pytest.mark.parametrize("d", [20.0, 100.0, 199.0])
def test_pair_separates_below_spacing(d):
    u = _pair(d)
    assert u[0] < 0 and u[1] == 0 and u[2] == 0  # pushed away (south) from the neighbour


@pytest.mark.parametrize("d", [201.0, 400.0, 900.0])
def test_pair_attracts_above_spacing(d):
    assert _pair(d)[0] > 0


def test_pair_rests_at_spacing():
    assert np.allclose(_pair(CFG.spacing_m), 0.0, atol=1e-15)
    # the value: k (1/d − d/d_U²) along r_i − r_j
    assert _pair(100.0)[0] == pytest.approx(-CFG.k_gain * (1 / 100.0 - 100.0 / 200.0**2))


def test_pair_dynamics_converge_to_spacing_from_both_sides():
    """Integrating ṙ_i = u_i for a pair settles at d_U (the paper's printed sign would not)."""
    cfg = SwarmConfig(k_gain=1000.0)
    for d0 in (30.0, 600.0):
        p = np.array([[0.0, 0.0, -50.0], [d0, 0.0, -50.0]])
        for _ in range(2000):
            p = p + 0.1 * swarm_velocities(p, cfg)
        assert np.linalg.norm(p[1] - p[0]) == pytest.approx(cfg.spacing_m, rel=1e-3)


def test_neighbours_beyond_range_are_ignored():
    cfg = SwarmConfig(range_m=300.0)
    assert np.allclose(_pair(299.0, cfg), _pair(299.0))
    assert np.allclose(_pair(301.0, cfg), 0.0)


def test_horizontal_only_ignores_altitude_differences():
    u = swarm_velocity(np.zeros(3), np.array([[100.0, 0.0, -40.0]]), CFG)
    assert u[2] == 0.0 and u[0] == pytest.approx(_pair(100.0)[0])
    full = swarm_velocity(np.zeros(3), np.array([[100.0, 0.0, -40.0]]), SwarmConfig(horizontal_only=False))
    assert full[2] != 0.0


def test_coincident_and_empty_neighbours_give_zero_not_nan():
    assert np.array_equal(swarm_velocity(np.zeros(3), np.zeros((1, 3)), CFG), np.zeros(3))
    assert np.array_equal(swarm_velocity(np.zeros(3), np.zeros((0, 3)), CFG), np.zeros(3))
    # stacked vertically with horizontal_only: no horizontal direction -> no push, never NaN
    assert np.all(np.isfinite(swarm_velocity(np.zeros(3), np.array([[0.0, 0.0, -10.0]]), CFG)))


positions = st.lists(st.tuples(*(st.floats(-500, 500),) * 3), min_size=1, max_size=7).map(np.array)


@settings(max_examples=60, deadline=None)
@given(p=positions)
def test_vectorised_equals_per_vehicle(p):
    allv = swarm_velocities(p, CFG)
    for i in range(len(p)):
        others = np.delete(p, i, axis=0)
        assert np.allclose(allv[i], swarm_velocity(p[i], others, CFG), rtol=1e-9, atol=1e-12)
        fast_u, fast_sep = swarm_and_separation(p[i], others, CFG, 12.0)
        assert np.allclose(fast_u, allv[i], rtol=1e-9, atol=1e-12)
        assert np.allclose(fast_sep, separation_velocity(p[i], others, CFG, 12.0))


def test_hard_separation_inside_min_distance():
    cfg = SwarmConfig(min_separation_m=15.0)
    v = separation_velocity(np.zeros(3), np.array([[5.0, 0.0, 0.0], [100.0, 0.0, 0.0]]), cfg, 12.0)
    assert v[0] == pytest.approx(-12.0 * (1 - 5.0 / 15.0)) and v[1] == 0 and v[2] == 0
    assert np.array_equal(separation_velocity(np.zeros(3), np.array([[16.0, 0, 0]]), cfg, 12.0), np.zeros(3))


@pytest.mark.parametrize("bad", [np.zeros((2, 2)), np.array([[np.nan, 0.0, 0.0]]), np.zeros(3)])
def test_bad_neighbour_arrays_raise(bad):
    with pytest.raises(GeometryError):
        swarm_velocity(np.zeros(3), bad, CFG)


def test_bad_positions_raise():
    with pytest.raises(ValueError):
        swarm_velocities(np.zeros((3, 2)), CFG)
    with pytest.raises(ValueError):
        swarm_velocity([0.0, np.inf, 0.0], np.zeros((1, 3)), CFG)


def test_remove_approach_never_closes_on_a_near_neighbour():
    from swarm_ctl.control.swarm import remove_approach

    nb = np.array([[10.0, 0.0, 0.0], [0.0, 100.0, 0.0]])
    v = remove_approach(np.array([5.0, 3.0, 0.0]), np.zeros(3), nb, 30.0)
    assert np.allclose(v, [0.0, 3.0, 0.0])  # the component towards the close one is gone, the far one ignored
    away = np.array([-5.0, 3.0, 1.0])
    assert np.allclose(remove_approach(away, np.zeros(3), nb, 30.0), away)
    assert np.allclose(remove_approach(away, np.zeros(3), np.zeros((0, 3)), 30.0), away)


def test_remove_approach_horizontal_leaves_a_climb_towards_a_neighbour_above():
    """A fixed camera's take-off: a neighbour 10 m higher and 28 m off. 3-D, the climb is an approach
    and the removal turns it into a descent; horizontal (``swarm.horizontal_only``) keeps the climb
    and removes only the horizontal closing."""
    from swarm_ctl.control.swarm import remove_approach

    nb = np.array([[15.0, -22.0, -10.0]])
    v = np.array([12.0, -6.0, -2.6])  # towards it, relative to the swarm
    v3 = remove_approach(v, np.zeros(3), nb, 40.0)
    assert v3[2] > 0.0  # the 3-D removal descends
    vh = remove_approach(v, np.zeros(3), nb, 40.0, horizontal=True)
    assert vh[2] == -2.6
    u = np.array([-15.0, 22.0]) / math.hypot(15.0, 22.0)  # from the neighbour to us
    assert float(vh[:2] @ u) == pytest.approx(0.0, abs=1e-12) and float(v[:2] @ u) < 0.0
    assert np.allclose(remove_approach(-v, np.zeros(3), nb, 40.0, horizontal=True), -v)  # moving away


def test_many_uavs_keep_the_minimum_separation_in_the_closed_loop():
    import math

    from swarm_ctl import metrics
    from swarm_ctl.sim import Scenario, paper_core_config, simulate

    rng = np.random.default_rng(4)
    n = 8
    ang, r = rng.uniform(-math.pi, math.pi, n), rng.uniform(80, 300, n)
    pos = tuple((float(r[i] * math.cos(ang[i])), float(r[i] * math.sin(ang[i])), -50.0) for i in range(n))
    res = simulate(paper_core_config(), Scenario(uav_pos_ned_m=pos, uav_yaw_rad=(0.0,) * n, steps=150))
    assert metrics.spacing(res.pos_ned_m).min_m.min() >= CFG.min_separation_m

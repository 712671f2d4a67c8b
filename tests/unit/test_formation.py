"""Formation beyond the paper (issue 5): bearing spread, coverage, acquisition, robust tracking.

Targets (pure simulation, PX4-default limits 12 m/s, 5 m/s², 60 °/s yaw — ``CoreConfig()``):

1. effective view ≥ 99 % of min(360°, 80° N) for N = 3…10 within 30 s from random starts with the
   target outside every camera's view at first;
2. every UAV centres the target (max(e_x, e_y) < 0.05 and e_a < 1e-3, held) within 15 s;
3. figure-eight target ≤ 8 m/s, UKF, 20 % detection dropout, 2 px noise: median e_a < 1e-3 and no
   pair closer than ``swarm.min_separation_m``.

Numbers and the commands that measured them: docs/FORMATION.md.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.world.target import FigureEightMotion
from swarm_ctl.config import CoreConfig, SwarmConfig
from swarm_ctl.control.composition import arc_keeping_fraction
from swarm_ctl.control.ibvs import compute_command
from swarm_ctl.control.swarm import spread_and_error, spread_velocity
from swarm_ctl.errors import GeometryError
from swarm_ctl.sim import (
    COVERAGE_FRACTION,
    PAPER_SWARM,
    Scenario,
    formation_metrics,
    paper_core_config,
    random_start_scenario,
    run_paper_case,
    simulate,
)

CFG = CoreConfig()  # mission defaults: PX4 limits, bearing spread on
SEEDS = (0, 1)
RHO = math.sqrt(100.0**2 - 50.0**2)  # the d_q ring's radius at 50 m altitude


def ring(bearings_rad, radius_m: float = RHO) -> np.ndarray:
    b = np.asarray(bearings_rad, dtype=float)
    return np.stack([radius_m * np.cos(b), radius_m * np.sin(b), np.full(b.shape, -50.0)], axis=1)


# --- the spread term --------------------------------------------------------------------------------
def test_spread_moves_into_the_larger_bearing_gap_tangentially():
    p = ring([0.0])[0]
    nb = ring([math.radians(30.0), math.radians(-120.0)])  # gap ahead 30°, behind 120°
    u = spread_velocity(p, np.zeros(3), nb, SwarmConfig(spread_gain=0.01))
    # sorted δ = 0, 30°, 240°; slots 0, 120°, 240°: c = (0 − 90° + 0)/3 = −30°,
    # towards decreasing bearing, i.e. along −t̂ = [0, −1, 0] at φ = 0
    expect = RHO * 0.01 * math.radians(-30.0)
    assert u == pytest.approx([0.0, expect, 0.0], abs=1e-12)
    assert float(u @ p) == pytest.approx(0.0, abs=1e-9)  # tangential: does not change the range


def test_spread_is_bounded_and_zero_at_even_spacing():
    cfg = SwarmConfig()
    p = ring([0.0])[0]
    u = spread_velocity(p, np.zeros(3), ring([0.01, 0.02]), cfg)
    assert np.linalg.norm(u) == pytest.approx(cfg.spread_max_speed_m_s)
    b = 2.0 * np.pi * np.arange(5) / 5
    pos = ring(b)
    for i in range(5):
        u = spread_velocity(pos[i], np.zeros(3), np.delete(pos, i, axis=0), cfg)
        assert np.allclose(u, 0.0, atol=1e-9)


def test_spread_braking_shape_slows_down_near_the_slot():
    """|u| = min(ρ k_φ |c|, sqrt(a_b ρ |c|), v_spread): far from the slot the bound, near it the
    braking speed (a_b/2 stops it exactly at the slot), and the direction is unchanged."""
    p = ring([0.0])[0]
    far = ring([math.radians(30.0), math.radians(-40.0)])      # c = (30° − 120° + 320° − 240°)/3 = −10/3°
    plain = SwarmConfig()
    braked = SwarmConfig(spread_brake_accel_m_s2=2.5)
    c = math.radians(-10.0 / 3.0)
    u0 = spread_velocity(p, np.zeros(3), far, plain)
    u1 = spread_velocity(p, np.zeros(3), far, braked)
    assert u0 == pytest.approx([0.0, max(RHO * c, -plain.spread_max_speed_m_s), 0.0], abs=1e-9)
    assert u1 == pytest.approx([0.0, -math.sqrt(2.5 * RHO * abs(c)), 0.0], abs=1e-9)
    assert np.linalg.norm(u1) < np.linalg.norm(u0)
    # from that speed, braking at a_b/2 covers exactly the remaining arc ρ|c|
    assert float(u1 @ u1) / (2.0 * 1.25) == pytest.approx(RHO * abs(c))
    # far away the speed bound still applies
    u2 = spread_velocity(p, np.zeros(3), ring([math.radians(2.0), math.radians(4.0)]), braked)
    assert np.linalg.norm(u2) == pytest.approx(braked.spread_max_speed_m_s)


def test_spread_does_not_rotate_the_formation():
    """Every UAV fits the same slots, so Σ_i c_i = 0: the bearing rates φ̇_i = u_i·t̂_i/ρ_i sum to
    zero (unsaturated), whatever the ranges."""
    rng = np.random.default_rng(3)
    b = rng.uniform(-np.pi, np.pi, 7)
    r = rng.uniform(80.0, 300.0, 7)
    pos = ring(b) * np.array([1.0, 1.0, 1.0])
    pos[:, :2] *= (r / RHO)[:, None]
    cfg = SwarmConfig(spread_gain=1e-3)
    rates = []
    for i in range(7):
        u = spread_velocity(pos[i], np.zeros(3), np.delete(pos, i, axis=0), cfg)
        rates.append((-u[0] * math.sin(b[i]) + u[1] * math.cos(b[i])) / r[i])
    assert abs(sum(rates)) < 1e-9 * max(abs(x) for x in rates)
    assert max(abs(x) for x in rates) > 1e-5


def test_spread_degenerate_cases():
    cfg = SwarmConfig()
    above = [0.0, 0.0, -50.0]  # straight above the target: no bearing
    assert np.array_equal(spread_velocity(above, np.zeros(3), ring([0.0]), cfg), np.zeros(3))
    assert np.array_equal(spread_velocity(ring([0.0])[0], np.zeros(3), np.zeros((0, 3)), cfg), np.zeros(3))
    assert np.array_equal(spread_velocity(ring([0.0])[0], np.zeros(3), ring([1.0]), PAPER_SWARM), np.zeros(3))
    with pytest.raises(GeometryError):
        spread_velocity([np.nan, 0.0, 0.0], np.zeros(3), ring([1.0]), cfg)
    with pytest.raises(GeometryError):
        spread_velocity(ring([0.0])[0], np.zeros(3), np.zeros((2, 2)), cfg)


def test_the_paper_config_keeps_the_papers_formation():
    assert paper_core_config().swarm.spread_gain == 0.0
    assert (paper_core_config().swarm.k_gain, paper_core_config().swarm.spacing_m) == (10.0, 200.0)
    assert CoreConfig().swarm.spread_gain > 0.0
    _, s = run_paper_case()
    assert s.converged_iteration is not None and s.converged_iteration <= 40


def test_spread_in_the_controller_keeps_the_target_centred():
    """On the ring, centred, at range: the spread command is tangential and leaves e unchanged to
    first order (it lives in the null space of centring and depth)."""
    p = ring([0.0])[0]
    yaw, pitch = math.pi, -math.atan2(50.0, RHO)
    nb = ring([0.3, -0.5])
    c = compute_command(p, yaw, pitch, None, np.zeros(3), np.zeros(3), nb, CFG)
    off = compute_command(p, yaw, pitch, None, np.zeros(3), np.zeros(3), nb,
                          CFG.model_copy(update={"swarm": PAPER_SWARM}))
    assert c.reason == "track_estimate" and np.allclose(c.e, 0.0, atol=1e-9)
    v_t = c.vel_ned_m_s - off.vel_ned_m_s
    # slots 0, 120°, 240° for δ = 0, 0.3, 2π − 0.5: c = (0.3 − 2π/3 + 2π/3 − 0.5)/3, u = ρ k_φ c ≈ −5.8 m/s
    u = spread_velocity(p, np.zeros(3), nb, CFG.swarm)
    assert u[1] == pytest.approx(RHO * CFG.swarm.spread_gain * (0.3 - 0.5) / 3.0)
    assert v_t[1] == pytest.approx(u[1], rel=0.05)  # the projection leaves most of it (a yaw share goes)
    assert abs(v_t[0]) < 0.02 * abs(v_t[1]) and abs(v_t[2]) < 1e-9  # tangential: west at bearing 0
    assert abs(c.yaw_rate_rad_s) > 1e-3  # turns to keep the target centred while it slides


# --- target 1 and 2: random starts, target hidden at first -------------------------------------------
@pytest.fixture(scope="module")
def random_runs():
    runs = {}
    for n in range(3, 11):
        for seed in SEEDS:
            rng = np.random.default_rng(seed)
            sc = random_start_scenario(n, rng, CFG, steps=330)
            runs[n, seed] = simulate(CFG, sc)
    return runs


@pytest.mark.parametrize("n", range(3, 11))
def test_target_1_full_coverage_within_30_s_from_random_starts(random_runs, n):
    for seed in SEEDS:
        r = random_runs[n, seed]
        assert not r.seen[0].any()  # the target starts outside every camera's view
        fm = formation_metrics(r)
        assert fm.coverage_time_s is not None and fm.coverage_time_s <= 30.0, (seed, fm.coverage_time_s)
        assert fm.effective_view_deg[300:].min() >= COVERAGE_FRACTION * min(360.0, 80.0 * n)
        if n == 5:
            assert fm.effective_view_deg[-1] == pytest.approx(360.0)
            assert fm.evenness[-1] > 0.97
        assert fm.min_separation_m >= CFG.swarm.min_separation_m


@pytest.mark.parametrize("n", range(3, 11))
def test_target_2_every_uav_centres_the_target_within_15_s(random_runs, n):
    for seed in SEEDS:
        fm = formation_metrics(random_runs[n, seed])
        assert fm.acquisition_time_s is not None and fm.acquisition_time_s <= 15.0, (seed, fm.centred_time_s)


def test_even_ring_stays_even_and_a_clustered_start_spreads():
    b = 2.0 * np.pi * np.arange(5) / 5
    look = (b + 2.0 * np.pi) % (2.0 * np.pi) - np.pi
    pitch = -math.atan2(50.0, RHO)
    still = Scenario(uav_pos_ned_m=tuple(map(tuple, ring(b))), uav_yaw_rad=tuple(look),
                     gimbal_pitch_rad=pitch, target_velocity=lambda t: np.zeros(3), steps=100)
    fm = formation_metrics(simulate(CFG, still))
    assert fm.effective_view_deg.min() == pytest.approx(360.0)
    c = np.radians([0.0, 10.0, 20.0, 30.0, 40.0])  # all five inside 40°
    clustered = Scenario(uav_pos_ned_m=tuple(map(tuple, ring(c))),
                         uav_yaw_rad=tuple((c + 2 * np.pi) % (2 * np.pi) - np.pi), gimbal_pitch_rad=pitch,
                         target_velocity=lambda t: np.zeros(3), steps=300)
    r = simulate(CFG, clustered)
    fm = formation_metrics(r)
    assert fm.coverage_time_s is not None and fm.coverage_time_s <= 30.0
    assert fm.evenness[-1] > 0.97 and fm.min_separation_m >= CFG.swarm.min_separation_m
    paper = formation_metrics(simulate(CFG.model_copy(update={"swarm": PAPER_SWARM}), clustered))
    assert paper.effective_view_deg[-1] < 300.0  # the paper's term alone barely spreads them


# --- target 3: PX4 limits, figure-eight ≤ 8 m/s, UKF, 20 % dropout, 2 px noise ----------------------
@pytest.mark.parametrize("n", [3, 5])
def test_target_3_figure_eight_with_dropout_and_noise(n):
    motion = FigureEightMotion(half_length_m=60.0, speed_m_s=8.0)
    for seed in SEEDS:
        rng = np.random.default_rng(100 + seed)
        sc = random_start_scenario(n, rng, CFG, steps=450, target_motion=motion)
        r = simulate(CFG, sc, estimator="ukf", pixel_noise_px=2.0, dropout_prob=0.2, rng=rng)
        assert np.linalg.norm(r.target_vel_ned_m_s, axis=1).max() <= 8.0 + 1e-9
        assert np.linalg.norm(r.vel_ned_m_s[:, :, :2], axis=2).max() <= 12.0 + 1e-9
        fm = formation_metrics(r)  # the whole run, acquisition included
        assert fm.median_e_a < 1e-3
        assert fm.min_separation_m >= CFG.swarm.min_separation_m
        assert fm.effective_view_deg[-1] >= COVERAGE_FRACTION * min(360.0, 80.0 * n)


# --- the depth keeps the spread's arc (control.depth_keeps_spread_arc) -------------------------------
def test_arc_keeping_fraction_holds_the_outward_speed_to_the_spreads_over_its_bearing_error():
    q2 = np.array([-16.0, 12.0, 0.0, 0.0, 0.0])  # 20 m/s outward
    # inside the ring, 90° to go at 10 m/s (‖(6, −8)‖): v_r ≤ 10 / (π/2) = 6.37 m/s
    u_sp = np.array([6.0, -8.0, 0.0])
    beta = arc_keeping_fraction(q2, 30.0, 100.0, u_sp, -math.pi / 2)
    assert beta == pytest.approx(10.0 / (math.pi / 2) / 20.0)
    assert beta * 20.0 * (math.pi / 2) == pytest.approx(10.0)  # ṡ = |c| v_r − v_t = 0
    assert arc_keeping_fraction(q2, 120.0, 100.0, u_sp, 1.0) == 1.0   # outside: inward shortens the arc
    assert arc_keeping_fraction(q2, 30.0, 100.0, np.zeros(3), 0.0) == 1.0     # no bearing error
    assert arc_keeping_fraction(np.zeros(5), 30.0, 100.0, u_sp, 1.0) == 1.0
    # on the ring the spread's own law (v_t = ρ k_φ c) leaves tens of m/s: no limit
    assert arc_keeping_fraction(q2, 99.0, 100.0, np.array([0.0, RHO * 1.0 * 0.05, 0.0]), 0.05) == 1.0


def test_spread_and_error_returns_the_spread_and_the_bearing_error_it_flies():
    p = ring([0.0])[0]
    nb = ring([math.radians(30.0), math.radians(-120.0)])
    cfg = SwarmConfig(spread_gain=0.01)
    u, c = spread_and_error(p, np.zeros(3), nb, cfg)
    assert c == pytest.approx(math.radians(-30.0))
    assert np.array_equal(u, spread_velocity(p, np.zeros(3), nb, cfg))
    assert spread_and_error(p, np.zeros(3), nb[:0], cfg)[1] == 0.0


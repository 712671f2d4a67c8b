"""Manoeuvring-target estimation (swarm_ctl.estimation.imm and TargetUKF with motion_model 'imm'): the
IMM's equations against hand cases, and on a car that stops and goes the IMM beats each of its two models
alone while staying as smooth as the smooth one on a steady turn."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.world.target import StopAndGoMotion
from swarm_ctl.config import EstimatorConfig
from swarm_ctl.estimation.imm import (
    MIN_MODE_PROBABILITY,
    combine,
    gaussian_log_likelihood,
    mix,
    mode_probabilities,
    switch_matrix,
)
from swarm_ctl.estimation.results import TargetEstimate
from swarm_ctl.estimation.target_ukf import TargetUKF
from tests.unit.test_ukf import CAM, camera_offsets, observe, rms, turning_target


# --- the IMM's pieces ------------------------------------------------------------------------------
def test_switch_matrix_is_a_two_state_chain():
    assert np.allclose(switch_matrix(0.0, 0.2), np.eye(2))
    P = switch_matrix(0.1, 0.2)
    assert np.allclose(P.sum(axis=1), 1.0)
    # Π(a)·Π(b) = Π(a + b): a long dropout mixes like many short steps
    assert np.allclose(switch_matrix(0.1, 0.2) @ switch_matrix(0.3, 0.2), switch_matrix(0.4, 0.2))
    assert np.allclose(switch_matrix(1e6, 0.2), 0.5)


def test_mix_and_combine_match_the_moments():
    xs = np.array([[0.0, 1.0], [2.0, 3.0]])
    Ps = np.stack([np.eye(2), 2 * np.eye(2)])
    mu = np.array([0.25, 0.75])
    x, P = combine(xs, Ps, mu)
    assert np.allclose(x, [1.5, 2.5])
    d = xs - x
    expected = 0.25 * (np.eye(2) + np.outer(d[0], d[0])) + 0.75 * (2 * np.eye(2) + np.outer(d[1], d[1]))
    assert np.allclose(P, expected)
    # no switching: each model keeps its own state and c = μ
    x0, P0, c = mix(xs, Ps, mu, np.eye(2))
    assert np.allclose(x0, xs) and np.allclose(P0, Ps) and np.allclose(c, mu)
    # certain switching: the models swap
    x0, P0, c = mix(xs, Ps, mu, np.array([[0.0, 1.0], [1.0, 0.0]]))
    assert np.allclose(x0, xs[::-1]) and np.allclose(c, mu[::-1])


def test_gaussian_log_likelihood_and_mode_probabilities():
    S = np.diag([4.0, 9.0])
    y = np.array([2.0, 3.0])
    expected = -0.5 * (1.0 + 1.0) - 0.5 * math.log((2 * math.pi) ** 2 * 36.0)
    assert gaussian_log_likelihood(y, S) == pytest.approx(expected)
    assert gaussian_log_likelihood(y, -S) == -math.inf
    mu = mode_probabilities(np.array([0.5, 0.5]), np.array([0.0, math.log(3.0)]))
    assert np.allclose(mu, [0.25, 0.75])
    # a model with no likelihood keeps the floor; none finite -> the prediction
    mu = mode_probabilities(np.array([0.5, 0.5]), np.array([0.0, -math.inf]))
    assert mu[1] == pytest.approx(MIN_MODE_PROBABILITY, rel=1e-2)
    assert np.allclose(mode_probabilities(np.array([0.3, 0.7]), np.array([-math.inf, -math.inf])), [0.3, 0.7])


# --- the filter on a stop-and-go car ---------------------------------------------------------------
def _track(cfg: EstimatorConfig, target, seconds: float, seed: int = 3):
    """Three cameras on the ring, 20 Hz, 3 px noise; velocity errors after the first 10 s, and the
    IMM's probability of the manoeuvring model per step."""
    rng = np.random.default_rng(seed)
    ukf = TargetUKF(cfg, CAM)
    offsets = camera_offsets(3)
    ve, agile = [], []
    for k in range(int(seconds * 20)):
        t = k * 0.05
        p, v = target(t)
        ukf.update([observe(p, p + off, t, rng, sigma_px=3.0) for off in offsets], t)
        if t >= 10.0:
            ve.append(ukf.vel_ned_m_s - v)
            agile.append(np.nan if ukf.mode_probabilities is None else ukf.mode_probabilities[1])
    return np.array(ve), np.array(agile)


STOP_AND_GO = StopAndGoMotion(heading_rad=0.5, speed_m_s=8.0, accel_m_s2=3.0, go_s=8.0, stop_s=4.0)


def _stop_and_go(t):
    return STOP_AND_GO.state(t)


def test_imm_beats_both_of_its_models_on_a_stop_and_go_car():
    base = dict(pixel_noise_px=3.0, jerk_noise_m_s3=0.2)
    smooth, _ = _track(EstimatorConfig(motion_model="ca", **base), _stop_and_go, 70.0)
    agile, _ = _track(EstimatorConfig(motion_model="ca", pixel_noise_px=3.0, jerk_noise_m_s3=3.0),
                      _stop_and_go, 70.0)
    imm, p_agile = _track(EstimatorConfig(motion_model="imm", imm_agile_jerk_noise_m_s3=3.0, **base),
                          _stop_and_go, 70.0)
    assert rms(imm) < 0.85 * rms(smooth), (rms(imm), rms(smooth))
    assert rms(imm) < rms(agile), (rms(imm), rms(agile))
    # the manoeuvring model takes over while the car brakes or pulls away, and lets go while it cruises
    assert np.nanmax(p_agile) > 0.5 and np.nanmin(p_agile) < 0.2


def test_imm_is_as_smooth_as_the_smooth_model_on_a_steady_turn():
    base = dict(pixel_noise_px=3.0, jerk_noise_m_s3=0.2)
    smooth, _ = _track(EstimatorConfig(motion_model="ca", **base), turning_target, 40.0)
    imm, _ = _track(EstimatorConfig(motion_model="imm", imm_agile_jerk_noise_m_s3=3.0, **base),
                    turning_target, 40.0)
    assert rms(imm) < 1.3 * rms(smooth), (rms(imm), rms(smooth))


def test_imm_filter_survives_dropout_and_fusion_and_reports_probabilities():
    cfg = EstimatorConfig(motion_model="imm")
    ukf = TargetUKF(cfg, CAM)
    assert ukf.mode_probabilities is None
    rng = np.random.default_rng(5)
    p, _ = _stop_and_go(0.0)
    ukf.update([observe(p, p + camera_offsets(1)[0], 0.0, rng)], 0.0)
    mu = ukf.mode_probabilities
    assert mu is not None and mu.sum() == pytest.approx(1.0)
    ukf.predict(5.0)  # a long dropout: the chain mixes towards ½ / ½, the covariance grows
    assert np.all(np.isfinite(ukf.P)) and np.all(np.linalg.eigvalsh(ukf.P) > 0)
    w = ukf.fuse(ukf.estimate())
    assert 0.0 <= w <= 1.0 and np.all(np.isfinite(ukf.x))



def _fused_track(cfg: EstimatorConfig, target, seconds: float, fuse_every_s: float | None, seed: int = 4):
    """Two vehicles' filters on the same three cameras' detections (20 Hz, 3 px: each has the others' as
    rays), the first fusing the second's [p, v] share every ``fuse_every_s`` (None: never), as the agent
    does; the first one's velocity errors after 10 s."""
    rng = np.random.default_rng(seed)
    own, neighbour = TargetUKF(cfg, CAM), TargetUKF(cfg, CAM)
    offsets = camera_offsets(3)
    ve, next_fuse = [], 10.0
    for k in range(int(seconds * 20)):
        t = k * 0.05
        p, v = target(t)
        obs = [observe(p, p + off, t, rng, sigma_px=3.0) for off in offsets]
        own.update(obs, t)
        neighbour.update(obs, t)
        if fuse_every_s is not None and t >= next_fuse:
            share = neighbour.estimate()
            own.fuse(TargetEstimate(share.t_s, share.mean[:6], share.cov[:6, :6]))
            next_fuse += fuse_every_s
        if t >= 10.0:
            ve.append(own.vel_ned_m_s - v)
    return np.array(ve)


def test_fusing_a_neighbours_share_keeps_the_imms_models_apart():
    """A neighbour's share of the same detections adds nothing, and fusing it once a second must not
    cost the IMM its smooth model (it did when the fusion collapsed both models onto the mixture: the
    velocity error RMS on this turn was 15 % larger with the fusion than without)."""
    cfg = EstimatorConfig(motion_model="imm", pixel_noise_px=3.0)
    alone = _fused_track(cfg, turning_target, 60.0, None)
    fused = _fused_track(cfg, turning_target, 60.0, 1.0)
    assert rms(fused) < 1.1 * rms(alone), (rms(fused), rms(alone))

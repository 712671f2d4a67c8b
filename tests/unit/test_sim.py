"""Pure closed-loop simulation: the paper case converges, e decays at rate λ, degenerate runs stay finite."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_ctl.config import ControlConfig, CoreConfig, LimitsConfig, SwarmConfig
from swarm_ctl.errors import ConfigError
from swarm_ctl.sim import (
    EA_THRESHOLD,
    Scenario,
    format_summary,
    paper_core_config,
    paper_target_velocity,
    run_paper_case,
    simulate,
    summary,
)

WIDE = LimitsConfig(max_speed_xy_m_s=1e3, max_speed_up_m_s=1e3, max_speed_down_m_s=1e3, max_accel_xy_m_s2=1e5,
                    max_yaw_rate_deg_s=1e4, max_gimbal_rate_deg_s=1e4)


@pytest.fixture(scope="module")
def paper_run():
    return run_paper_case()


def test_paper_case_centres_every_target_by_iteration_40(paper_run):
    result, s = paper_run
    assert result.e_a.shape == (200, 3)
    # the metric comes from the simulated camera: the target is in every image from then on
    assert result.seen[40:].all()
    assert np.all(result.e_a[40:] < EA_THRESHOLD)
    assert np.all(result.e_a[60:] < EA_THRESHOLD)
    assert s.converged_iteration is not None and s.converged_iteration <= 40


def test_paper_case_matches_the_target_speed_from_iteration_60(paper_run):
    result, s = paper_run
    vq = np.linalg.norm(result.target_vel_ned_m_s, axis=1)
    assert vq[-1] == pytest.approx(19.9, abs=0.01)  # ‖v_q‖ = t: the limits of the paper case allow it
    speed = np.linalg.norm(result.vel_ned_m_s, axis=2)
    assert np.all(np.abs(speed[60:] - vq[60:, None]) < 0.05 * vq[60:, None])
    assert s.max_speed_error_from_60 < 0.05
    assert s.speed_matched_iteration is not None and s.speed_matched_iteration <= 60


def test_paper_case_formation_and_ranges(paper_run):
    result, s = paper_run
    assert max(s.final_e_z) < 1e-3  # at d_q = 100 m
    assert s.min_separation_m > 50.0
    assert s.final_effective_view_deg == pytest.approx(240.0)  # 3 cameras, no overlap
    altitude = -result.pos_ned_m[-1, :, 2]
    assert np.allclose(altitude, 50.0, atol=0.5)
    text = format_summary(s)
    assert f"iteration {s.converged_iteration}" in text and "speed ratio" in text


def test_paper_case_with_the_papers_constant_gain_converges_by_60():
    _, s = run_paper_case(cfg=paper_core_config(control=ControlConfig()))
    assert s.converged_iteration is not None and s.converged_iteration <= 60


@pytest.mark.parametrize("share", [False, True])
def test_paper_case_with_the_ukf_and_noisy_detections_converges(share):
    _, s = run_paper_case(estimator="ukf", pixel_noise_px=1.0, dropout_prob=0.1, share_detections=share,
                          rng=np.random.default_rng(11))
    assert s.converged_iteration is not None and s.converged_iteration <= 60
    assert max(s.final_e_z) < 0.1


def test_paper_mode_runs_the_paper_case():
    _, s = run_paper_case(cfg=paper_core_config(control=ControlConfig(mode="paper")))
    assert s.converged_iteration is not None and s.converged_iteration <= 60


def test_error_decays_exponentially_at_rate_lambda():
    """Static target, small initial error, nothing saturates: e(t) = e(0) exp(−λ t) component-wise."""
    lam, dt, steps = 1.0, 0.01, 200
    cfg = CoreConfig(limits=WIDE, control=ControlConfig(lambda_gain=lam, dt_s=dt, altitude_gain=0.0),
                     swarm=SwarmConfig(k_gain=0.0))
    p0 = np.array([-95.0, 10.0, -50.0])  # 105.6 m from the target: e3 ≠ 0
    look_yaw = math.atan2(-p0[1], -p0[0])
    look_pitch = -math.atan2(50.0, math.hypot(p0[0], p0[1]))
    sc = Scenario(uav_pos_ned_m=(tuple(p0),), uav_yaw_rad=(look_yaw + 0.06,),
                  gimbal_pitch_rad=look_pitch - 0.04, target_velocity=lambda t: np.zeros(3), steps=steps)
    r = simulate(cfg, sc)
    assert (r.reason == "track").all()
    e = r.e[:, 0, :]
    t = r.t_s
    expect = e[0][None, :] * np.exp(-lam * t)[:, None]
    for i in range(3):
        assert abs(e[0, i]) > 1e-4
        assert np.allclose(e[:, i], expect[:, i], rtol=0.03, atol=1e-3 * abs(e[0, i]))
    # the fitted rate of ‖e‖
    rate = -np.polyfit(t, np.log(np.linalg.norm(e, axis=1)), 1)[0]
    assert rate == pytest.approx(lam, rel=0.02)


def test_more_uavs_and_a_uav_above_the_target_stay_finite():
    angles = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    pos = tuple((120.0 * math.cos(a), 120.0 * math.sin(a), -50.0) for a in angles)
    pos = pos[:5] + ((0.0, 0.0, -50.0),)  # the last one hovers straight above the target
    sc = Scenario(uav_pos_ned_m=pos, uav_yaw_rad=(0.0,) * 6, steps=120)
    r = simulate(paper_core_config(), sc)
    for arr in (r.pos_ned_m, r.vel_ned_m_s, r.yaw_rad, r.gimbal_pitch_rad, r.e):
        assert np.all(np.isfinite(arr))
    s = summary(r)
    assert s.min_separation_m > 0


def test_noise_and_dropout_are_reproducible_with_the_injected_generator():
    a, _ = run_paper_case(pixel_noise_px=2.0, dropout_prob=0.3, rng=np.random.default_rng(5))
    b, _ = run_paper_case(pixel_noise_px=2.0, dropout_prob=0.3, rng=np.random.default_rng(5))
    assert np.array_equal(a.pos_ned_m, b.pos_ned_m)
    assert (a.reason == "track_estimate").any()  # dropped detections fall back to the estimate


def test_paper_target_velocity():
    assert np.allclose(paper_target_velocity(2.0), [abs(2 * math.sin(2)), abs(2 * math.cos(2)), 0])


@pytest.mark.parametrize("kwargs", [{"estimator": "oracle"}, {"pixel_noise_px": 1.0}, {"dropout_prob": 2.0},
                                    {"estimate_truth": "position"},  # needs estimator="ukf"
                                    {"estimator": "ukf", "estimate_truth": "yaw"}])
def test_bad_simulation_options_raise(kwargs):
    with pytest.raises(ConfigError):
        simulate(paper_core_config(), Scenario(steps=2), **kwargs)


def test_bad_scenarios_raise():
    with pytest.raises(ConfigError):
        Scenario(uav_pos_ned_m=((0.0, 0.0),))
    with pytest.raises(ConfigError):
        Scenario(uav_yaw_rad=(0.0,))
    with pytest.raises(ConfigError):
        Scenario(steps=0)


def test_a_lagging_velocity_loop_still_centres_the_targets():
    """First-order velocity lag τ = 0.3 s (a PX4-like velocity loop); the rates compensate it."""
    _, s = run_paper_case(velocity_lag_s=0.3)
    assert s.converged_iteration is not None and s.converged_iteration <= 40


def test_px4_default_limits_still_centre_a_target_that_outruns_the_uavs():
    """12 m/s < ‖v_q‖ = t late in the run: ranges grow but the saturation-aware rates keep e_a small."""
    r, s = run_paper_case(cfg=CoreConfig())
    assert s.converged_iteration is not None and s.converged_iteration <= 60
    assert np.all(np.linalg.norm(r.vel_ned_m_s[:, :, :2], axis=2) <= 12.0 + 1e-9)


class _ExactVehicles:
    """A vehicle model that flies every setpoint exactly (``velocity_lag_s = 0``), counting its calls."""

    def __init__(self, pos, yaw):
        self.pos, self.yaw, self.calls = np.array(pos, float), np.array(yaw, float), 0

    def step(self, vel_cmd, yaw_rate, dt_s):
        self.calls += 1
        self.pos = self.pos + np.asarray(vel_cmd) * dt_s
        self.yaw = self.yaw + np.asarray(yaw_rate) * dt_s
        return self.pos, np.array(vel_cmd, float), self.yaw


def test_a_vehicle_model_flies_the_commands_instead_of_the_lag():
    """``vehicle_model``: one step() per control step from the scenario's start; one that flies the
    setpoints exactly reproduces a run with a vanishing lag (which also tells the controller the
    velocity flown)."""
    sc = Scenario(steps=60)
    model = _ExactVehicles(sc.uav_pos_ned_m, sc.uav_yaw_rad)
    r_model = simulate(paper_core_config(), sc, vehicle_model=model)
    r_plain = simulate(paper_core_config(), sc, velocity_lag_s=1e-9)
    assert model.calls == 60
    assert np.allclose(r_model.pos_ned_m, r_plain.pos_ned_m, atol=1e-6)
    assert np.allclose(r_model.vel_ned_m_s, r_plain.vel_ned_m_s, atol=1e-6)
    r_lag = simulate(paper_core_config(), sc, velocity_lag_s=0.5)  # and a lag is not what it flies
    assert not np.allclose(r_model.pos_ned_m, r_lag.pos_ned_m, atol=0.1)


@pytest.mark.parametrize("half", ["position", "velocity"])
def test_estimate_truth_replaces_one_half_of_the_estimate(half):
    r = simulate(paper_core_config(), Scenario(steps=40), estimator="ukf", pixel_noise_px=2.0,
                 estimate_truth=half, rng=np.random.default_rng(3))
    true_p = np.broadcast_to(r.target_pos_ned_m[:, None, :], r.est_pos_ned_m.shape)
    true_v = np.broadcast_to(r.target_vel_ned_m_s[:, None, :], r.est_vel_ned_m_s.shape)
    kept, other = (r.est_pos_ned_m, r.est_vel_ned_m_s) if half == "position" else (r.est_vel_ned_m_s,
                                                                                  r.est_pos_ned_m)
    assert np.allclose(kept, true_p if half == "position" else true_v)
    assert not np.allclose(other, true_v if half == "position" else true_p)  # the other half is estimated

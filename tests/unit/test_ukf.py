"""Target UKF (swarm_ctl.estimation: target_ukf, motion, observation, fusion): convergence, dropouts,
gating, rejection reasons, linear oracles (exact CV prediction, linear ground update, EKF limit), NEES
consistency and covariance-intersection fusion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_ctl.config import CameraConfig, EstimatorConfig
from swarm_ctl.errors import DegenerateGeometry, EstimatorError
from swarm_ctl.estimation.fusion import covariance_intersection, partial_covariance_intersection
from swarm_ctl.estimation.motion import (
    ca_process_noise,
    ca_transition,
    cv_predict,
    cv_process_noise,
    cv_transition,
    kinematic_predict,
)
from swarm_ctl.estimation.observation import CameraObservation
from swarm_ctl.estimation.results import TargetEstimate
from swarm_ctl.estimation.target_ukf import TargetUKF
from swarm_ctl.geometry.frames import look_at_yaw_pitch, ned_to_camera, rot_ned_from_camera

CAM = CameraConfig().model()
DT = 0.1
ALT_DOWN = -50.0


# --- synthetic world -------------------------------------------------------------------------------
def cv_target(t: float, p0=(0.0, 0.0, 0.0), v=(5.0, 2.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(v, float)
    return np.asarray(p0, float) + v * t, v


def turning_target(t: float, radius_m: float = 40.0, speed_m_s: float = 8.0) -> tuple[np.ndarray, np.ndarray]:
    w = speed_m_s / radius_m
    p = np.array([radius_m * math.sin(w * t), radius_m * (1.0 - math.cos(w * t)), 0.0])
    v = np.array([speed_m_s * math.cos(w * t), speed_m_s * math.sin(w * t), 0.0])
    return p, v


def camera_offsets(n: int, horiz_m: float = 86.6, first_deg: float = 200.0) -> np.ndarray:
    """n cameras evenly around the target, 100 m slant range at 50 m altitude."""
    ang = np.radians(first_deg) + 2 * np.pi * np.arange(n) / n
    return np.stack([horiz_m * np.cos(ang), horiz_m * np.sin(ang), np.full(n, ALT_DOWN)], axis=1)


def observe(p_true, cam_pos, t_s, rng, sigma_px=2.0, point_at=None) -> CameraObservation:
    """A detection of ``p_true`` by a camera at ``cam_pos`` looking at ``point_at`` (default: the truth)."""
    yaw, pitch = look_at_yaw_pitch(cam_pos, p_true if point_at is None else point_at)
    R_NC = rot_ned_from_camera(yaw, pitch)
    uv = CAM.project(ned_to_camera(p_true, cam_pos, R_NC)) + rng.normal(0.0, sigma_px, 2)
    return CameraObservation(uv, cam_pos, R_NC, t_s)


def run(ukf: TargetUKF, target, offsets, rng, steps: int, t0: float = 0.0, dropout=None):
    """Run ``steps`` 10 Hz updates; cameras follow the true target at fixed offsets (as the swarm does)
    and point at it with a 3 m aiming error. Returns arrays of position/velocity errors and sigmas."""
    pos_err, vel_err, sig = [], [], []
    for k in range(steps):
        t = t0 + k * DT
        p, v = target(t)
        if dropout is not None and dropout[0] <= t < dropout[1]:
            ukf.predict(t)
        else:
            aim = p + rng.normal(0.0, 3.0, 3) * np.array([1, 1, 0])
            obs = [observe(p, p + off, t, rng, point_at=aim) for off in offsets]
            res = ukf.update(obs, t)
            assert not res.rejected or all(r.reason == "gated" for r in res.rejected), res
        pos_err.append(ukf.pos_ned_m - p)
        vel_err.append(ukf.vel_ned_m_s - v)
        sig.append(ukf.pos_sigma_m)
    return np.array(pos_err), np.array(vel_err), np.array(sig)


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(a**2, axis=-1))))


# --- convergence -----------------------------------------------------------------------------------
def test_one_camera_with_ground_prior_converges_on_constant_velocity_target():
    rng = np.random.default_rng(11)
    ukf = TargetUKF(EstimatorConfig(accel_noise_m_s2=0.5), CAM)
    pe, ve, _ = run(ukf, cv_target, camera_offsets(1), rng, steps=300)
    # first update initialised the filter from the ray / ground-plane intersection
    assert rms(pe[-100:]) < 0.8
    assert rms(ve[-100:]) < 0.6
    assert np.all(np.abs(pe[-100:, 2]) < 0.5)  # on the ground


def test_one_camera_with_ground_prior_tracks_turning_target():
    rng = np.random.default_rng(12)
    ukf = TargetUKF(EstimatorConfig(), CAM)
    pe, ve, _ = run(ukf, turning_target, camera_offsets(1), rng, steps=300)
    assert rms(pe[-150:]) < 1.2
    assert rms(ve[-150:]) < 2.0  # 8 m/s on a 40 m circle; velocity noise is set by accel_noise_m_s2


def test_three_cameras_without_ground_prior_converge_constant_velocity():
    rng = np.random.default_rng(13)
    ukf = TargetUKF(EstimatorConfig(ground_prior=False, accel_noise_m_s2=0.5), CAM)
    pe, ve, sig = run(ukf, cv_target, camera_offsets(3), rng, steps=300)
    assert rms(pe[-100:]) < 0.6
    assert rms(ve[-100:]) < 0.6
    assert sig[-1, 2] < 0.5  # the height is observed by triangulation alone


def test_three_cameras_without_ground_prior_track_turning_target():
    rng = np.random.default_rng(14)
    ukf = TargetUKF(EstimatorConfig(ground_prior=False), CAM)
    pe, ve, _ = run(ukf, turning_target, camera_offsets(3), rng, steps=300)
    assert rms(pe[-150:]) < 0.8
    assert rms(ve[-150:]) < 2.0


def test_single_camera_without_ground_prior_cannot_initialise():
    rng = np.random.default_rng(15)
    ukf = TargetUKF(EstimatorConfig(ground_prior=False), CAM)
    p, _ = cv_target(0.0)
    res = ukf.update([observe(p, p + camera_offsets(1)[0], 0.0, rng)], 0.0)
    assert not ukf.initialised
    assert res.accepted == () and res.reasons == {0: "not_initialised"}


def test_initialise_from_observation_ray_ground_intersection_is_exact_without_noise():
    rng = np.random.default_rng(16)
    ukf = TargetUKF(EstimatorConfig(), CAM)
    p = np.array([12.0, -7.0, 0.0])
    obs = observe(p, p + np.array([-60.0, 30.0, -50.0]), 2.0, rng, sigma_px=0.0, point_at=p + 5.0)
    ukf.initialise_from_observation(obs)
    np.testing.assert_allclose(ukf.pos_ned_m, p, atol=1e-9)
    np.testing.assert_allclose(ukf.vel_ned_m_s, 0.0)
    assert ukf.t_s == 2.0 and ukf.initialised
    assert ukf.pos_sigma_m[2] == pytest.approx(EstimatorConfig().ground_sigma_m)


def test_initialise_from_several_observations_triangulates_off_the_ground():
    rng = np.random.default_rng(17)
    ukf = TargetUKF(EstimatorConfig(ground_prior=False), CAM)
    p = np.array([3.0, 4.0, -10.0])  # 10 m above the ground plane
    obs = [observe(p, p + off, 1.0, rng, sigma_px=0.0) for off in camera_offsets(3)]
    ukf.initialise_from_observation(obs)
    np.testing.assert_allclose(ukf.pos_ned_m, p, atol=1e-6)


def test_initialise_from_observation_above_horizon_raises():
    ukf = TargetUKF(EstimatorConfig(), CAM)
    R_NC = rot_ned_from_camera(0.0, math.radians(20.0))  # looking up
    with pytest.raises(DegenerateGeometry) as info:
        ukf.initialise_from_observation(CameraObservation(np.array([320.5, 240.5]), np.array([0, 0, -50.0]),
                                                          R_NC, 0.0))
    assert info.value.reason == "ray_misses_ground"


# --- dropouts --------------------------------------------------------------------------------------
def test_survives_two_second_dropout_and_reconverges():
    rng = np.random.default_rng(21)
    ukf = TargetUKF(EstimatorConfig(), CAM)
    pe, ve, sig = run(ukf, turning_target, camera_offsets(1), rng, steps=250, dropout=(15.0, 17.0))
    k0, k1 = 150, 170  # indices of the dropout
    horiz_sig = np.linalg.norm(sig[:, :2], axis=1)
    assert np.all(np.diff(horiz_sig[k0:k1]) > 0)  # covariance grows while predicting only
    assert horiz_sig[k1 - 1] > 2.0 * horiz_sig[k0 - 1]
    assert np.linalg.norm(pe[k1 - 1]) < 10.0  # the prediction stayed usable
    assert rms(pe[k1 + 20:]) < 2.0  # re-converged within 2 s of the detections coming back
    assert horiz_sig[-1] < 1.5 * horiz_sig[k0 - 1]


def test_predict_to_absolute_time_with_variable_dt():
    ukf = TargetUKF(EstimatorConfig(), CAM)
    ukf.initialise([0, 0, 0], [2.0, -1.0, 0.0], t_s=10.0, pos_sigma_m=1.0, vel_sigma_m_s=0.5)
    ukf.predict(10.3)
    ukf.predict(10.3)  # same time: no-op
    ukf.predict(12.0)
    np.testing.assert_allclose(ukf.pos_ned_m, [4.0, -2.0, 0.0])
    assert ukf.t_s == 12.0
    with pytest.raises(EstimatorError, match="backwards"):
        ukf.predict(11.0)


def test_empty_update_is_prediction_plus_ground_prior():
    ukf = TargetUKF(EstimatorConfig(), CAM)
    ukf.initialise([0, 0, 3.0], [1.0, 0, 0], t_s=0.0)
    res = ukf.update([], 1.0)
    assert res.accepted == () and res.rejected == () and res.ground_prior
    assert ukf.t_s == 1.0 and ukf.pos_ned_m[0] == pytest.approx(1.0)
    assert abs(ukf.pos_ned_m[2]) < 0.1  # pulled onto the ground plane


# --- gating and rejection reasons -----------------------------------------------------------------
def _converged_filter(seed: int, n_cams: int = 1, cfg: EstimatorConfig | None = None):
    rng = np.random.default_rng(seed)
    ukf = TargetUKF(cfg or EstimatorConfig(), CAM)
    run(ukf, cv_target, camera_offsets(n_cams), rng, steps=100)
    return ukf, rng


def _predicted_copy(ukf: TargetUKF, t_s: float) -> TargetUKF:
    twin = TargetUKF(ukf.cfg, CAM)
    twin.set_state(ukf.x, ukf.P, ukf.t_s)
    twin.predict(t_s)
    return twin


def test_outlier_is_gated_and_does_not_move_the_estimate():
    cfg = EstimatorConfig(ground_prior=False)
    ukf, rng = _converged_filter(31, n_cams=3, cfg=cfg)
    t = 10.0
    p, _ = cv_target(t)
    obs = [observe(p, p + off, t, rng) for off in camera_offsets(3)]
    bad = CameraObservation(obs[1].uv_px + np.array([60.0, -45.0]), obs[1].cam_pos_ned_m, obs[1].R_NC, t)
    twin = TargetUKF(cfg, CAM)
    twin.set_state(ukf.x, ukf.P, ukf.t_s)
    res = ukf.update([obs[0], bad, obs[2]], t)
    assert res.accepted == (0, 2)
    assert res.reasons == {1: "gated"}
    assert res.mahalanobis2[1] > cfg.gate_chi2 > max(res.mahalanobis2[0], res.mahalanobis2[2])
    # identical to an update with the two good cameras only
    twin.update([obs[0], obs[2]], t)
    np.testing.assert_allclose(ukf.x, twin.x, atol=1e-9)
    np.testing.assert_allclose(ukf.P, twin.P, atol=1e-9)


def test_single_camera_outlier_leaves_prediction_plus_ground_prior():
    ukf, rng = _converged_filter(32)
    t = 10.0
    p, _ = cv_target(t)
    good = observe(p, p + camera_offsets(1)[0], t, rng)
    bad = CameraObservation(good.uv_px + np.array([0.0, 120.0]), good.cam_pos_ned_m, good.R_NC, t)
    twin = _predicted_copy(ukf, t)
    twin.update([], t)
    res = ukf.update([bad], t)
    assert res.reasons == {0: "gated"} and res.accepted == ()
    np.testing.assert_allclose(ukf.x, twin.x, atol=1e-9)


def test_nan_stale_future_outside_and_behind_are_rejected_with_reasons():
    ukf, rng = _converged_filter(33)
    t = 10.0
    p, _ = cv_target(t)
    cam_pos = p + camera_offsets(1)[0]
    good = observe(p, cam_pos, t, rng)
    nan_uv = CameraObservation(np.array([np.nan, 200.0]), cam_pos, good.R_NC, t)
    inf_pose = CameraObservation(good.uv_px, np.array([np.inf, 0.0, -50.0]), good.R_NC, t)
    stale = CameraObservation(good.uv_px, cam_pos, good.R_NC, t - 0.6)
    future = CameraObservation(good.uv_px, cam_pos, good.R_NC, t + 0.2)
    outside = CameraObservation(np.array([700.0, 100.0]), cam_pos, good.R_NC, t)
    yaw, pitch = look_at_yaw_pitch(cam_pos, p)
    away = CameraObservation(good.uv_px, cam_pos, rot_ned_from_camera(yaw + math.pi, -pitch), t)
    res = ukf.update([nan_uv, good, inf_pose, stale, future, outside, away], t)
    assert res.accepted == (1,)
    assert res.reasons == {0: "nonfinite", 2: "nonfinite", 3: "stale", 4: "future", 5: "outside_image",
                           6: "behind_camera"}
    assert np.all(np.isfinite(ukf.x)) and np.all(np.isfinite(ukf.P))


def test_late_but_not_stale_observations_are_applied_in_time_order():
    ukf, rng = _converged_filter(34)
    p1, _ = cv_target(10.0)
    p2, _ = cv_target(10.2)
    off = camera_offsets(1)[0]
    o1 = observe(p1, p1 + off, 10.0, rng)
    o2 = observe(p2, p2 + off, 10.2, rng)
    res = ukf.update([o2, o1], 10.3)
    assert res.accepted == (0, 1)
    assert ukf.t_s == pytest.approx(10.3)
    p3, _ = cv_target(10.3)
    assert np.linalg.norm(ukf.pos_ned_m - p3) < 2.0


# --- caller bugs raise --------------------------------------------------------------------------------
def test_caller_bugs_raise_estimator_error():
    R = np.eye(3)
    with pytest.raises(EstimatorError, match="uv_px"):
        CameraObservation(np.zeros(3), np.zeros(3), R, 0.0)
    with pytest.raises(EstimatorError, match="R_NC"):
        CameraObservation(np.zeros(2), np.zeros(3), np.eye(2), 0.0)
    with pytest.raises(EstimatorError, match="sigma_px"):
        CameraObservation(np.zeros(2), np.zeros(3), R, 0.0, sigma_px=0.0)
    ukf = TargetUKF(EstimatorConfig(), CAM)
    with pytest.raises(EstimatorError, match="initialised"):
        ukf.predict(1.0)
    obs = CameraObservation(np.array([320.0, 240.0]), np.zeros(3), R, 0.0)
    with pytest.raises(EstimatorError, match="sequence"):
        ukf.update(obs, 0.0)  # type: ignore[arg-type]
    with pytest.raises(EstimatorError, match="observations\\[0\\]"):
        ukf.update([np.zeros(2)], 0.0)  # type: ignore[list-item]
    ukf.initialise([0, 0, 0], [0, 0, 0], t_s=5.0)
    with pytest.raises(EstimatorError, match="backwards"):
        ukf.update([], 4.0)
    with pytest.raises(EstimatorError, match="pos_ned_m"):
        ukf.initialise([0, 0], [0, 0, 0], t_s=0.0)
    with pytest.raises(EstimatorError, match="positive definite"):
        ukf.set_state(np.zeros(6), -np.eye(6), 0.0)
    with pytest.raises(EstimatorError):
        TargetUKF(EstimatorConfig(), object())  # type: ignore[arg-type]


# --- linear oracles and consistency ---------------------------------------------------------------
def test_ukf_prediction_equals_linear_kf_prediction():
    rng = np.random.default_rng(41)
    A = rng.normal(size=(6, 6))
    P0 = A @ A.T + 0.5 * np.eye(6)
    x0 = rng.normal(size=6) * 10
    ukf = TargetUKF(EstimatorConfig(), CAM)
    ukf.set_state(x0, P0, 1.0)
    ukf.predict(1.37)
    x_kf, P_kf = cv_predict(x0, P0, 0.37, EstimatorConfig().accel_noise_m_s2)
    F = cv_transition(0.37)
    np.testing.assert_allclose(x_kf, F @ x0)
    np.testing.assert_allclose(ukf.x, x_kf, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(ukf.P, P_kf, rtol=1e-9, atol=1e-9)


def test_process_noise_is_additive_over_split_intervals():
    # continuous white acceleration: predicting 0.2 s in one step == two 0.1 s steps
    x0, P0 = np.zeros(6), np.eye(6)
    xa, Pa = cv_predict(x0, P0, 0.2, 3.0)
    xb, Pb = cv_predict(*cv_predict(x0, P0, 0.1, 3.0), 0.1, 3.0)
    np.testing.assert_allclose(Pa, Pb, atol=1e-12)
    Q = cv_process_noise(0.1, 3.0)
    assert Q[0, 0] == pytest.approx(9 * 0.1**3 / 3) and Q[0, 3] == pytest.approx(9 * 0.1**2 / 2)
    assert Q[3, 3] == pytest.approx(0.9) and np.allclose(Q, Q.T)


def test_ground_prior_update_equals_linear_kf_update():
    rng = np.random.default_rng(42)
    A = rng.normal(size=(6, 6))
    P0 = A @ A.T + np.eye(6)
    x0 = rng.normal(size=6)
    cfg = EstimatorConfig(ground_down_m=1.5, ground_sigma_m=0.7)
    ukf = TargetUKF(cfg, CAM)
    ukf.set_state(x0, P0, 0.0)
    ukf.update([], 0.0)  # only the ground pseudo-measurement d = 1.5 ± 0.7
    H = np.array([[0, 0, 1.0, 0, 0, 0]])
    S = H @ P0 @ H.T + cfg.ground_sigma_m**2
    K = P0 @ H.T / S
    x_kf = x0 + (K * (cfg.ground_down_m - x0[2])).ravel()
    P_kf = P0 - K @ H @ P0
    np.testing.assert_allclose(ukf.x, x_kf, atol=1e-10)
    np.testing.assert_allclose(ukf.P, P_kf, atol=1e-10)


def _numerical_jacobian(f, x, eps=1e-6):
    f0 = f(x)
    J = np.zeros((f0.size, x.size))
    for i in range(x.size):
        dx = np.zeros_like(x)
        dx[i] = eps
        J[:, i] = (f(x + dx) - f(x - dx)) / (2 * eps)
    return J


def test_camera_update_approaches_ekf_for_small_covariance():
    """With a tight prior the UT is a linearisation: the stacked 2-camera + ground update must match
    the EKF update built from finite differences of the shared pinhole projection."""
    rng = np.random.default_rng(43)
    cfg = EstimatorConfig(pixel_noise_px=2.0)
    p = np.array([5.0, -3.0, 0.0])
    offs = camera_offsets(2)
    obs = [observe(p, p + off, 0.0, rng, point_at=p + np.array([2.0, 1.0, 0.0])) for off in offs]
    x0 = np.concatenate([p + np.array([0.05, -0.04, 0.01]), [1.0, 0.5, 0.0]])
    P0 = np.diag([0.02, 0.03, 0.01, 0.01, 0.01, 0.01]) ** 2 * 100

    def h(x):
        zs = [CAM.project(ned_to_camera(x[:3], o.cam_pos_ned_m, o.R_NC)) for o in obs]
        return np.concatenate(zs + [x[2:3]])

    H = _numerical_jacobian(h, x0)
    R = np.diag([4.0, 4.0, 4.0, 4.0, cfg.ground_sigma_m**2])
    z = np.concatenate([o.uv_px for o in obs] + [[cfg.ground_down_m]])
    S = H @ P0 @ H.T + R
    K = P0 @ H.T @ np.linalg.inv(S)
    x_ekf = x0 + K @ (z - h(x0))
    P_ekf = P0 - K @ S @ K.T

    ukf = TargetUKF(cfg, CAM)
    ukf.set_state(x0, P0, 0.0)
    res = ukf.update(obs, 0.0)
    assert res.accepted == (0, 1)
    np.testing.assert_allclose(ukf.x, x_ekf, atol=2e-4)
    np.testing.assert_allclose(ukf.P, P_ekf, rtol=2e-3, atol=1e-8)


def test_nees_is_consistent_over_seeds():
    """Truth drawn from the filter's own CV + white-acceleration model; 3 cameras, no ground prior.
    The average normalised estimation error squared (6 dof) must sit in its χ² band."""
    cfg = EstimatorConfig(ground_prior=False, accel_noise_m_s2=1.0, pixel_noise_px=2.0)
    nees = []
    for seed in range(16):
        rng = np.random.default_rng(100 + seed)
        x = np.array([0.0, 0.0, 0.0, 4.0, -2.0, 0.0])
        Q = cv_process_noise(DT, cfg.accel_noise_m_s2)
        Lq = np.linalg.cholesky(Q)
        F = cv_transition(DT)
        ukf = TargetUKF(cfg, CAM)
        P0 = np.diag([3.0, 3.0, 3.0, 2.0, 2.0, 2.0]) ** 2
        ukf.set_state(x + np.linalg.cholesky(P0) @ rng.normal(size=6), P0, 0.0)
        for k in range(1, 80):
            x = F @ x + Lq @ rng.normal(size=6)
            obs = [observe(x[:3], x[:3] + off, k * DT, rng, sigma_px=cfg.pixel_noise_px)
                   for off in camera_offsets(3)]
            ukf.update(obs, k * DT)
            if k >= 40:
                e = ukf.x - x
                nees.append(float(e @ np.linalg.solve(ukf.P, e)))
    mean_nees = float(np.mean(nees))  # 5.8 with these seeds
    # 16 independent runs × 40 correlated samples: accept a generous band around 6
    assert 4.5 < mean_nees < 8.0, mean_nees


# --- fusion -------------------------------------------------------------------------------------------
def _random_spd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T + 0.3 * np.eye(n))


def test_covariance_intersection_is_consistent_for_any_cross_correlation():
    rng = np.random.default_rng(51)
    for _ in range(25):
        n = 6
        J = _random_spd(rng, 2 * n)  # a joint error covariance with arbitrary cross terms
        Pa, Pb, Pab = J[:n, :n], J[n:, n:], J[:n, n:]
        x, P, w = covariance_intersection(np.zeros(n), Pa, np.ones(n), Pb)
        assert 0.0 <= w <= 1.0
        # the fused error is Ka e_a + Kb e_b with Ka = ω P Pa⁻¹, Kb = (1 − ω) P Pb⁻¹
        Ka = w * P @ np.linalg.inv(Pa)
        Kb = (1 - w) * P @ np.linalg.inv(Pb)
        np.testing.assert_allclose(Ka + Kb, np.eye(n), atol=1e-8)  # unbiased
        true_cov = Ka @ Pa @ Ka.T + Kb @ Pb @ Kb.T + Ka @ Pab @ Kb.T + Kb @ Pab.T @ Ka.T
        assert np.linalg.eigvalsh(P - true_cov).min() > -1e-8
        assert np.trace(P) <= min(np.trace(Pa), np.trace(Pb)) + 1e-9


def test_covariance_intersection_hand_cases():
    # identical estimates: nothing gained (a naive KF sum would halve the covariance)
    P = np.diag([4.0, 1.0])
    x, Pf, _ = covariance_intersection([1.0, 2.0], P, [1.0, 2.0], P)
    np.testing.assert_allclose(x, [1.0, 2.0])
    np.testing.assert_allclose(Pf, P, atol=1e-9)
    # one estimate far better in every direction: it is taken as is (ω = 1)
    x, Pf, w = covariance_intersection([0.0, 0.0], np.eye(2), [5.0, 5.0], 100 * np.eye(2))
    assert w == 1.0
    np.testing.assert_allclose(x, [0.0, 0.0])
    # complementary estimates (good in different axes): fused is better than either in trace
    Pa, Pb = np.diag([1.0, 100.0]), np.diag([100.0, 1.0])
    x, Pf, w = covariance_intersection([0.0, 0.0], Pa, [2.0, 2.0], Pb)
    assert w == pytest.approx(0.5, abs=1e-4)
    assert np.trace(Pf) < 100.0 and np.all(np.diag(Pf) < 2.0 + 1e-6)


def test_covariance_intersection_rejects_bad_input():
    with pytest.raises(EstimatorError, match="cov_b"):
        covariance_intersection(np.zeros(2), np.eye(2), np.zeros(2), np.eye(3))
    with pytest.raises(EstimatorError, match="mean_b"):
        covariance_intersection(np.zeros(2), np.eye(2), [np.nan, 0.0], np.eye(2))
    with pytest.raises(EstimatorError, match="positive definite"):
        covariance_intersection(np.zeros(2), np.eye(2), np.zeros(2), np.diag([1.0, -1.0]))


def test_fuse_neighbour_estimate_at_different_time():
    ukf = TargetUKF(EstimatorConfig(), CAM)
    ukf.initialise([0, 0, 0], [1.0, 0, 0], t_s=2.0, pos_sigma_m=[1.0, 10.0, 1.0], vel_sigma_m_s=1.0)
    neighbour = TargetEstimate(1.9, np.array([0.0, 0.5, 0.0, 1.0, 0.0, 0.0]),
                               np.diag([10.0, 1.0, 1.0, 1.0, 1.0, 1.0]) ** 2)
    before = ukf.P
    w = ukf.fuse(neighbour)
    assert 0.0 < w < 1.0 and ukf.t_s == 2.0
    assert ukf.pos_sigma_m[1] < math.sqrt(before[1, 1])  # gained the neighbour's good axis
    assert np.trace(ukf.P) < np.trace(before)
    newer = TargetEstimate(2.5, ukf.x, ukf.P)
    ukf.fuse(newer)
    assert ukf.t_s == 2.5


def test_wide_uncertainty_reaching_behind_the_camera_is_rejected_not_nan():
    ukf = TargetUKF(EstimatorConfig(), CAM)
    cam_pos = np.array([-5.0, 0.0, -3.0])  # 6 m from the predicted target
    ukf.initialise([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], t_s=0.0, pos_sigma_m=30.0)
    yaw, pitch = look_at_yaw_pitch(cam_pos, np.zeros(3))
    obs = CameraObservation(np.array([320.5, 240.5]), cam_pos, rot_ned_from_camera(yaw, pitch), 0.0)
    res = ukf.update([obs], 0.0)
    assert res.reasons == {0: "depth_uncertain"}
    assert np.all(np.isfinite(ukf.x)) and np.all(np.isfinite(ukf.P))


def test_slightly_indefinite_covariance_is_repaired_by_predict(caplog):
    ukf = TargetUKF(EstimatorConfig(), CAM)
    ukf.initialise([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], t_s=0.0)
    P = ukf.P
    P[0, 3] = P[3, 0] = math.sqrt(P[0, 0] * P[3, 3]) * (1 + 1e-9)  # correlation just above 1
    ukf._ukf.P = P  # simulate round-off damage inside the filter
    with caplog.at_level("WARNING", logger="swarm_ctl.estimation.target_ukf"):
        ukf.predict(0.1)
    assert "clipped" in caplog.text
    assert np.all(np.isfinite(ukf.P)) and np.linalg.eigvalsh(ukf.P).min() > 0


def test_lost_track_is_reinitialised_after_consecutive_gated_updates(caplog):
    """The target 'teleports' 60 m (e.g. the detector locked on after a long occlusion): the gate
    rejects it, and after ``reinit_after_gated`` updates the filter restarts from the detections."""
    rng = np.random.default_rng(61)
    ukf = TargetUKF(EstimatorConfig(), CAM, reinit_after_gated=5)
    run(ukf, cv_target, camera_offsets(1), rng, steps=50)
    jump = np.array([60.0, -40.0, 0.0])

    def jumped(t):
        p, v = cv_target(t)
        return p + jump, v

    results = []
    off = camera_offsets(1)[0]
    for k in range(50, 60):
        t = k * DT
        p, _ = jumped(t)
        cam_pos = p - jump + off  # the camera still flies where the old estimate was ...
        results.append(ukf.update([observe(p, cam_pos, t, rng)], t))  # ... but sees the target
    reasons = [r.reasons.get(0) for r in results]
    assert reasons[:4] == ["gated"] * 4
    assert results[4].initialised_now and results[4].accepted == (0,)
    assert "re-initialised" in caplog.text
    assert all(r.accepted == (0,) for r in results[5:])
    p_now, _ = jumped(59 * DT)
    assert np.linalg.norm(ukf.pos_ned_m - p_now) < 3.0


def test_reinitialisation_can_be_disabled():
    rng = np.random.default_rng(62)
    ukf = TargetUKF(EstimatorConfig(), CAM, reinit_after_gated=0)
    run(ukf, cv_target, camera_offsets(1), rng, steps=30)
    for k in range(30, 50):
        t = k * DT
        p, _ = cv_target(t)
        res = ukf.update([observe(p + np.array([60.0, 0.0, 0.0]), p + camera_offsets(1)[0], t, rng)], t)
        assert res.reasons == {0: "gated"} and not res.initialised_now
    with pytest.raises(EstimatorError, match="reinit_after_gated"):
        TargetUKF(EstimatorConfig(), CAM, reinit_after_gated=-1)


def test_detection_height_puts_the_estimate_on_the_ground_point():
    """A detector that reports a point 0.75 m above the target (a car box's centre): with
    ``detection_height_m`` the estimate is the ground point; without it, it lands ≈ 1.3 m behind it."""
    h = 0.75
    up = np.array([0.0, 0.0, -h])
    cam_off = camera_offsets(1)[0]
    results = {}
    for height in (0.0, h):
        rng = np.random.default_rng(21)
        ukf = TargetUKF(EstimatorConfig(accel_noise_m_s2=0.5, detection_height_m=height), CAM)
        err = []
        for k in range(200):
            t = k * DT
            p, _ = cv_target(t)
            ukf.update([observe(p + up, p + cam_off, t, rng, sigma_px=0.5)], t)
            err.append(ukf.pos_ned_m - p)
        results[height] = np.mean(err[-50:], axis=0)
    horiz_bias = np.linalg.norm(results[0.0][:2])
    assert horiz_bias == pytest.approx(h / math.tan(math.radians(30)), rel=0.15)  # along the line of sight
    assert np.linalg.norm(results[h]) < 0.15


def test_ground_point_pixel_moves_the_detection_to_the_ground_point():
    from swarm_ctl.estimation.observation import ground_point_pixel

    p = np.array([3.0, -2.0, 0.0])
    c = p + camera_offsets(1)[0]
    R = rot_ned_from_camera(*look_at_yaw_pitch(c, p + np.array([1.0, 0.5, 0.0])))
    uv_box = CAM.project(ned_to_camera(p + np.array([0.0, 0.0, -0.75]), c, R))
    uv_ground = CAM.project(ned_to_camera(p, c, R))
    assert np.allclose(ground_point_pixel(uv_box, p, c, R, CAM, 0.75), uv_ground, atol=1e-9)
    assert uv_ground[1] - uv_box[1] > 2.0  # the ground point is lower in the image
    assert np.array_equal(ground_point_pixel(uv_box, p, c, R, CAM, 0.0), uv_box)


def test_a_close_target_seen_from_low_altitude_is_tracked_not_rejected_forever():
    """Regression (issue 10, take-off handover at 6 m, 20 m from the target): a 20 m initial sigma put
    sigma points behind the camera, every detection was 'depth_uncertain' and the filter never updated."""
    rng = np.random.default_rng(5)
    ukf = TargetUKF(EstimatorConfig(detection_height_m=0.75), CAM)
    accepted = 0
    for k in range(100):
        t = k * DT
        p, _ = cv_target(t, v=(3.0, 0.0, 0.0))
        cam = np.array([p[0] - 20.0, 0.0, -6.0])  # 6 m up, 20 m behind the target, following it
        res = ukf.update([observe(p + np.array([0.0, 0.0, -0.75]), cam, t, rng, sigma_px=2.0)], t)
        accepted += len(res.accepted)
    assert accepted >= 95
    assert np.linalg.norm(ukf.pos_ned_m - p) < 1.0
    assert ukf.trace_pos_m2 < 5.0


def test_an_uncertainty_straddling_the_camera_reinitialises_from_the_detections():
    rng = np.random.default_rng(6)
    ukf = TargetUKF(EstimatorConfig(), CAM, reinit_after_gated=5)
    p = np.zeros(3)
    cam = np.array([-20.0, 0.0, -6.0])
    # the spread reaches behind the camera
    ukf.initialise([5.0, 0.0, 0.0], [0, 0, 0], 0.0, pos_sigma_m=25.0, vel_sigma_m_s=5.0)
    reasons = []
    for k in range(1, 12):
        res = ukf.update([observe(p, cam, k * DT, rng)], k * DT)
        reasons.append(res.initialised_now or bool(res.accepted))
    assert any(reasons)  # re-initialised (or accepted) instead of rejecting forever
    assert np.linalg.norm(ukf.pos_ned_m - p) < 2.0


def test_a_shared_ray_is_the_senders_detection_seen_by_a_virtual_camera():
    """``ray_observation``: the ray's points project to the principal point of a camera at its origin
    looking along it; with the neighbours' rays (three cameras 120° apart, each seeing the target
    noisy) the filter's error along one camera's line of sight is far below that camera's own."""
    from swarm_ctl.estimation.observation import observation_ray_ned, ray_observation

    o, pt = np.array([-80.0, 30.0, -50.0]), np.array([5.0, -2.0, 0.0])
    obs = ray_observation(o, pt, 1.0, CAM)
    for s in (0.3, 1.0, 2.5):
        assert CAM.project(obs.R_NC.T @ (o + s * (pt - o) - o)) == pytest.approx([CAM.cu_px, CAM.cv_px])
    assert obs.R_NC.T @ obs.R_NC == pytest.approx(np.eye(3))
    with pytest.raises(EstimatorError):
        ray_observation(o, o, 0.0, CAM)

    def along_los_rms(shared: bool, seed: int = 3) -> float:
        rng = np.random.default_rng(seed)
        ukf = TargetUKF(EstimatorConfig(), CAM)
        offs = camera_offsets(3)
        err = []
        for k in range(300):
            t = k * DT
            p, _ = cv_target(t)
            own = observe(p, p + offs[0], t, rng)
            batch = [own]
            if shared:  # the neighbours' detections, as their rays
                for off in offs[1:]:
                    d = observe(p, p + off, t, rng)
                    ray = 100.0 * observation_ray_ned(d, CAM)
                    batch.append(ray_observation(p + off, p + off + ray, t, CAM))
            ukf.update(batch, t)
            if k >= 100:
                u = -offs[0] / np.linalg.norm(offs[0])
                err.append(float((ukf.pos_ned_m - p) @ u))
        return float(np.sqrt(np.mean(np.square(err))))

    alone, shared = along_los_rms(False), along_los_rms(True)
    assert shared < 0.6 * alone, (alone, shared)


# --- constant-acceleration model ('ca') -------------------------------------------------------------
CA = EstimatorConfig(motion_model="ca")


def figure_eight(t: float, a_m: float = 50.0, lap_s: float = 60.0) -> tuple[np.ndarray, np.ndarray]:
    """Issue 10's course: x = A sin ωt, y = (A/2) sin 2ωt (3.5–7.4 m/s)."""
    w = 2 * math.pi / lap_s
    p = np.array([a_m * math.sin(w * t), 0.5 * a_m * math.sin(2 * w * t), 0.0])
    v = np.array([a_m * w * math.cos(w * t), a_m * w * math.cos(2 * w * t), 0.0])
    return p, v


def test_ca_process_noise_is_additive_over_split_intervals():
    Q = ca_process_noise(0.3, 0.7)
    F2 = ca_transition(0.2)
    Q_split = F2 @ ca_process_noise(0.1, 0.7) @ F2.T + ca_process_noise(0.2, 0.7)
    np.testing.assert_allclose(Q, Q_split, atol=1e-12)
    np.testing.assert_allclose(ca_transition(0.3), ca_transition(0.1) @ F2, atol=1e-12)


def test_ca_prediction_equals_linear_kf_prediction():
    rng = np.random.default_rng(3)
    ukf = TargetUKF(CA, CAM)
    assert ukf.dim_x == 9
    x0 = np.array([1.0, -2.0, 0.0, 3.0, 1.0, 0.0, 0.5, -0.2, 0.0])
    P0 = _random_spd(rng, 9, 0.5)
    ukf.set_state(x0, P0, 1.0)
    ukf.predict(1.37)
    x_kf, P_kf = kinematic_predict(x0, P0, 0.37, CA)
    np.testing.assert_allclose(ukf.x, x_kf, atol=1e-9)
    np.testing.assert_allclose(ukf.P, P_kf, atol=1e-9)
    np.testing.assert_allclose(ukf.accel_ned_m_s2, [0.5, -0.2, 0.0], atol=1e-12)


def test_ca_follows_a_figure_eight_with_less_velocity_error_and_jitter_than_cv():
    """Three cameras, 2 px noise at 10 Hz, the issue-10 course: the CA model's velocity error and its
    tick-to-tick change (what the controller feeds forward) are well below the CV model's."""
    offsets = camera_offsets(3)
    result = {}
    for cfg in (EstimatorConfig(), CA):
        rng = np.random.default_rng(7)
        ukf = TargetUKF(cfg, CAM)
        p0, v0 = figure_eight(0.0)
        ukf.initialise(p0, v0, 0.0, pos_sigma_m=2.0, vel_sigma_m_s=1.0)
        _, vel_err, _ = run(ukf, figure_eight, offsets, rng, 900)
        e = vel_err[300:]  # after 30 s
        result[cfg.motion_model] = (rms(e), rms(np.diff(e, axis=0)))
    (cv_err, cv_step), (ca_err, ca_step) = result["cv"], result["ca"]
    assert ca_err < 0.6 * cv_err, result
    assert ca_step < 0.5 * cv_step, result
    assert ca_err < 0.5, result


def test_ca_nees_is_consistent_over_seeds():
    """Truth drawn from the CA + white-jerk model; 3 cameras, no ground prior: NEES (9 dof) in band."""
    cfg = EstimatorConfig(motion_model="ca", ground_prior=False, jerk_noise_m_s3=1.0)
    nees = []
    for seed in range(12):
        rng = np.random.default_rng(300 + seed)
        x = np.array([0.0, 0.0, 0.0, 4.0, -2.0, 0.0, 0.3, 0.1, 0.0])
        Lq = np.linalg.cholesky(ca_process_noise(DT, cfg.jerk_noise_m_s3))
        F = ca_transition(DT)
        ukf = TargetUKF(cfg, CAM)
        P0 = np.diag([3.0, 3.0, 3.0, 2.0, 2.0, 2.0, 1.0, 1.0, 1.0]) ** 2
        ukf.set_state(x + np.linalg.cholesky(P0) @ rng.normal(size=9), P0, 0.0)
        for k in range(1, 80):
            x = F @ x + Lq @ rng.normal(size=9)
            obs = [observe(x[:3], x[:3] + off, k * DT, rng) for off in camera_offsets(3)]
            ukf.update(obs, k * DT)
            if k >= 40:
                e = ukf.x - x
                nees.append(float(e @ np.linalg.solve(ukf.P, e)))
    mean_nees = float(np.mean(nees))
    assert 6.5 < mean_nees < 12.0, mean_nees


def test_partial_covariance_intersection_is_consistent_and_reduces_to_ci():
    rng = np.random.default_rng(61)
    worst = math.inf
    for _ in range(40):
        # joint error covariance of a 9-state a and a 6-state b; b's error correlates with a's [p, v] error
        # (shared detections), not with the part of a's acceleration error that [p, v] does not explain
        J = _random_spd(rng, 15)
        Pa, Pb, Pab = J[:9, :9], J[9:, 9:], J[:9, 9:].copy()
        G = np.linalg.solve(Pa[:6, :6], Pa[:6, 6:]).T
        Pab[6:] = G @ Pab[:6]
        x, P, w = partial_covariance_intersection(np.zeros(9), Pa, np.ones(6), Pb)
        P11 = P[:6, :6]
        Ka = w * P11 @ np.linalg.inv(Pa[:6, :6])
        Kb = (1 - w) * P11 @ np.linalg.inv(Pb)
        Ma = np.zeros((9, 9))
        Ma[:6, :6], Ma[6:, :6], Ma[6:, 6:] = Ka, G @ (Ka - np.eye(6)), np.eye(3)
        Mb = np.vstack([Kb, G @ Kb])
        true_cov = Ma @ Pa @ Ma.T + Mb @ Pb @ Mb.T + Ma @ Pab @ Mb.T + Mb @ Pab.T @ Ma.T
        worst = min(worst, np.linalg.eigvalsh(P - true_cov).min())
        np.testing.assert_allclose(x[:6], Kb @ np.ones(6), atol=1e-9)
    assert worst > -1e-8
    # ω = 0 (the share is far better on every [p, v] axis) keeps a finite acceleration covariance
    Pa = np.diag([100.0] * 6 + [1.0] * 3)
    x, P, w = partial_covariance_intersection(np.zeros(9), Pa, np.ones(6), np.eye(6))
    assert w == 0.0 and np.all(np.isfinite(P)) and np.allclose(P[6:, 6:], np.eye(3))
    Pa, Pb = _random_spd(rng, 6), _random_spd(rng, 6)
    full = covariance_intersection(np.zeros(6), Pa, np.ones(6), Pb)
    part = partial_covariance_intersection(np.zeros(6), Pa, np.ones(6), Pb)
    for a, b in zip(full, part, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-8)
    with pytest.raises(EstimatorError, match="mean_b"):
        partial_covariance_intersection(np.zeros(6), Pa, np.zeros(9), np.eye(9))


def test_ca_filter_takes_a_shared_pv_estimate():
    """A neighbour's [p, v] share (FOLLOW_TARGET) initialises a CA filter (zero acceleration,
    init_accel_sigma_m_s2) and fuses into it on the [p, v] block; what it shares is 6 × 6."""
    ukf = TargetUKF(CA, CAM)
    ukf.set_state(np.array([0.0, 0.5, 0.0, 1.0, 0.0, 0.0]), np.eye(6), 2.0)
    assert ukf.x.shape == (9,) and np.all(ukf.accel_ned_m_s2 == 0.0)
    np.testing.assert_allclose(np.diag(ukf.P)[6:], CA.init_accel_sigma_m_s2**2)
    ukf.set_state(ukf.x, np.diag([1.0, 10.0, 1.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5]) ** 2, 2.0)
    before = ukf.P
    w = ukf.fuse(TargetEstimate(1.9, np.array([0.0, 0.5, 0.0, 1.0, 0.0, 0.0]),
                                np.diag([10.0, 1.0, 1.0, 1.0, 1.0, 1.0]) ** 2))
    assert 0.0 < w < 1.0 and ukf.t_s == 2.0
    assert ukf.pos_sigma_m[1] < math.sqrt(before[1, 1])
    assert ukf.P_pv.shape == (6, 6) and ukf.trace_P == pytest.approx(np.trace(ukf.P_pv))
    with pytest.raises(EstimatorError, match="fuse"):
        ukf.fuse(TargetEstimate(2.0, np.zeros(4), np.eye(4)))

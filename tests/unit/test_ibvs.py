"""IBVS: L_s and J against finite differences of the true projection, the control law, degenerate cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from swarm_ctl.config import ControlConfig, CoreConfig, LimitsConfig
from swarm_ctl.control import ibvs, ibvs_model
from swarm_ctl.control.composition import ring_range_m
from swarm_ctl.control.gains import adaptive_gain, centring_lambda, depth_lambda
from swarm_ctl.control.ibvs import REASONS, compute_command
from swarm_ctl.control.ibvs_model import (
    acquisition_rates,
    actuator_scale,
    desired_feature,
    feature_from_pixel,
    feature_from_point,
    interaction_matrix,
    robot_jacobian,
)
from swarm_ctl.control.task_priority import task_priority, weighted_pinv
from swarm_ctl.errors import DegenerateGeometry, GeometryError
from swarm_ctl.geometry.frames import ned_to_camera, rot_ned_from_camera

finite = st.floats(-1e3, 1e3, allow_nan=False)
small = st.floats(-2.0, 2.0, allow_nan=False)
vec3 = st.tuples(small, small, small).map(np.array)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
pitch_st = st.floats(-1.5, 0.5, allow_nan=False)

#: generous limits: nothing saturates in the "unsaturated" checks
WIDE = LimitsConfig(max_speed_xy_m_s=1e4, max_speed_up_m_s=1e4, max_speed_down_m_s=1e4, max_accel_xy_m_s2=1e6,
                    max_yaw_rate_deg_s=1e5, max_gimbal_rate_deg_s=1e5, gimbal_pitch_min_deg=-180,
                    gimbal_pitch_max_deg=180)


def _s_of(p_cam: np.ndarray) -> np.ndarray:
    return np.array([p_cam[0] / p_cam[2], p_cam[1] / p_cam[2], 1.0 / p_cam[2]])


# --- L_s -------------------------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(x=st.floats(-0.8, 0.8), y=st.floats(-0.6, 0.6), depth=st.floats(2.0, 300.0), v=vec3, w=vec3, vq=vec3)
def test_interaction_matrix_matches_finite_differences(x, y, depth, v, w, vq):
    """ṡ = L_s (V_c − V_q): move the camera by the twist (v, ω) (body frame) and the point by v_q."""
    p0 = np.array([x * depth, y * depth, depth])
    h = 1e-6 * max(1.0, depth / 10.0)

    def s_at(tau: float) -> np.ndarray:
        R = Rotation.from_rotvec(w * tau).as_matrix()  # camera attitude after tau (initial camera frame)
        c = v * tau  # camera position (constant body twist to first order)
        return _s_of(R.T @ (p0 + vq * tau - c))

    fd = (s_at(h) - s_at(-h)) / (2 * h)
    L = interaction_matrix(_s_of(p0))
    pred = L @ (np.concatenate([v, w]) - np.concatenate([vq, np.zeros(3)]))
    assert np.allclose(pred, fd, rtol=1e-4, atol=1e-7 * (1 + np.abs(fd).max()))


def test_interaction_matrix_is_the_papers():
    x1, x2, x3 = 0.3, -0.2, 0.01
    L = interaction_matrix([x1, x2, x3])
    expect = np.array([[-x3, 0, x1 * x3, x1 * x2, -(x1**2 + 1), x2],
                       [0, -x3, x2 * x3, x2**2 + 1, -x1 * x2, -x1],
                       [0, 0, x3**2, x2 * x3, -x1 * x3, 0]])
    assert np.array_equal(L, expect)
    batch = interaction_matrix(np.array([[x1, x2, x3], [0.0, 0.0, 0.5]]))
    assert batch.shape == (2, 3, 6) and np.allclose(batch[0], expect)


@pytest.mark.parametrize("bad", [[0.1, 0.2], [[0.1, 0.2, 0.3, 0.4]], [np.nan, 0, 0.1], [0, 0, np.inf]])
def test_interaction_matrix_rejects_bad_shapes_and_nan(bad):
    with pytest.raises(GeometryError):
        interaction_matrix(bad)


@pytest.mark.parametrize("x3", [0.0, -0.01])
def test_interaction_matrix_rejects_negative_depth(x3):
    with pytest.raises(DegenerateGeometry) as err:
        interaction_matrix([0.0, 0.0, x3])
    assert err.value.reason == "behind_camera" and isinstance(err.value, ValueError)


def test_features_and_their_errors():
    cam = CoreConfig().camera.model()
    assert np.allclose(feature_from_point([10.0, -5.0, 50.0]), [0.2, -0.1, 0.02])
    assert np.allclose(desired_feature(100.0), [0, 0, 0.01])
    s = feature_from_pixel([cam.cu_px, cam.cv_px], 80.0, cam)
    assert np.allclose(s, [0, 0, 1 / 80])
    # off-axis: the depth is the range divided by the ray length
    p_cam = np.array([30.0, 20.0, 60.0])
    s = feature_from_pixel(cam.project(p_cam), float(np.linalg.norm(p_cam)), cam)
    assert np.allclose(s, feature_from_point(p_cam))
    for call in (lambda: desired_feature(-1.0), lambda: feature_from_pixel([1, 2], -3.0, cam),
                 lambda: feature_from_pixel([1, np.nan], 3.0, cam), lambda: feature_from_point([1.0, 2.0])):
        with pytest.raises(GeometryError):
            call()
    with pytest.raises(DegenerateGeometry):
        feature_from_point([1.0, 1.0, -5.0])


# --- J ---------------------------------------------------------------------------------------------
@settings(max_examples=50, deadline=None)
@given(yaw=angle, pitch=pitch_st, gyaw=st.floats(-1.0, 1.0), gimbal_yaw=st.booleans(),
       q=st.lists(small, min_size=6, max_size=6), off=st.tuples(small, small), depth=st.floats(5.0, 200.0),
       vq=vec3)
def test_robot_jacobian_matches_finite_differences(yaw, pitch, gyaw, gimbal_yaw, q, off, depth, vq):
    """ṡ = L_s (J q̇ − V_q) for q̇ = [v_N, v_E, v_D, ψ̇, θ̇ (, ψ̇_g)] integrated on the true projection."""
    gyaw = gyaw if gimbal_yaw else 0.0
    q = np.array(q[: 6 if gimbal_yaw else 5])
    pc = np.array([10.0, -20.0, -50.0])
    R = rot_ned_from_camera(yaw + gyaw, pitch)
    pt = pc + R @ np.array([off[0] * depth / 4, off[1] * depth / 4, depth])

    def s_at(tau: float) -> np.ndarray:
        cam_yaw = yaw + q[3] * tau + (q[5] * tau + gyaw if gimbal_yaw else 0.0)
        R_t = rot_ned_from_camera(cam_yaw, pitch + q[4] * tau)
        return _s_of(ned_to_camera(pt + vq * tau, pc + q[:3] * tau, R_t))

    h = 1e-6
    fd = (s_at(h) - s_at(-h)) / (2 * h)
    s = s_at(0.0)
    J = robot_jacobian(yaw, pitch, gyaw, gimbal_yaw=gimbal_yaw)
    assert J.shape == (6, q.size)
    Vq = np.concatenate([R.T @ vq, np.zeros(3)])
    assert np.allclose(interaction_matrix(s) @ (J @ q - Vq), fd, rtol=1e-4, atol=1e-8)


@settings(max_examples=50, deadline=None)
@given(yaw=angle, pitch=pitch_st)
def test_closed_form_rotation_equals_frames(yaw, pitch):
    closed = ibvs_model._rot_ned_from_camera(yaw, pitch)
    assert np.allclose(closed, rot_ned_from_camera(yaw, pitch), atol=1e-12)


def test_robot_jacobian_rejects_nan():
    with pytest.raises(GeometryError):
        robot_jacobian(float("nan"), 0.0)
    with pytest.raises(GeometryError):
        robot_jacobian(0.0, "down")


# --- pseudo-inverses and the task stack ------------------------------------------------------------
def test_weighted_pinv_is_a_right_inverse_and_minimises_the_weighted_norm():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 5))
    D = np.array([12.0, 12.0, 1.5, 1.0, 1.5])
    Ainv, cond = weighted_pinv(A, D)
    assert np.allclose(A @ Ainv, np.eye(3)) and 0 < cond <= 1
    b = rng.normal(size=3)
    q = Ainv @ b
    # any other solution q + null has a larger ‖D⁻¹ q‖
    null = (np.eye(5) - Ainv @ A) @ rng.normal(size=5)
    assert np.linalg.norm((q + null) / D) >= np.linalg.norm(q / D) - 1e-12
    with pytest.raises(DegenerateGeometry):
        weighted_pinv(np.array([[1.0, 0, 0], [2.0, 0, 0]]), np.ones(3))
    with pytest.raises(GeometryError):
        weighted_pinv(A, np.ones(4))


def test_task_priority_meets_every_level_and_projects_into_the_null_space():
    rng = np.random.default_rng(4)
    A1, A2 = rng.normal(size=(2, 5)), rng.normal(size=(2, 5))
    b1, b2 = rng.normal(size=2), rng.normal(size=2)
    D = np.array([10.0, 10.0, 2.0, 1.0, 1.5])
    (q1, q2), P = task_priority([(A1, b1), (A2, b2)], D)
    assert np.allclose(A1 @ (q1 + q2), b1) and np.allclose(A2 @ (q1 + q2), b2)
    assert np.allclose(A1 @ P, 0, atol=1e-10) and np.allclose(A2 @ P, 0, atol=1e-10)
    # a conflicting lower level is met in the least-squares sense without disturbing level 1
    (q1, q2), _ = task_priority([(A1, b1), (A1[:1], b1[:1] + 5.0)], D)
    assert np.allclose(A1 @ (q1 + q2), b1)


def test_adaptive_gain():
    assert adaptive_gain(0.0, 1.0, 3.0, 10.0) == pytest.approx(3.0)
    assert adaptive_gain(1e3, 1.0, 3.0, 10.0) == pytest.approx(1.0)
    h = 1e-7
    slope = (adaptive_gain(0.0, 1.0, 3.0, 10.0) - adaptive_gain(h, 1.0, 3.0, 10.0)) / h
    assert slope == pytest.approx(10.0, rel=1e-4)
    assert adaptive_gain(0.5, 1.0, None, 10.0) == 1.0
    with pytest.raises(GeometryError):
        adaptive_gain(-1.0, 1.0, 3.0, 10.0)


# --- the control law -------------------------------------------------------------------------------
def _pose_seeing(target: np.ndarray, cam_pos: np.ndarray, off_yaw: float = 0.1, off_pitch: float = -0.05):
    d = target - cam_pos
    yaw = math.atan2(d[1], d[0]) + off_yaw
    pitch = math.atan2(-d[2], math.hypot(d[0], d[1])) + off_pitch
    return yaw, pitch


@pytest.mark.parametrize("gimbal_yaw", [False, True])
@pytest.mark.parametrize("altitude_gain", [0.0, 0.5])
def test_unsaturated_law_gives_exponential_error_dynamics(gimbal_yaw, altitude_gain):
    """ė = L J (q̇ − q̇_ff) = −λ e exactly when nothing saturates (the paper's ė = −λ e)."""
    cfg = CoreConfig(limits=WIDE, control=ControlConfig(lambda_gain=0.8, gimbal_yaw=gimbal_yaw,
                                                        altitude_gain=altitude_gain))
    cam = cfg.camera.model()
    target, v_t = np.array([5.0, -3.0, 0.0]), np.array([2.0, 1.0, 0.0])
    p = np.array([-90.0, 20.0, -45.0])
    yaw, pitch = _pose_seeing(target, p)
    R = rot_ned_from_camera(yaw, pitch)
    p_cam = ned_to_camera(target, p, R)
    uv = cam.project(p_cam)
    nb = np.array([[-60.0, 90.0, -50.0], [-120.0, -80.0, -55.0]])
    c = compute_command(p, yaw, pitch, uv, target, v_t, nb, cfg)
    assert c.reason == "track" and c.source == "detection"
    s = feature_from_point(p_cam)
    e = s - desired_feature(cfg.control.desired_distance_m)
    assert np.allclose(c.e, e)
    n = 6 if gimbal_yaw else 5
    q = c.qdot[:n].copy()
    q[:3] -= v_t
    edot = interaction_matrix(s) @ robot_jacobian(yaw, pitch, gimbal_yaw=gimbal_yaw) @ q
    assert np.allclose(edot, -0.8 * e, rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("mode", ["nullspace", "paper"])
@pytest.mark.parametrize("fixed", [False, True])
def test_centring_gain_sets_only_the_centring_rows(mode, fixed):
    """``control.centring_gain`` λ₁: ė_{1:2} = −λ₁ e_{1:2}, ė_3 = −λ e_3 (λ = lambda_gain) unsaturated."""
    cfg = CoreConfig(limits=WIDE, control=ControlConfig(lambda_gain=0.8, centring_gain=2.5, mode=mode,
                                                        altitude_gain=0.0))
    cam = cfg.camera.model()
    target, v_t = np.array([5.0, -3.0, 0.0]), np.array([2.0, 1.0, 0.0])
    p = np.array([-90.0, 20.0, -45.0])
    yaw, pitch = _pose_seeing(target, p)
    p_cam = ned_to_camera(target, p, rot_ned_from_camera(yaw, pitch))
    c = compute_command(p, yaw, pitch, cam.project(p_cam), target, v_t, np.zeros((0, 3)), cfg,
                        fixed_camera=fixed)
    s = feature_from_point(p_cam)
    e = s - desired_feature(cfg.control.desired_distance_m)
    assert abs(e[0]) > 1e-3 and abs(e[1]) > 1e-3 and abs(e[2]) > 1e-4  # every row has an error to decay
    n = 4 if fixed else 5
    q = c.qdot[:n].copy()
    q[:3] -= v_t
    edot = interaction_matrix(s) @ robot_jacobian(yaw, pitch, fixed_camera=fixed) @ q
    # None (the default) is lambda_gain for all three rows
    base = CoreConfig(limits=WIDE, control=ControlConfig(lambda_gain=0.8, mode=mode, altitude_gain=0.0))
    assert centring_lambda(base.control) == 0.8 and centring_lambda(cfg.control) == 2.5
    if mode == "nullspace":
        assert np.allclose(edot, [-2.5 * e[0], -2.5 * e[1], -0.8 * e[2]], rtol=1e-6, atol=1e-12)
        return
    # the paper's law matches the 6-D twist by least squares (roll / a fixed camera's pitch are not
    # actuated): the rows are coupled, but the centring still decays clearly faster than with λ alone
    c0 = compute_command(p, yaw, pitch, cam.project(p_cam), target, v_t, np.zeros((0, 3)), base,
                         fixed_camera=fixed)
    q0 = c0.qdot[:n].copy()
    q0[:3] -= v_t
    edot0 = interaction_matrix(s) @ robot_jacobian(yaw, pitch, fixed_camera=fixed) @ q0
    assert edot[0] / e[0] < 1.5 * (edot0[0] / e[0]) < 0.0


def test_feed_forward_cancels_target_motion_at_the_goal():
    """At s = s* the command is exactly the target's velocity plus the (projected) secondary terms."""
    cfg = CoreConfig(limits=WIDE, control=ControlConfig(altitude_gain=0.0))
    target, v_t = np.zeros(3), np.array([3.0, -4.0, 0.0])
    p = np.array([-80.0, 0.0, -60.0])  # 100 m away
    yaw, pitch = _pose_seeing(target, p, 0.0, 0.0)
    cam = cfg.camera.model()
    uv = cam.project(ned_to_camera(target, p, rot_ned_from_camera(yaw, pitch)))
    c = compute_command(p, yaw, pitch, uv, target, v_t, np.zeros((0, 3)), cfg)
    assert np.allclose(c.e, 0, atol=1e-12)
    assert np.allclose(c.vel_ned_m_s, v_t) and abs(c.yaw_rate_rad_s) < 1e-9


def test_swarm_term_is_projected_out_of_the_image_motion():
    cfg = CoreConfig(limits=WIDE)
    target = np.zeros(3)
    p = np.array([-80.0, 0.0, -60.0])
    yaw, pitch = _pose_seeing(target, p, 0.05, 0.02)
    cam = cfg.camera.model()
    uv = cam.project(ned_to_camera(target, p, rot_ned_from_camera(yaw, pitch)))
    alone = compute_command(p, yaw, pitch, uv, target, np.zeros(3), np.zeros((0, 3)), cfg)
    crowded = compute_command(p, yaw, pitch, uv, target, np.zeros(3), np.array([[-70.0, 30.0, -60.0]]), cfg)
    assert not np.allclose(alone.qdot, crowded.qdot)  # the neighbour changes the command ...
    s = feature_from_pixel(uv, 100.0, cam)
    A = interaction_matrix(s) @ robot_jacobian(yaw, pitch)
    assert np.allclose(A @ (crowded.qdot[:5] - alone.qdot[:5]), 0, atol=1e-9)  # ... but not ė


def test_paper_mode_runs_and_tracks():
    cfg = CoreConfig(control=ControlConfig(mode="paper"))
    target = np.zeros(3)
    p = np.array([-80.0, 0.0, -60.0])
    yaw, pitch = _pose_seeing(target, p, 0.1, 0.0)
    cam = cfg.camera.model()
    uv = cam.project(ned_to_camera(target, p, rot_ned_from_camera(yaw, pitch)))
    c = compute_command(p, yaw, pitch, uv, target, np.array([1.0, 0, 0]), np.zeros((0, 3)), cfg)
    assert c.reason == "track" and np.all(np.isfinite(c.qdot))
    assert c.yaw_rate_rad_s < 0  # target is left of the optical axis (yaw offset +0.1): turn back


def test_estimate_projection_is_used_without_a_detection():
    cfg = CoreConfig()
    target = np.zeros(3)
    p = np.array([-80.0, 0.0, -60.0])
    yaw, pitch = _pose_seeing(target, p)
    c = compute_command(p, yaw, pitch, None, target, np.zeros(3), None, cfg)
    assert c.reason == "track_estimate" and c.source == "estimate"
    nan_det = compute_command(p, yaw, pitch, [np.nan, 3.0], target, np.zeros(3), None, cfg)
    assert nan_det.reason == "track_estimate"


# --- acquisition and degenerate cases --------------------------------------------------------------
def test_acquisition_points_at_the_target_and_saturates():
    lim = LimitsConfig()
    yr, pr = acquisition_rates([0.0, 0.0, -50.0], 0.0, 0.0, [0.0, 100.0, 0.0], 2.0, lim)
    assert yr == pytest.approx(lim.max_yaw_rate_rad_s)  # target due east: turn right, saturated
    assert pr == pytest.approx(-min(2.0 * math.atan2(50, 100), lim.max_gimbal_rate_rad_s))
    yr, _ = acquisition_rates([0.0, 0.0, -50.0], 0.1, 0.0, [100.0, 0.0, 0.0], 2.0, lim)
    assert yr == pytest.approx(-0.2)
    with pytest.raises(GeometryError):
        acquisition_rates([0.0, 0.0], 0.0, 0.0, [1.0, 0.0, 0.0], 2.0, lim)


def test_degenerate_cases_have_reasons_and_are_finite():
    cfg = CoreConfig()
    p = np.array([0.0, 0.0, -50.0])
    behind = compute_command(p, 0.0, 0.0, None, np.array([-100.0, 0, 0]), np.zeros(3), None, cfg)
    assert behind.reason == "behind_camera" and abs(behind.yaw_rate_rad_s) > 0
    aside = compute_command(p, 0.0, 0.0, None, np.array([10.0, 100.0, 0]), np.zeros(3), None, cfg)
    assert aside.reason == "acquire" and aside.yaw_rate_rad_s > 0
    close = compute_command(p, 0.0, -1.5, [320.5, 240.5], p + [0, 0, 0.5], np.zeros(3), None, cfg)
    assert close.reason == "too_close"
    none = compute_command(p, 0.0, 0.0, None, None, None, None, cfg)
    assert none.reason == "no_estimate" and np.allclose(none.qdot, 0)
    nan_est = compute_command(p, 0.0, 0.0, None, [np.nan, 0, 0], None, None, cfg)
    assert nan_est.reason == "no_estimate"
    for c in (behind, aside, close, none, nan_est):
        assert np.all(np.isfinite(c.qdot)) and np.all(np.isfinite(c.e))


def test_rank_loss_falls_back_to_pointing(monkeypatch):
    cfg = CoreConfig()

    def singular(*_args, **_kwargs):
        raise DegenerateGeometry("rank_loss")

    monkeypatch.setattr(ibvs, "task_priority", singular)
    p = np.array([-80.0, 0.0, -60.0])
    yaw, pitch = _pose_seeing(np.zeros(3), p)
    c = compute_command(p, yaw, pitch, None, np.zeros(3), np.zeros(3), None, cfg)
    assert c.reason == "rank_loss" and np.all(np.isfinite(c.qdot))


@pytest.mark.parametrize("kwargs", [
    {"pos_ned_m": [0.0, 0.0]}, {"pos_ned_m": [np.nan, 0.0, 0.0]}, {"yaw_rad": float("inf")},
    {"feature_uv_px": [1.0, 2.0, 3.0]}, {"target_pos_ned_m": [0.0, 0.0]}, {"neighbours_ned_m": [[1.0, 2.0]]},
    {"prev_vel_ned_m_s": [0.0, np.nan, 0.0]}, {"gimbal_pitch_rad": "low"},
])
def test_compute_command_rejects_caller_bugs(kwargs):
    args = {"pos_ned_m": [0.0, 0.0, -50.0], "yaw_rad": 0.0, "gimbal_pitch_rad": -0.5, "feature_uv_px": None,
            "target_pos_ned_m": [80.0, 0.0, 0.0], "target_vel_ned_m_s": [0.0, 0.0, 0.0],
            "neighbours_ned_m": None, "cfg": CoreConfig()}
    args.update(kwargs)
    with pytest.raises(ValueError):
        compute_command(**args)


maybe_nan = st.one_of(finite, st.just(float("nan")), st.just(float("inf")), st.floats(-1e-3, 1e-3))


@settings(max_examples=200, deadline=None)
@given(pos=st.tuples(finite, finite, finite), yaw=angle, pitch=st.floats(-3.0, 3.0),
       uv=st.one_of(st.none(), st.tuples(maybe_nan, maybe_nan)),
       tgt=st.one_of(st.none(), st.tuples(maybe_nan, maybe_nan, maybe_nan)),
       vel=st.one_of(st.none(), st.tuples(maybe_nan, maybe_nan, maybe_nan)),
       nb=st.lists(st.tuples(maybe_nan, maybe_nan, maybe_nan), max_size=4),
       mode=st.sampled_from(["nullspace", "paper"]), gimbal_yaw=st.booleans(),
       prev=st.one_of(st.none(), st.tuples(finite, finite, finite)))
def test_degenerate_inputs_never_produce_nan(pos, yaw, pitch, uv, tgt, vel, nb, mode, gimbal_yaw, prev):
    cfg = CoreConfig(control=ControlConfig(mode=mode, gimbal_yaw=gimbal_yaw))
    c = compute_command(np.array(pos), yaw, pitch, uv, tgt, vel, np.array(nb).reshape(-1, 3), cfg,
                        prev_vel_ned_m_s=prev)
    assert c.reason in REASONS
    assert np.all(np.isfinite(c.qdot)) and np.all(np.isfinite(c.e)) and c.e.shape == (3,)
    lim = cfg.limits
    assert math.hypot(*c.vel_ned_m_s[:2]) <= lim.max_speed_xy_m_s + 1e-9
    assert -lim.max_speed_up_m_s - 1e-9 <= c.vel_ned_m_s[2] <= lim.max_speed_down_m_s + 1e-9
    assert abs(c.yaw_rate_rad_s) <= lim.max_yaw_rate_rad_s + 1e-12


def test_actuator_scale_uses_the_limits():
    lim = LimitsConfig()
    D = actuator_scale(lim, gimbal_yaw=True)
    assert D.shape == (6,) and D[0] == lim.max_speed_xy_m_s and D[2] == lim.max_speed_down_m_s
    assert D[3] == pytest.approx(lim.max_yaw_rate_rad_s)


def test_measured_velocity_lag_is_compensated_by_the_camera_rates():
    """With v_meas ≠ v_cmd the rates change so that the centring image motion is what was commanded."""
    cfg = CoreConfig(limits=WIDE)
    target, v_t = np.zeros(3), np.array([2.0, 1.0, 0.0])
    p = np.array([-150.0, 20.0, -50.0])
    yaw, pitch = _pose_seeing(target, p, 0.05, -0.03)
    cam = cfg.camera.model()
    uv = cam.project(ned_to_camera(target, p, rot_ned_from_camera(yaw, pitch)))
    plain = compute_command(p, yaw, pitch, uv, target, v_t, None, cfg)
    same = compute_command(p, yaw, pitch, uv, target, v_t, None, cfg, vel_meas_ned_m_s=plain.vel_ned_m_s)
    assert np.allclose(same.qdot, plain.qdot)
    v_meas = np.array([0.5, -0.5, 0.2])  # the vehicle lags behind its command
    lagged = compute_command(p, yaw, pitch, uv, target, v_t, None, cfg, vel_meas_ned_m_s=v_meas)
    assert np.allclose(lagged.vel_ned_m_s, plain.vel_ned_m_s)
    s = feature_from_pixel(uv, float(np.linalg.norm(target - p)), cam)
    A12 = (interaction_matrix(s) @ robot_jacobian(yaw, pitch))[:2]
    want = A12 @ np.concatenate([plain.vel_ned_m_s - v_t, plain.qdot[3:5]])
    got = A12 @ np.concatenate([v_meas - v_t, lagged.qdot[3:5]])
    assert np.allclose(got, want, rtol=1e-9, atol=1e-12)


def test_one_level_primary_task():
    """The brief's one-level law: q̇ = −λ (L J)⁺_W e, projector P with L J P = 0."""
    s = np.array([0.1, -0.05, 0.011])
    e = s - desired_feature(100.0)
    L, J = interaction_matrix(s), robot_jacobian(0.3, -0.4)
    q, P = ibvs_model.primary_task(e, L, J, 0.7, actuator_scale(LimitsConfig()))
    assert np.allclose(L @ J @ q, -0.7 * e)
    assert np.allclose(L @ J @ P, 0, atol=1e-12)
    with pytest.raises(GeometryError):
        ibvs_model.primary_task(e, L, J, -1.0, actuator_scale(LimitsConfig()))


# --- issue 10: the depth level under saturation (climb, spread) -------------------------------------
def _radial_tangential(c, p: np.ndarray, target: np.ndarray, v_t: np.ndarray) -> tuple[float, float]:
    """Commanded horizontal velocity relative to the target's: (outward radial, tangential) m/s."""
    d = (p - target)[:2]
    u = d / np.linalg.norm(d)
    rel = c.vel_ned_m_s[:2] - v_t[:2]
    return float(rel @ u), float(rel[0] * -u[1] + rel[1] * u[0])


def test_altitude_decoupled_climbs_at_the_limit_without_starving_the_range_correction():
    """Low and close (h 15 m, 35 m out, range error −62 m): the altitude task asks ≈ 17 m/s up, far
    past MPC_Z_VEL_MAX_UP. Coupled, that scales the whole depth level (horizontal share included) by
    ≈ 3/17; decoupled, the climb is clipped to the limit and the range correction keeps its speed."""
    target, v_t = np.zeros(3), np.array([7.4, 0.0, 0.0])
    p = np.array([-35.0, 0.0, -15.0])
    yaw, pitch = _pose_seeing(target, p, 0.0, 0.0)
    nb = np.array([[-31.5, 15.0, -15.0], [-31.5, -15.0, -15.0]])
    out = {}
    for dec in (False, True):
        cfg = CoreConfig(control=ControlConfig(altitude_decoupled=dec))
        c = compute_command(p, yaw, pitch, None, target, v_t, nb, cfg)
        assert c.reason == "track_estimate"
        assert math.hypot(*c.vel_ned_m_s[:2]) <= cfg.limits.max_speed_xy_m_s + 1e-9
        out[dec] = (c, _radial_tangential(c, p, target, v_t)[0])
    lim = LimitsConfig()
    for dec in (False, True):  # both climb at the limit ...
        assert out[dec][0].vel_ned_m_s[2] == pytest.approx(-lim.max_speed_up_m_s)
    # ... but only the decoupled law flies out fast (relative to the target: against its 7.4 m/s)
    assert out[False][1] < 6.0
    assert out[True][1] > 12.0
    # at altitude the altitude row is idle and both laws agree
    q = np.array([-95.0, 0.0, -50.0])
    yq, pq = _pose_seeing(target, q, 0.0, 0.0)
    a, b = (compute_command(q, yq, pq, None, target, v_t, nb * [3, 1, 3.3], CoreConfig(
        control=ControlConfig(altitude_decoupled=dec))) for dec in (False, True))
    assert np.allclose(a.vel_ned_m_s, b.vel_ned_m_s, atol=1e-9)


@pytest.mark.parametrize("budget", ["spread_reserve", "shared", "depth_first"])
def test_depth_budget_against_a_spread_at_its_bound(budget):
    """12 m outside the ring, the spread asking its bound (10 m/s) across a 7.4 m/s target motion:
    spread_reserve leaves the range correction (braking-shaped, ≈ sqrt(a_max·12) ≈ 7.7 m/s) a few m/s,
    depth_first gives it all of it, shared scales both by one fraction; every mode stays in the limits."""
    lim = LimitsConfig()
    rho = math.sqrt(112.0**2 - 50.0**2)
    p = np.array([-rho, 0.0, -50.0])
    target, v_t = np.zeros(3), np.array([0.0, 7.4, 0.0])  # the target moves along the tangent
    yaw, pitch = _pose_seeing(target, p, 0.0, 0.0)
    # both neighbours a few degrees east of bearing 180°: the slot is ≈ 120° away, the spread saturates
    b = np.radians([170.0, 165.0])
    nb = np.stack([86.6 * np.cos(b), 86.6 * np.sin(b), np.full(2, -50.0)], axis=1)
    cfg = CoreConfig(control=ControlConfig(altitude_decoupled=True, depth_budget=budget))
    c = compute_command(p, yaw, pitch, None, target, v_t, nb, cfg)
    assert c.reason == "track_estimate"
    assert math.hypot(*c.vel_ned_m_s[:2]) <= lim.max_speed_xy_m_s + 1e-9
    radial, tangential = _radial_tangential(c, p, target, v_t)
    v_brake = math.sqrt(lim.max_accel_xy_m_s2 * 12.0) + lim.max_accel_xy_m_s2 * cfg.control.dt_s
    if budget == "spread_reserve":  # the spread's reserve plus the target's speed fill the disc: no depth
        assert -0.5 * v_brake < radial <= 1e-9 and abs(tangential) > 4.0
        return
    assert radial < 0.0
    if budget == "depth_first":
        assert -radial > 0.9 * v_brake
    else:
        ref = compute_command(p, yaw, pitch, None, target, v_t, nb, cfg.model_copy(
            update={"control": cfg.control.model_copy(update={"depth_budget": "spread_reserve"})}))
        first = compute_command(p, yaw, pitch, None, target, v_t, nb, cfg.model_copy(
            update={"control": cfg.control.model_copy(update={"depth_budget": "depth_first"})}))
        r_ref = _radial_tangential(ref, p, target, v_t)[0]
        r_first, t_first = _radial_tangential(first, p, target, v_t)
        assert r_first - 1e-9 <= radial < r_ref and abs(tangential) >= abs(t_first) - 1e-9


def test_depth_budget_leaves_a_fixed_camera_to_the_spread_reserve():
    """A fixed camera's depth moves along its line of sight (no altitude row): every budget is the
    spread_reserve law there (depth_first stalled the climb in the follow benchmark, docs/RESULTS.md)."""
    rho = math.sqrt(112.0**2 - 50.0**2)
    p = np.array([-rho, 0.0, -50.0])
    b = np.radians([170.0, 165.0])
    nb = np.stack([86.6 * np.cos(b), 86.6 * np.sin(b), np.full(2, -50.0)], axis=1)
    yaw, _ = _pose_seeing(np.zeros(3), p, 0.0, 0.0)
    cmds = [compute_command(p, yaw, math.radians(-30.0), None, np.zeros(3), np.array([0.0, 7.4, 0.0]), nb,
                            CoreConfig(control=ControlConfig(depth_budget=budget)), fixed_camera=True)
            for budget in ("spread_reserve", "shared", "depth_first")]
    assert cmds[0].reason == "track_estimate"
    for c in cmds[1:]:
        assert np.array_equal(c.vel_ned_m_s, cmds[0].vel_ned_m_s)
        assert c.yaw_rate_rad_s == cmds[0].yaw_rate_rad_s


@pytest.mark.parametrize("a_d", [None, 1.25])
def test_depth_brake_accel_sets_the_braking_shape(a_d):
    """No neighbours, no climb: 15 m short of the ring the range correction is the braking shape,
    ``sqrt(2 a_d |range − d_q|) + a_max Δt`` (a_d = a_max/2 by default)."""
    lim = LimitsConfig()
    rho = math.sqrt(85.0**2 - 50.0**2)
    p, target = np.array([-rho, 0.0, -50.0]), np.zeros(3)
    yaw, pitch = _pose_seeing(target, p, 0.0, 0.0)
    cfg = CoreConfig(control=ControlConfig(depth_brake_accel_m_s2=a_d, altitude_decoupled=True))
    c = compute_command(p, yaw, pitch, None, target, np.zeros(3), np.zeros((0, 3)), cfg)
    a = 0.5 * lim.max_accel_xy_m_s2 if a_d is None else a_d
    expect = math.sqrt(2.0 * a * 15.0) + lim.max_accel_xy_m_s2 * cfg.control.dt_s
    assert -c.vel_ned_m_s[0] == pytest.approx(expect, rel=0.02)  # outwards = south here


def test_ring_range_is_d_q_at_the_held_height_and_less_below_it():
    """d* = sqrt(d_q² − h*² + Δh²): d_q at h*, the ring radius ρ* on the ground, d_q without a ring."""
    assert ring_range_m(50.0, 50.0, 100.0) == pytest.approx(100.0)
    assert ring_range_m(0.0, 50.0, 100.0) == pytest.approx(math.sqrt(100.0**2 - 50.0**2))
    assert ring_range_m(25.0, 50.0, 100.0) == pytest.approx(math.hypot(math.sqrt(7500.0), 25.0))
    assert ring_range_m(60.0, 50.0, 100.0) == 100.0   # above the held height: d_q
    assert ring_range_m(10.0, 120.0, 100.0) == 100.0  # held height beyond d_q: no ring


def test_depth_reference_ring_stops_a_climbing_vehicle_at_the_ring_radius():
    """Climbing at 20 m, 95 m out horizontally (slant ≈ 97 m, the ring's radius is 86.6 m): the slant
    reference still flies outwards (3 m short of d_q), the ring reference flies inwards towards ρ*;
    at the held altitude both are the same law."""
    target = np.zeros(3)
    p = np.array([-95.0, 0.0, -20.0])
    yaw, pitch = _pose_seeing(target, p, 0.0, 0.0)
    radial = {}
    for ref in ("slant", "ring"):
        cfg = CoreConfig(control=ControlConfig(altitude_decoupled=True, depth_reference=ref))
        c = compute_command(p, yaw, pitch, None, target, np.zeros(3), np.zeros((0, 3)), cfg)
        assert c.reason == "track_estimate"
        radial[ref] = _radial_tangential(c, p, target, np.zeros(3))[0]
    assert radial["slant"] > 0.3 and radial["ring"] < -0.3
    q = np.array([-86.6, 0.0, -50.0])
    yq, pq = _pose_seeing(target, q, 0.0, 0.0)
    a, b = (compute_command(q, yq, pq, None, target, np.zeros(3), np.zeros((0, 3)), CoreConfig(
        control=ControlConfig(altitude_decoupled=True, depth_reference=ref))) for ref in ("slant", "ring"))
    assert np.allclose(a.vel_ned_m_s, b.vel_ned_m_s, atol=1e-6)


@pytest.mark.parametrize("fixed", [False, True])
def test_gimbal_gains_apply_only_to_a_gimbal_camera(fixed):
    """``gimbal_centring_gain`` / ``gimbal_lambda_gain`` set λ₁ / λ₂ with a gimbal; a fixed camera keeps
    ``centring_gain`` / ``lambda_gain``: ė = −diag(λ₁, λ₁, λ₂) e unsaturated either way."""
    ctl = ControlConfig(lambda_gain=0.8, centring_gain=1.5, gimbal_centring_gain=3.0, gimbal_lambda_gain=2.0,
                        altitude_gain=0.0)
    cfg = CoreConfig(limits=WIDE, control=ctl)
    lam1, lam2 = (1.5, 0.8) if fixed else (3.0, 2.0)
    assert centring_lambda(ctl, fixed) == lam1 and depth_lambda(ctl, fixed) == lam2
    target, v_t = np.array([5.0, -3.0, 0.0]), np.array([2.0, 1.0, 0.0])
    p = np.array([-90.0, 20.0, -45.0])
    yaw, pitch = _pose_seeing(target, p)
    p_cam = ned_to_camera(target, p, rot_ned_from_camera(yaw, pitch))
    c = compute_command(p, yaw, pitch, cfg.camera.model().project(p_cam), target, v_t, np.zeros((0, 3)), cfg,
                        fixed_camera=fixed)
    s = feature_from_point(p_cam)
    e = s - desired_feature(ctl.desired_distance_m)
    q = c.qdot[:4 if fixed else 5].copy()
    q[:3] -= v_t
    edot = interaction_matrix(s) @ robot_jacobian(yaw, pitch, fixed_camera=fixed) @ q
    assert np.allclose(edot, [-lam1 * e[0], -lam1 * e[1], -lam2 * e[2]], rtol=1e-6, atol=1e-12)

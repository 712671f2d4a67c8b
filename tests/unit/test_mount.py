"""Camera mounts (swarm_ctl.control.mount + the fixed-camera IBVS law): pose from measurements,
actuated DOF, auto resolution, the 4-DOF robot Jacobian, exponential error decay, no NaN, and the
pure closed loop with a fixed −30° camera from the paper's start."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_ctl.config import CameraConfig, ControlConfig, CoreConfig, LimitsConfig, validate
from swarm_ctl.control.ibvs import REASONS, compute_command
from swarm_ctl.control.ibvs_model import (
    desired_feature,
    feature_from_point,
    interaction_matrix,
    robot_jacobian,
)
from swarm_ctl.control.mount import FIXED_DOF, GIMBAL_DOF, MountModel, gimbal_pitch_target, resolve_auto
from swarm_ctl.geometry.frames import ned_to_camera, rot_ned_from_camera
from swarm_ctl.sim import Scenario, paper_core_config, simulate, summary

FIXED = CameraConfig(mount="fixed")
WIDE = LimitsConfig(max_speed_xy_m_s=1e3, max_speed_up_m_s=1e3, max_speed_down_m_s=1e3, max_accel_xy_m_s2=1e5,
                    max_yaw_rate_deg_s=1e5, max_gimbal_rate_deg_s=1e5)


def test_config_defaults_auto_and_minus_30_deg():
    cam = CameraConfig()
    assert cam.mount == "auto" and cam.pitch_deg == -30.0 and math.isclose(cam.pitch_rad, -math.pi / 6)
    assert validate(CoreConfig, {"camera": {"mount": "fixed", "pitch_deg": -45}}).camera.mount == "fixed"


def test_mount_model_pose_comes_from_measurements_only():
    fixed = MountModel("fixed", math.radians(-30))
    assert fixed.actuated == FIXED_DOF and fixed.fixed_camera
    assert fixed.camera_pose(0.7, None, None) == (0.7, math.radians(-30))
    assert fixed.camera_pose(0.7, 1.0, -1.0) == (0.7, math.radians(-30))  # a gimbal's report is not ours
    assert fixed.camera_pose(None, None, None) is None
    gimbal = MountModel("gimbal")
    assert gimbal.actuated == GIMBAL_DOF and not gimbal.fixed_camera
    assert gimbal.camera_pose(0.7, None, None) is None          # no measured attitude: unknown
    assert gimbal.camera_pose(0.7, 1.2, -0.4) == (1.2, -0.4)
    assert gimbal.camera_pose(0.7, None, -0.4) == (0.7, -0.4)   # pitch-only gimbal: yaw = heading


def test_resolve_auto():
    assert resolve_auto(True, 0.0, 3.0) == "gimbal"
    assert resolve_auto(False, 1.0, 3.0) is None
    assert resolve_auto(False, 3.0, 3.0) == "fixed"
    assert resolve_auto(True, 10.0, 3.0) == "gimbal"


@settings(max_examples=40, deadline=None)
@given(yaw=st.floats(-math.pi, math.pi), pitch=st.floats(-1.5, 0.0),
       q=st.lists(st.floats(-3.0, 3.0), min_size=4, max_size=4), depth=st.floats(5.0, 200.0))
def test_fixed_jacobian_is_the_first_four_columns_and_matches_finite_differences(yaw, pitch, q, depth):
    J4 = robot_jacobian(yaw, pitch, 0.3, fixed_camera=True)
    assert J4.shape == (6, 4)
    assert np.allclose(J4, robot_jacobian(yaw, pitch)[:, :4])
    q = np.array(q)
    pc = np.array([0.0, 0.0, -50.0])
    pt = pc + rot_ned_from_camera(yaw, pitch) @ np.array([0.1 * depth, -0.05 * depth, depth])

    def s_at(tau):  # the camera keeps its pitch; only the heading turns
        R_t = rot_ned_from_camera(yaw + q[3] * tau, pitch)
        p = ned_to_camera(pt, pc + q[:3] * tau, R_t)
        return p[:2] / p[2], 1.0 / p[2]

    h = 1e-6
    (a1, b1), (a0, b0) = s_at(h), s_at(-h)
    fd = np.concatenate([(a1 - a0) / (2 * h), [(b1 - b0) / (2 * h)]])
    s = feature_from_point(ned_to_camera(pt, pc, rot_ned_from_camera(yaw, pitch)))
    assert np.allclose(interaction_matrix(s) @ J4 @ q, fd, rtol=1e-4, atol=1e-8)


PITCH = math.radians(-30)


def _seen(target, p, yaw_off=0.08):
    d = target - p
    return math.atan2(d[1], d[0]) + yaw_off, PITCH


def test_fixed_unsaturated_law_gives_exponential_error_dynamics_without_gimbal_rates():
    cfg = CoreConfig(camera=FIXED, limits=WIDE, control=ControlConfig(lambda_gain=0.8))
    cam = cfg.camera.model()
    target, v_t = np.array([5.0, -3.0, 0.0]), np.array([2.0, 1.0, 0.0])
    p = np.array([-90.0, 20.0, -45.0])
    yaw, pitch = _seen(target, p)
    p_cam = ned_to_camera(target, p, rot_ned_from_camera(yaw, pitch))
    uv = cam.project(p_cam)
    assert cam.in_fov(uv)
    c = compute_command(p, yaw, pitch, uv, target, v_t, np.array([[-60.0, 90.0, -50.0]]), cfg)
    assert c.reason == "track" and c.gimbal_pitch_rate_rad_s == 0.0 and c.gimbal_yaw_rate_rad_s == 0.0
    s = feature_from_point(p_cam)
    e = s - desired_feature(cfg.control.desired_distance_m)
    q = c.qdot[:4].copy()
    q[:3] -= v_t
    edot = interaction_matrix(s) @ robot_jacobian(yaw, pitch, fixed_camera=True) @ q
    assert np.allclose(edot, -0.8 * e, rtol=1e-6, atol=1e-12)
    # the explicit argument overrides the config (auto resolved at run time by the agent)
    g = compute_command(p, yaw, pitch, uv, target, v_t, np.zeros((0, 3)), CoreConfig(limits=WIDE),
                        fixed_camera=True)
    assert g.gimbal_pitch_rate_rad_s == 0.0


def test_fixed_acquisition_climbs_to_the_geometry_altitude_and_yaws():
    """Target not in view: yaw towards it, approach, and head for d_q·sin(−θ) above it (50 m at −30°)."""
    cfg = CoreConfig(camera=FIXED)
    c = compute_command(np.array([0.0, 0.0, -20.0]), 0.0, PITCH, None, np.array([0.0, 300.0, 0.0]),
                        np.zeros(3), np.zeros((0, 3)), cfg)
    assert c.reason == "acquire" and c.yaw_rate_rad_s > 0 and c.gimbal_pitch_rate_rad_s == 0.0
    assert c.vel_ned_m_s[2] < 0 and c.vel_ned_m_s[1] > 0  # up and towards the target


maybe_nan = st.one_of(st.floats(-500, 500), st.just(float("nan")), st.just(float("inf")))


@settings(max_examples=150, deadline=None)
@given(pos=st.tuples(st.floats(-500, 500), st.floats(-500, 500), st.floats(-200, 0)),
       yaw=st.floats(-4, 4), pitch=st.floats(-1.6, 0.0),
       uv=st.one_of(st.none(), st.tuples(maybe_nan, maybe_nan)),
       tgt=st.one_of(st.none(), st.tuples(maybe_nan, maybe_nan, maybe_nan)),
       vel=st.one_of(st.none(), st.tuples(maybe_nan, maybe_nan, maybe_nan)),
       nb=st.lists(st.tuples(maybe_nan, maybe_nan, maybe_nan), max_size=3),
       mode=st.sampled_from(["nullspace", "paper"]))
def test_fixed_degenerate_inputs_never_produce_nan(pos, yaw, pitch, uv, tgt, vel, nb, mode):
    cfg = CoreConfig(camera=FIXED, control=ControlConfig(mode=mode))
    c = compute_command(np.array(pos), yaw, pitch, uv, tgt, vel, np.array(nb).reshape(-1, 3), cfg)
    assert c.reason in REASONS and np.all(np.isfinite(c.qdot)) and c.gimbal_pitch_rate_rad_s == 0.0


@pytest.mark.parametrize("where", [(0.0, 0.0, -50.0), (0.3, 0.0, -0.5), (-100.0, 0.0, -50.0)])
def test_fixed_straight_above_too_close_or_behind_is_finite(where):
    """Target right below (out of a −30° view), 0.5 m away, behind: a finite command with a reason."""
    c = compute_command(np.array(where), math.pi, math.radians(-30), None, np.zeros(3), np.zeros(3),
                        np.zeros((0, 3)), CoreConfig(camera=FIXED))
    assert c.reason in ("acquire", "behind_camera", "too_close") and np.all(np.isfinite(c.qdot))


def test_pure_sim_fixed_minus_30_converges_from_the_papers_start_at_50_m():
    cfg = paper_core_config(camera=FIXED)
    r = simulate(cfg, Scenario(steps=200))
    s = summary(r)
    assert np.all(r.gimbal_pitch_rad == pytest.approx(math.radians(-30)))
    assert s.converged_iteration is not None and s.converged_iteration <= 60
    assert max(s.final_e_z) < 1e-3
    # the geometry sets the altitude: d_q·sin 30° = 50 m (the paper's 50 m / 100 m)
    assert np.allclose(-r.pos_ned_m[-1, :, 2], 50.0, atol=0.5)
    assert s.min_separation_m > 15.0


# --- gimbal pitch target (camera.gimbal_pitch_integrate) ---------------------------------------------
def test_gimbal_pitch_target_steps_from_the_measurement_or_integrates_the_rate():
    lo, hi = math.radians(-90.0), math.radians(30.0)
    assert gimbal_pitch_target(-0.5, 0.2, 0.1, lo, hi) == pytest.approx(-0.48)
    assert gimbal_pitch_target(-0.5, 0.2, 0.1, lo, hi, prev_target_rad=-0.49) == pytest.approx(-0.47)
    # re-anchored when the gimbal did not follow (more than 3° apart), clipped to the range
    far = -0.5 + math.radians(4.0)
    assert gimbal_pitch_target(-0.5, 0.2, 0.1, lo, hi, prev_target_rad=far) == pytest.approx(-0.48)
    assert gimbal_pitch_target(hi - 0.001, 1.0, 0.1, lo, hi) == hi


@pytest.mark.parametrize("gain", [1.0, 3.0])
def test_gimbal_pitch_target_integrated_does_not_ring_through_a_stale_status(gain):
    """A gimbal that reaches its target within a step, its attitude reported one step late (a 10 Hz
    status), the rate θ̇ = −λ₁ (θ − θ_d) from the current image: stepping from the stale measurement
    gives θ_{k+1} = θ_{k−1} − λ₁Δt (θ_k − θ_d), whose root ≈ −(1 + λ₁Δt/2) rings and grows at the
    Nyquist frequency for any gain; integrating gives θ_{k+1} = θ_k − λ₁Δt (θ_k − θ_d)."""
    lo, hi, dt, goal = math.radians(-90.0), math.radians(30.0), 0.1, -0.5

    def fly(integrate: bool) -> np.ndarray:
        theta = [-0.5 + math.radians(1.0)] * 2
        target = None
        for _ in range(60):
            rate = -gain * (theta[-1] - goal)
            target = gimbal_pitch_target(theta[-2], rate, dt, lo, hi, target if integrate else None)
            theta.append(target)
        return np.abs(np.array(theta) - goal)

    stepped, integrated = fly(False), fly(True)
    assert integrated[-1] < 1e-2 * integrated[0]
    assert stepped[-10:].max() > 0.5 * stepped[0]  # still ringing (or growing, at the higher gain)
    assert np.all(np.abs(np.diff(np.sign(np.diff(integrated[2:])))) < 2)  # monotone: no ringing

class _GimbalLink:
    """Records GIMBAL_MANAGER_SET_ATTITUDE calls (the only output of CameraMount.command)."""

    def __init__(self) -> None:
        self.sent: list[tuple[float, float, float, bool]] = []

    def send_gimbal_attitude(self, pitch_rad, yaw_rad=0.0, pitch_rate_rad_s=math.nan, *,
                             yaw_in_earth_frame=False):
        self.sent.append((pitch_rad, yaw_rad, pitch_rate_rad_s, yaw_in_earth_frame))


def test_gimbal_yaw_lock_sends_the_integrated_earth_yaw_and_the_heading_follows():
    from swarm_ctl.agent.mount import CameraMount
    from swarm_ctl.config import LimitsConfig

    cfg = CameraConfig(mount="gimbal", gimbal_yaw_lock=True)
    link = _GimbalLink()
    m = CameraMount(cfg, LimitsConfig(), link, clock=None, name="v1")
    assert m.yaw_locked
    for k in range(3):  # the camera does not turn (measured 0.5 rad): the setpoint advances by ψ̇Δt
        m.command(0.1 * k, -0.5, 0.0, 0.1, yaw_rad=0.5, yaw_rate_rad_s=0.2)
    assert [s[3] for s in link.sent] == [True] * 3  # earth frame, every tick
    assert [s[1] for s in link.sent] == pytest.approx([0.51, 0.53, 0.55])  # 0.5 + 0.02 k + half a step
    # the heading follows the camera (k = 1/s) on top of the law's rate, within the yaw-rate limit
    assert m.vehicle_yaw_rate(0.2, 0.5, 0.4) == pytest.approx(0.3)
    assert m.vehicle_yaw_rate(0.0, 3.0, -3.0) == pytest.approx(6.0 - 2 * math.pi)  # across ±π
    assert m.vehicle_yaw_rate(0.0, 2.0, 0.0) == pytest.approx(math.radians(60.0))  # clipped
    off = CameraMount(CameraConfig(mount="gimbal"), LimitsConfig(), _GimbalLink(), clock=None, name="v2")
    assert not off.yaw_locked
    off.command(0.0, -0.5, 0.0, 0.1, yaw_rad=0.5, yaw_rate_rad_s=0.2)
    assert off.link.sent[0][1:] == (0.0, 0.0, False)  # yaw relative to the heading: 0


def test_gimbal_yaw_lock_is_not_used_on_a_gimbal_without_a_yaw_lock(caplog):
    """GIMBAL_MANAGER_INFORMATION without HAS_YAW_AXIS | HAS_YAW_LOCK (a pitch-only gimbal): the lock is
    dropped with one warning and the camera turns with the heading; a capable gimbal keeps it."""
    from pymavlink.dialects.v20 import common as mavlink2

    from swarm_ctl.agent.mount import CameraMount
    from swarm_ctl.config import LimitsConfig

    def info(caps: int):
        return mavlink2.MAVLink_gimbal_manager_information_message(0, caps, 154, 0, 0, -1.5, 0.5, 0, 0)

    F = mavlink2
    pitch_only = F.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_AXIS | F.GIMBAL_MANAGER_CAP_FLAGS_HAS_PITCH_LOCK
    full = pitch_only | F.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS | F.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_LOCK
    for caps, locked in ((pitch_only, False), (full, True)):
        link = _GimbalLink()
        m = CameraMount(CameraConfig(mount="gimbal", gimbal_yaw_lock=True), LimitsConfig(), link, clock=None,
                        name="v1")
        caplog.clear()
        m._on_gimbal(info(caps))
        m._on_gimbal(info(caps))
        assert m.yaw_locked is locked
        warned = [r for r in caplog.records if "no earth-frame yaw lock" in r.message]
        assert len(warned) == (0 if locked else 1)
        m.command(0.0, -0.5, 0.0, 0.1, yaw_rad=0.5, yaw_rate_rad_s=0.2)
        assert link.sent[0][3] is locked

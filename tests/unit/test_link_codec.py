"""Link codec: type_mask, setpoint / gimbal / command encoding through real pymavlink bytes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.geometry import frames
from swarm_ctl.link import codec


def _roundtrip(msg):
    tx = mavlink.MAVLink(None, srcSystem=7, srcComponent=191)
    rx = mavlink.MAVLink(None, 0, 0)
    out = rx.parse_buffer(msg.pack(tx))
    assert out and len(out) == 1
    return out[0]


def test_velocity_yaw_rate_type_mask_is_0x05c7():
    assert codec.VELOCITY_YAW_RATE_TYPE_MASK == 0x05C7 == 1479
    used = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
            | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
    assert codec.VELOCITY_YAW_RATE_TYPE_MASK & used == 0


def test_velocity_setpoint_on_the_wire():
    msg = _roundtrip(codec.velocity_ned_setpoint(np.array([1.5, -2.0, 0.25]), 0.1, target_system=3,
                                                 target_component=1, time_boot_ms=(1 << 32) + 5))
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (msg.target_system, msg.target_component, msg.time_boot_ms) == (3, 1, 5)
    assert msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED and msg.type_mask == 0x05C7
    assert (msg.vx, msg.vy, msg.vz, msg.yaw_rate) == pytest.approx((1.5, -2.0, 0.25, 0.1))
    values = [msg.x, msg.y, msg.z, msg.afx, msg.afy, msg.afz, msg.yaw]
    assert all(math.isfinite(v) and v == 0.0 for v in values)  # ignored fields: 0, never NaN


def test_velocity_yaw_setpoint_carries_angle_and_rate():
    """With a yaw angle: type_mask 0x01C7 (PX4 uses both: the angle, the rate as its feed-forward)."""
    msg = _roundtrip(codec.velocity_ned_setpoint([1.0, 0.0, 0.0], -0.2, target_system=1, target_component=1,
                                                 time_boot_ms=0, yaw_rad=3.5))
    assert msg.type_mask == 0x01C7 == codec.VELOCITY_YAW_TYPE_MASK
    assert (msg.yaw, msg.yaw_rate) == pytest.approx((3.5 - 2 * math.pi, -0.2), abs=1e-6)
    with pytest.raises(ValueError, match="yaw_rad"):
        codec.velocity_ned_setpoint([0, 0, 0], 0.0, target_system=1, target_component=1, time_boot_ms=0,
                                    yaw_rad=math.nan)


def test_velocity_setpoint_with_the_horizontal_acceleration_feed_forward():
    """accel_ne_m_s2 clears AX/AY (0x0507 with a yaw rate, 0x0107 with a yaw angle); AZ stays ignored."""
    msg = _roundtrip(codec.velocity_ned_setpoint([8.0, 0.0, 0.0], 0.1, target_system=1, target_component=1,
                                                 time_boot_ms=0, accel_ne_m_s2=[7.84, -0.5]))
    assert msg.type_mask == 0x0507 == codec.VELOCITY_YAW_RATE_TYPE_MASK & ~codec.ACCEL_XY_BITS
    assert (msg.afx, msg.afy, msg.afz) == pytest.approx((7.84, -0.5, 0.0))
    assert msg.type_mask & mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    msg = _roundtrip(codec.velocity_ned_setpoint([1.0, 0.0, 0.0], 0.0, target_system=1, target_component=1,
                                                 time_boot_ms=0, yaw_rad=0.5, accel_ne_m_s2=(1.0, 0.0)))
    assert msg.type_mask == 0x0107
    for bad in ([math.nan, 0.0], [0.0, math.inf], [1.0, 2.0, 3.0]):
        with pytest.raises(ValueError, match="accel_ne_m_s2"):
            codec.velocity_ned_setpoint([0, 0, 0], 0.0, target_system=1, target_component=1, time_boot_ms=0,
                                        accel_ne_m_s2=bad)


@pytest.mark.parametrize("vel,rate", [([math.nan, 0, 0], 0.0), ([0, 0, math.inf], 0.0), ([0, 0, 0], math.nan),
                                      ([0, 0], 0.0), ([[0, 0, 0]], 0.0)])
def test_velocity_setpoint_rejects_bad_values(vel, rate):
    with pytest.raises(ValueError):
        codec.velocity_ned_setpoint(vel, rate, target_system=1, target_component=1, time_boot_ms=0)


def test_gimbal_message_nan_means_ignore():
    msg = _roundtrip(codec.gimbal_pitch_yaw_message(-0.7, math.nan, math.nan, 0.2, target_system=2,
                                                    target_component=1))
    assert msg.pitch == pytest.approx(-0.7) and math.isnan(msg.yaw) and math.isnan(msg.pitch_rate)
    assert msg.yaw_rate == pytest.approx(0.2)
    assert msg.flags == codec.GIMBAL_EARTH_FRAME_FLAGS
    with pytest.raises(ValueError):
        codec.gimbal_pitch_yaw_message(math.inf, 0, 0, 0, target_system=2, target_component=1)
    with pytest.raises(ValueError):
        codec.gimbal_pitch_yaw_message(math.nan, math.nan, math.nan, math.nan, target_system=2,
                                       target_component=1)


@pytest.mark.parametrize("yaw,pitch", [(0.0, -0.5), (2.0, -1.2), (-3.0, 0.3)])
def test_gimbal_attitude_earth_frame(yaw, pitch):
    q = frames.quat_wxyz_from_rot(frames.rot_ned_from_body(yaw, pitch))
    y, p = codec.gimbal_earth_yaw_pitch(q, mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME, None)
    assert (y, p) == pytest.approx((yaw, pitch))


def test_gimbal_attitude_vehicle_frame_adds_vehicle_yaw():
    q = frames.quat_wxyz_from_rot(frames.rot_ned_from_body(0.5, -0.4))
    y, p = codec.gimbal_earth_yaw_pitch(q, mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME, 1.0)
    assert (y, p) == pytest.approx((1.5, -0.4))
    y, p = codec.gimbal_earth_yaw_pitch(q, mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME, None)
    assert y is None and p == pytest.approx(-0.4)
    with pytest.raises(ValueError):
        codec.gimbal_earth_yaw_pitch([math.nan] * 4, 0, 0.0)


def test_command_long_padding_and_names():
    msg = _roundtrip(codec.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, math.nan], target_system=4,
                                        target_component=1, confirmation=2))
    assert msg.command == 22 and msg.confirmation == 2 and math.isnan(msg.param4) and msg.param7 == 0.0
    with pytest.raises(ValueError):
        codec.command_long(400, [0.0] * 8, target_system=1, target_component=1)
    with pytest.raises(ValueError):
        codec.command_long(400, [math.inf], target_system=1, target_component=1)
    assert codec.message_id("home_position") == mavlink.MAVLINK_MSG_ID_HOME_POSITION
    with pytest.raises(ValueError):
        codec.message_id("NO_SUCH_MESSAGE")
    assert codec.result_name(mavlink.MAV_RESULT_TEMPORARILY_REJECTED) == "TEMPORARILY_REJECTED"
    assert codec.result_name(None) == "no ACK"
    assert codec.command_name(mavlink.MAV_CMD_DO_SET_MODE) == "DO_SET_MODE"


def _gimbal_via_rotations(q, flags, vehicle_yaw):
    """The rotation-matrix definition (scipy path) the closed form must reproduce."""
    R = frames.rot_from_quat_wxyz(np.asarray(q, float))
    earth = bool(flags & mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME) or (
        bool(flags & mavlink.GIMBAL_DEVICE_FLAGS_YAW_LOCK)
        and not flags & mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME)
    if not earth:
        if vehicle_yaw is None:
            return None, float(frames.euler_zyx_from_rot(R)[1])
        R = frames.rot_ned_from_body(vehicle_yaw) @ R
    yaw, pitch, _ = frames.euler_zyx_from_rot(R)
    return float(frames.wrap_pi(yaw)), float(pitch)


def test_gimbal_closed_form_equals_rotation_composition():
    rng = np.random.default_rng(7)
    flag_sets = (mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME,
                 mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME, mavlink.GIMBAL_DEVICE_FLAGS_YAW_LOCK, 0)
    for _ in range(300):
        q = list(rng.normal(size=4) * rng.uniform(0.05, 5.0))  # not normalised on purpose
        for flags in flag_sets:
            for vyaw in (None, float(rng.uniform(-4.0, 4.0))):
                got = codec.gimbal_earth_yaw_pitch(q, flags, vyaw)
                want = _gimbal_via_rotations(q, flags, vyaw)
                assert (got[0] is None) == (want[0] is None)
                assert got[1] == pytest.approx(want[1], abs=1e-12)
                if want[0] is not None:
                    assert float(frames.wrap_pi(got[0] - want[0])) == pytest.approx(0.0, abs=1e-12)
                    assert -math.pi <= got[0] < math.pi
    for bad in ([0.0] * 4, [math.nan, 0.0, 0.0, 1.0], [math.inf, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0]):
        with pytest.raises(ValueError):
            codec.gimbal_earth_yaw_pitch(bad, mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME, 0.0)
    with pytest.raises(ValueError):
        codec.gimbal_earth_yaw_pitch([1.0, 0.0, 0.0, 0.0], 0, math.nan)


def test_rot_ned_from_camera_scalar_fast_path_equals_array_path():
    """frames.rot_ned_from_camera's closed form for scalars = the scipy composition (lead's frames.py)."""
    rng = np.random.default_rng(3)
    yaws, pitches = rng.uniform(-4.0, 4.0, 200), rng.uniform(-1.6, 1.6, 200)
    batch = frames.rot_ned_from_camera(yaws, pitches)  # (N,) arrays: the scipy path
    for k in range(200):
        R = frames.rot_ned_from_camera(float(yaws[k]), float(pitches[k]))
        assert R.shape == (3, 3)
        np.testing.assert_allclose(R, batch[k], atol=1e-14)
        np.testing.assert_allclose(R, frames.rot_ned_from_body(yaws[k], pitches[k]) @ frames.R_GC, atol=1e-14)
    np.testing.assert_allclose(frames.rot_ned_from_camera(1, 0), frames.rot_ned_from_camera(np.array(1.0),
                                                                                           np.array(0.0)))
    for bad in ((math.nan, 0.0), (0.0, math.inf)):
        with pytest.raises(ValueError, match="must be finite"):
            frames.rot_ned_from_camera(*bad)

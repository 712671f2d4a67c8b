"""The bridge's MAVLink gimbal device: set-attitude decoding, slew-rate and range limits, wire messages."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.bridge.gimbal_device import GimbalDevice, GimbalLimits, setpoint_from_set_attitude, slew
from swarm_ctl.geometry.frames import quat_wxyz_from_rot, rot_ned_from_body
from swarm_ctl.link import codec

NAN4 = [math.nan] * 4


def _q(yaw, pitch):
    return [float(x) for x in quat_wxyz_from_rot(rot_ned_from_body(yaw, pitch, 0.0))]


def test_slew_is_rate_and_range_limited():
    assert slew(0.0, 1.0, 0.1, -2, 2) == pytest.approx(0.1)
    assert slew(0.0, -1.0, 0.1, -2, 2) == pytest.approx(-0.1)
    assert slew(0.95, 1.0, 0.1, -2, 2) == pytest.approx(1.0)
    assert slew(0.0, 5.0, 10.0, -2, 0.5) == 0.5


@pytest.mark.parametrize("flags, earth", [
    (mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME, True),
    (mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME, False),
    (mavlink.GIMBAL_DEVICE_FLAGS_YAW_LOCK, True),                      # legacy rule: lock = earth
    (mavlink.GIMBAL_DEVICE_FLAGS_YAW_LOCK | mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME, False),
    (12, False),                                                        # what PX4 sends at rest
])
def test_set_attitude_frames(flags, earth):
    sp = setpoint_from_set_attitude(_q(0.4, -0.6), (math.nan,) * 3, flags)
    assert sp.yaw_in_earth_frame is earth
    assert sp.yaw_rad == pytest.approx(0.4) and sp.pitch_rad == pytest.approx(-0.6)


def test_nan_quaternion_means_rates_or_hold():
    sp = setpoint_from_set_attitude(NAN4, (math.nan, 0.2, math.nan), 12)
    assert math.isnan(sp.pitch_rad) and math.isnan(sp.yaw_rad)
    assert sp.pitch_rate_rad_s == pytest.approx(0.2) and math.isnan(sp.yaw_rate_rad_s)


class _Msg:
    def __init__(self, typ, **kw):
        self._t = typ
        self.__dict__.update(kw)

    def get_type(self):
        return self._t

    def get_srcSystem(self):  # noqa: N802 - pymavlink's name
        return 1

    def get_srcComponent(self):  # noqa: N802
        return 1


def _device(limits=None):
    sent = []
    d = GimbalDevice(1, sent.append, limits=limits or GimbalLimits(max_rate_rad_s=math.radians(60)),
                     pitch_rad=math.radians(-30))
    return d, sent


def test_device_slews_to_an_earth_frame_setpoint_and_reports_it():
    d, sent = _device()
    d.set_vehicle_yaw(1.0)
    d.on_message(_Msg("GIMBAL_DEVICE_SET_ATTITUDE", target_system=1, target_component=0,
                      flags=mavlink.GIMBAL_DEVICE_FLAGS_YAW_LOCK | 12, q=_q(1.5, math.radians(-80)),
                      angular_velocity_x=math.nan, angular_velocity_y=math.nan, angular_velocity_z=math.nan),
                 0.0, 0)
    for k in range(6):
        d.step(k * 0.1)
    # 0.5 s at 60°/s: pitch −30° → −60° (of −80°); the yaw was 0.5 rad (28.6°) away → reached
    assert math.degrees(d.pitch_rad) == pytest.approx(-60.0)
    assert d.earth_yaw_rad == pytest.approx(1.5, abs=1e-9)
    for k in range(6, 20):
        d.step(k * 0.1)
    assert math.degrees(d.pitch_rad) == pytest.approx(-80.0)
    msg = d.status_message(1234)
    packed = msg.pack(mavlink.MAVLink(None, 1, 154))
    back = mavlink.MAVLink(None).parse_char(packed)
    yaw, pitch = codec.gimbal_earth_yaw_pitch(back.q, back.flags, 1.0)
    assert yaw == pytest.approx(1.5, abs=1e-5) and pitch == pytest.approx(math.radians(-80), abs=1e-5)
    assert back.flags & mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME


def test_device_pitch_range_and_information_request():
    d, sent = _device(GimbalLimits(pitch_min_rad=math.radians(-60), max_rate_rad_s=10.0))
    d.on_message(_Msg("GIMBAL_DEVICE_SET_ATTITUDE", target_system=0, target_component=0, flags=12,
                      q=_q(0.0, math.radians(-89)), angular_velocity_x=math.nan, angular_velocity_y=math.nan,
                      angular_velocity_z=math.nan), 0.0, 0)
    d.step(0.0)
    d.step(1.0)
    assert math.degrees(d.pitch_rad) == pytest.approx(-60.0)
    # another vehicle's set-attitude is not ours
    other = _Msg("GIMBAL_DEVICE_SET_ATTITUDE", target_system=2, target_component=0, flags=12, q=_q(0, 0),
                 angular_velocity_x=0, angular_velocity_y=0, angular_velocity_z=0)
    assert not d.on_message(other, 0.0, 0)
    assert d.on_message(_Msg("COMMAND_LONG", command=mavlink.MAV_CMD_REQUEST_MESSAGE,
                             param1=float(mavlink.MAVLINK_MSG_ID_GIMBAL_DEVICE_INFORMATION),
                             target_system=0, target_component=0), 0.0, 5)
    info = [m for m in sent if m.get_type() == "GIMBAL_DEVICE_INFORMATION"]
    assert len(info) == 1 and info[0].pitch_min == pytest.approx(math.radians(-60))
    assert not [m for m in sent if m.get_type() == "COMMAND_ACK"]  # a broadcast request is not ACKed


def test_status_rate_at_least_20_hz():
    with pytest.raises(ValueError, match="20 Hz"):
        GimbalDevice(1, lambda m: None, status_rate_hz=10.0)
    d, sent = _device()
    for k in range(101):
        d.tick(k * 0.01, k * 10)
    n = sum(1 for m in sent if m.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS")
    assert 29 <= n <= 32  # 30 Hz over 1 s

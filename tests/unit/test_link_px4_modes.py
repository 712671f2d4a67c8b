"""PX4 custom_mode packing and DO_SET_MODE parameters against pymavlink's PX4 tables."""

from __future__ import annotations

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.wire.px4_modes import (
    FlightMode,
    decode_custom_mode,
    do_set_mode_params,
    encode_custom_mode,
    mode_name,
)


def test_offboard_is_main_mode_6_shifted_16():
    assert FlightMode.OFFBOARD.custom_mode == mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD << 16 == 6 << 16


def test_hold_is_auto_loiter():
    auto, loiter = mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LOITER
    assert FlightMode.HOLD.value == (auto, loiter)
    assert FlightMode.HOLD.custom_mode == (4 << 16) | (3 << 24)


@pytest.mark.parametrize("name", sorted(mavutil.px4_map))
def test_every_pymavlink_px4_mode_round_trips(name):
    _base, main, sub = mavutil.px4_map[name]
    custom = encode_custom_mode(main, sub)
    assert decode_custom_mode(custom) == (main, sub)
    mode = FlightMode.from_custom_mode(custom)
    assert mode is not None and mode.custom_mode == custom


@pytest.mark.parametrize("mode", list(FlightMode))
def test_round_trip_and_set_mode_params(mode):
    assert FlightMode.from_custom_mode(mode.custom_mode) is mode
    p1, p2, p3 = do_set_mode_params(mode)
    assert p1 == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert (p2, p3) == (float(mode.main_mode), float(mode.sub_mode))
    assert mode_name(mode.custom_mode) == mode.name


def test_reserved_bits_and_unknown_modes():
    assert FlightMode.from_custom_mode(FlightMode.POSITION.custom_mode | 0x1234) is FlightMode.POSITION
    assert FlightMode.from_custom_mode(encode_custom_mode(42, 0)) is None
    assert FlightMode.from_custom_mode(0) is None
    assert mode_name(encode_custom_mode(42, 1)) == "main=42 sub=1"


def test_encode_rejects_out_of_range():
    with pytest.raises(ValueError):
        encode_custom_mode(256, 0)
    with pytest.raises(ValueError):
        encode_custom_mode(4, -1)
    with pytest.raises(ValueError):
        decode_custom_mode(1 << 32)

"""Stream rates fitted to a link's byte budget (swarm_ctl.link.budget) and the mission field that sets it."""

import pytest
from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.config import MissionConfig, validate
from swarm_ctl.errors import ConfigError
from swarm_ctl.link.budget import fit_stream_rates, frame_bytes

WANTED = {"LOCAL_POSITION_NED": 50.0, "ATTITUDE": 50.0, "GLOBAL_POSITION_INT": 1.0}
FLOOR = {"LOCAL_POSITION_NED": 20.0, "ATTITUDE": 20.0}


def test_frame_bytes_is_what_pymavlink_puts_on_the_wire():
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    att = mavlink.MAVLink_attitude_message(1234, 0.1, -0.2, 3.0, 0.01, 0.02, 0.03)  # no zero field
    assert len(att.pack(mav)) == frame_bytes("ATTITUDE") == 40
    lpn = mavlink.MAVLink_local_position_ned_message(1, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3)
    assert len(lpn.pack(mav)) == frame_bytes("LOCAL_POSITION_NED")
    assert frame_bytes("ATTITUDE", signed=True) == 53
    with pytest.raises(ValueError, match="unknown MAVLink message"):
        frame_bytes("NOT_A_MESSAGE")


def test_a_roomy_link_gets_what_was_asked_for():
    plan = fit_stream_rates(23_000, WANTED, FLOOR)  # PX4 over a 921600 serial line measured ≈ 23 kB/s
    assert plan.rates_hz == WANTED and plan.fits
    assert plan.bytes_s == pytest.approx(101 * 40)


def test_a_radio_scales_every_stream_by_one_factor_to_fit_its_share():
    plan = fit_stream_rates(5760, WANTED, FLOOR)  # a 57600-baud SiK radio
    usable = 0.8 * 5760 - 700
    assert plan.fits and plan.bytes_s == pytest.approx(usable)
    r = plan.rates_hz
    assert r["LOCAL_POSITION_NED"] == pytest.approx(r["ATTITUDE"]) and r["ATTITUDE"] < 50.0
    assert r["LOCAL_POSITION_NED"] / r["GLOBAL_POSITION_INT"] == pytest.approx(50.0)  # ratios kept


def test_too_small_a_link_keeps_the_floors_and_says_it_does_not_fit():
    plan = fit_stream_rates(1500, WANTED, FLOOR)
    assert not plan.fits
    assert plan.rates_hz["LOCAL_POSITION_NED"] == 20.0 and plan.rates_hz["ATTITUDE"] == 20.0
    assert plan.bytes_s > plan.usable_bytes_s


def test_stopped_streams_stay_stopped_and_a_bad_budget_is_refused():
    plan = fit_stream_rates(5760, {**WANTED, "ODOMETRY": 0.0}, FLOOR)
    assert plan.rates_hz["ODOMETRY"] == 0.0
    for bad in (0.0, -5.0, float("nan")):
        with pytest.raises(ValueError, match="budget"):
            fit_stream_rates(bad, WANTED)


def test_the_mission_field_is_validated_with_its_name():
    ok = validate(MissionConfig, {"vehicles": [{"url": "serial:///dev/ttyUSB0:57600", "system_id": 1,
                                                "link_budget_bytes_s": 5760}]})
    assert ok.vehicles[0].link_budget_bytes_s == 5760
    with pytest.raises(ConfigError, match=r"vehicles\.0\.link_budget_bytes_s"):
        validate(MissionConfig, {"vehicles": [{"url": "udpin://0.0.0.0:14540", "system_id": 1,
                                               "link_budget_bytes_s": -1}]})

"""The judgement of PX4's offboard-loss parameters the agent reads at start (pure)."""

from __future__ import annotations

import pytest

from swarm_ctl.agent.vehicle_failsafe import offboard_loss_summary, offboard_loss_warnings
from swarm_ctl.wire.params import decode_bytewise, encode_bytewise
from swarm_ctl.wire.px4_modes import OffboardLossAction

PX4_DEFAULTS = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0}  # measured on PX4 SITL (docs/PX4.md)


def test_px4_defaults_hold_or_land_without_a_warning():
    assert offboard_loss_warnings(PX4_DEFAULTS, max_speed_xy_m_s=12.0) == []
    s = offboard_loss_summary(PX4_DEFAULTS)
    assert "COM_OF_LOSS_T = 1 s" in s and "COM_OBL_RC_ACT = 0 (Position" in s and "descends and lands" in s


@pytest.mark.parametrize("action", [OffboardLossAction.POSITION, OffboardLossAction.RETURN,
                                    OffboardLossAction.LAND, OffboardLossAction.HOLD])
def test_actions_that_keep_the_vehicle_near_are_safe(action):
    assert offboard_loss_warnings({"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": int(action)},
                                  max_speed_xy_m_s=12.0) == []


@pytest.mark.parametrize("action, why", [(1, "can fly off"), (2, "can fly off"), (6, "falls"),
                                         (7, "falls"), (9, "not a known action")])
def test_actions_that_can_lose_the_vehicle_are_named_with_the_fix(action, why):
    (w,) = offboard_loss_warnings({"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": action}, max_speed_xy_m_s=12.0)
    assert w.startswith(f"COM_OBL_RC_ACT = {action}") and why in w and "set 5 (Hold) or 4 (Land)" in w


def test_a_long_offboard_loss_timeout_says_how_far_the_last_setpoint_carries():
    (w,) = offboard_loss_warnings({"COM_OF_LOSS_T": 10.0, "COM_OBL_RC_ACT": 5}, max_speed_xy_m_s=12.0)
    assert "COM_OF_LOSS_T = 10 s" in w and "up to 120 m at 12 m/s" in w
    assert offboard_loss_warnings({"COM_OF_LOSS_T": 3.0, "COM_OBL_RC_ACT": 5}, max_speed_xy_m_s=12.0) == []


def test_unanswered_parameters_are_reported_not_assumed():
    ws = offboard_loss_warnings({}, max_speed_xy_m_s=12.0)
    assert len(ws) == 2 and all("not reported" in w for w in ws)
    assert "not read" in offboard_loss_summary({})


def test_int32_parameters_travel_bytewise():
    wire = encode_bytewise(5, 6)  # MAV_PARAM_TYPE_INT32
    assert wire != 5.0 and decode_bytewise(wire, 6) == 5
    assert decode_bytewise(encode_bytewise(1.5, 9), 9) == 1.5  # REAL32 as is


def test_a_restart_hint_only_for_udpout_from_an_ephemeral_port():
    from swarm_ctl.agent.vehicle_failsafe import restart_hint

    hint = restart_hint("udpout://127.0.0.1:14581")
    assert hint and "udpout://127.0.0.1:14581?bind=PORT" in hint and "first sender" in hint
    for stable in ("udpout://127.0.0.1:14581?bind=14541", "udpin://127.0.0.1:14541",
                   "serial:///dev/ttyAMA0:921600", "tcpout://127.0.0.1:5760"):
        assert restart_hint(stable) is None, stable


def test_mission_status_shows_each_unsafe_value_to_the_operator():
    from swarm_ctl.agent.cli_mission import _fmt_vehicle

    v = {"name": "v2", "system_id": 2, "link": "ok", "phase": "tracking", "control_mode": "track",
         "flight_mode": "OFFBOARD", "armed": True,
         "vehicle_failsafe": {"warnings": offboard_loss_warnings({"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 7},
                                                                 max_speed_xy_m_s=12.0)}}
    text = _fmt_vehicle(v)
    assert "UNSAFE VEHICLE FAILSAFE while no agent runs: COM_OBL_RC_ACT = 7 (Disarm" in text
    assert "UNSAFE" not in _fmt_vehicle({**v, "vehicle_failsafe": {"warnings": []}})

"""swarm_ctl.control.yaw: the integrated heading sent with control.yaw_setpoint 'angle'."""

from __future__ import annotations

import math

import pytest

from swarm_ctl.control.yaw import yaw_setpoint_sent, yaw_setpoint_step

B = math.radians(10.0)


def test_starts_at_the_measured_heading():
    assert yaw_setpoint_step(None, 1.0, 0.5, 0.1, B) == pytest.approx(1.0)
    assert yaw_setpoint_step(None, 4.0, 0.0, 0.1, B) == pytest.approx(4.0 - 2 * math.pi)


def test_integrates_the_commanded_rate_not_the_measured_heading():
    """The setpoint advances by ψ̇Δt whatever the vehicle did (PX4's loop then removes the lag)."""
    sp = None
    for _ in range(10):
        sp = yaw_setpoint_step(sp, 0.0 if sp is None else sp - 0.05, 0.3, 0.1, B)  # vehicle 0.05 rad behind
    assert sp == pytest.approx(0.27)  # 9 steps of 0.03 after the start at 0.0


def test_clamped_to_the_lead_bound_and_wrapped():
    sp = yaw_setpoint_step(3.1, 3.1, 10.0, 0.1, B)  # asks 1 rad ahead: held at +b, across ±π
    assert sp == pytest.approx(3.1 + B - 2 * math.pi)
    assert yaw_setpoint_step(0.0, 0.5, 0.0, 0.1, B) == pytest.approx(0.5 - B)  # vehicle turned away: follows
    assert yaw_setpoint_step(0.1, 0.0, 5.0, -1.0, B) == pytest.approx(0.1)  # a negative Δt integrates nothing


def test_sent_angle_leads_by_half_a_step():
    assert yaw_setpoint_sent(1.0, 0.4, 0.1) == pytest.approx(1.02)
    assert yaw_setpoint_sent(math.pi - 0.01, 1.0, 0.1) == pytest.approx(-math.pi + 0.04)


def test_integrated_yaw_carries_the_setpoint_and_re_anchors_after_a_pause():
    """IntegratedYaw: the first setpoint and one after a pause (> REANCHOR_AFTER_S) or a reset start at
    the measured heading; in between the setpoint integrates the rate, sent half a step ahead."""
    from swarm_ctl.control.yaw import REANCHOR_AFTER_S, IntegratedYaw

    y = IntegratedYaw(B)
    assert y.step(0.0, 1.0, 0.2, 0.1) == pytest.approx(1.0 + 0.01)
    assert y.step(0.1, 0.9, 0.2, 0.1) == pytest.approx(1.02 + 0.01)  # integrates, not the measured 0.9
    assert y.step(0.1 + REANCHOR_AFTER_S + 0.01, 0.5, 0.2, 0.1) == pytest.approx(0.5 + 0.01)
    y.reset()
    assert y.step(1.3, -0.3, 0.0, 0.1) == pytest.approx(-0.3)

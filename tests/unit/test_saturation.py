"""Saturation: direction kept, limits never exceeded, NaN rejected, acceleration and gimbal range."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_ctl.config import LimitsConfig
from swarm_ctl.control.saturation import (
    clip_rate,
    limit_acceleration,
    limit_gimbal_pitch_rate,
    saturate_command,
    saturate_velocity,
    smoothed_velocity,
)
from swarm_ctl.errors import GeometryError

LIM = LimitsConfig()  # 12 m/s horizontal, 3 up, 1.5 down, 5 m/s², 60°/s yaw, 90°/s gimbal
big = st.floats(-1e4, 1e4, allow_nan=False)
vel = st.tuples(big, big, big).map(np.array)


@settings(max_examples=200, deadline=None)
@given(v=vel)
def test_velocity_saturation_keeps_direction_and_limits(v):
    out = saturate_velocity(v, LIM.max_speed_xy_m_s, LIM.max_speed_up_m_s, LIM.max_speed_down_m_s)
    n_in, n_out = math.hypot(v[0], v[1]), math.hypot(out[0], out[1])
    assert n_out <= LIM.max_speed_xy_m_s * (1 + 1e-12)
    assert -LIM.max_speed_up_m_s <= out[2] <= LIM.max_speed_down_m_s
    if n_in > 1e-9:
        # same horizontal direction: parallel and not reversed
        assert abs(v[0] * out[1] - v[1] * out[0]) <= 1e-9 * n_in * max(n_out, 1.0)
        assert v[0] * out[0] + v[1] * out[1] >= 0
    if n_in <= LIM.max_speed_xy_m_s:
        assert np.allclose(out[:2], v[:2])
    assert np.sign(out[2]) == np.sign(v[2]) or out[2] == 0


def test_vertical_limits_are_asymmetric():
    assert saturate_velocity([0, 0, 10.0], 12, 3, 1.5)[2] == 1.5  # down (positive) limited to 1.5
    assert saturate_velocity([0, 0, -10.0], 12, 3, 1.5)[2] == -3.0  # up limited to 3
    out = saturate_velocity(np.array([[30.0, 40.0, 0.0], [1.0, 1.0, 0.5]]), 12, 3, 1.5)  # batch
    assert np.allclose(out, [[7.2, 9.6, 0.0], [1.0, 1.0, 0.5]])


@settings(max_examples=100, deadline=None)
@given(v=vel, v0=vel, a=st.floats(0.1, 20.0), dt=st.floats(0.01, 1.0))
def test_acceleration_limiter(v, v0, a, dt):
    out = limit_acceleration(v, v0, a, dt)
    dv = out[:2] - v0[:2]
    assert math.hypot(*dv) <= a * dt * (1 + 1e-9) + 1e-9
    assert out[2] == v[2]
    # the step is towards the request
    want = v[:2] - v0[:2]
    assert dv @ want >= -1e-9


def test_saturate_command_applies_everything():
    v, yaw, pitch, gyaw = saturate_command([20.0, 0.0, 5.0], 5.0, -5.0, 0.3, LIM,
                                           gimbal_pitch_rad=math.radians(-89.0), dt_s=0.1,
                                           prev_vel_ned_m_s=[10.0, 0.0, 0.0])
    assert np.allclose(v, [10.5, 0.0, 1.5])  # 12 m/s capped, then +0.5 m/s per step from 10
    assert yaw == pytest.approx(LIM.max_yaw_rate_rad_s)
    assert pitch == pytest.approx(math.radians(-1.0) / 0.1)  # stops at the -90° end stop
    assert gyaw == pytest.approx(0.3)


def test_gimbal_pitch_rate_range():
    lo, hi = math.radians(-90), math.radians(30)
    up = limit_gimbal_pitch_rate(math.radians(29.0), 1.0, lo, hi, 0.1)
    assert up == pytest.approx(math.radians(1.0) / 0.1)
    assert limit_gimbal_pitch_rate(math.radians(-100.0), -1.0, lo, hi, 0.1) == 0.0  # may only come back
    assert limit_gimbal_pitch_rate(math.radians(-100.0), 0.5, lo, hi, 0.1) == 0.5
    with pytest.raises(GeometryError):
        limit_gimbal_pitch_rate(0.0, 0.0, hi, lo, 0.1)


@settings(max_examples=100, deadline=None)
@given(r=st.floats(-1e6, 1e6), m=st.floats(0.0, 10.0))
def test_rate_clip_keeps_sign_and_limit(r, m):
    out = clip_rate(r, m)
    assert abs(out) <= m and (out == 0 or np.sign(out) == np.sign(r))


@pytest.mark.parametrize("call", [
    lambda: saturate_velocity([np.nan, 0, 0], 12, 3, 1.5),
    lambda: saturate_velocity([1.0, 0.0], 12, 3, 1.5),
    lambda: saturate_velocity([1.0, 0, 0], -1.0, 3, 1.5),
    lambda: clip_rate(float("nan"), 1.0),
    lambda: limit_acceleration([0, 0, 0], [0, np.inf, 0], 5.0, 0.1),
    lambda: limit_acceleration([0, 0, 0], [0, 0, 0], 5.0, 0.0),
    lambda: saturate_command([0, 0, 0], float("nan"), 0.0, 0.0, LIM),
    lambda: saturate_command([[0, 0, 0]], 0.0, 0.0, 0.0, LIM),
])
def test_nan_and_bad_shapes_are_rejected(call):
    with pytest.raises(GeometryError):
        call()


def test_lag_compensation_speeds_up_a_first_order_velocity_loop():
    from swarm_ctl.control.saturation import lag_compensated_velocity

    # v̇ = (v_sp − v)/τ with τ = 0.5 s, step to 4 m/s: with k_v = 1 the lag halves (τ/(1 + k_v))
    def settle(k: float) -> float:
        v, dt = np.zeros(3), 0.01
        for step in range(1000):
            sp = lag_compensated_velocity([4.0, 0.0, 0.0], v, k, 12.0) if k else np.array([4.0, 0.0, 0.0])
            v = v + (sp - v) * dt / 0.5
            if v[0] >= 4.0 * (1 - math.exp(-1)):
                return step * dt
        return math.inf

    assert settle(0.0) == pytest.approx(0.5, abs=0.02)
    assert settle(1.0) == pytest.approx(0.25, abs=0.02)
    # caught up: the setpoint is the command; the horizontal limit keeps the direction; z untouched
    assert np.allclose(lag_compensated_velocity([3.0, 4.0, -1.0], [3.0, 4.0, 0.0], 1.0, 12.0), [3, 4, -1])
    assert np.allclose(lag_compensated_velocity([9.0, 0.0, 1.0], [0.0, 0.0, 0.0], 1.0, 12.0), [12, 0, 1])
    with pytest.raises(GeometryError):
        lag_compensated_velocity([np.nan, 0, 0], [0, 0, 0], 1.0, 12.0)


def test_smoothed_velocity_low_passes_only_the_horizontal_setpoint():
    v = smoothed_velocity([4.0, -2.0, 1.0], [0.0, 0.0, -1.0], 0.1, 0.4)
    assert v == pytest.approx([0.8, -0.4, 1.0])  # Δt/(τ+Δt) = 0.2 of the step; v_D unchanged
    prev = np.zeros(3)
    for _ in range(60):  # a constant command is reached (no steady-state error)
        prev = smoothed_velocity([3.0, 1.0, 0.0], prev, 0.1, 0.4)
    assert prev == pytest.approx([3.0, 1.0, 0.0], abs=1e-5)

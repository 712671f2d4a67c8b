"""sim_bridge.world.dynamics.Fleet: skipping the step of a fleet at rest changes nothing (bit for bit)."""

from __future__ import annotations

import numpy as np
import pytest

from sim_bridge.world.dynamics import Fleet


def _fleet() -> Fleet:
    p = np.zeros((4, 3))
    p[:, 1] = [0.0, 10.0, 20.0, 30.0]
    f = Fleet(p, np.array([0.1, -2.0, 3.0, 1.0]), gimbal_pitch_rad=-0.5)
    f.motors_on[:] = False
    return f


def _state(f: Fleet) -> bytes:
    return b"".join(a.tobytes() for a in vars(f).values() if isinstance(a, np.ndarray))


def test_resting_fleet_skips_steps_with_identical_results():
    skipping, reference = _fleet(), _fleet()
    calls = []
    inner = skipping._step
    skipping._step = lambda dt: (calls.append(dt), inner(dt))

    def both(k: int, change=None) -> None:
        for _ in range(k):
            if change is not None:
                change(skipping)
                change(reference)
                change = None
            skipping.step(0.02)
            reference._step(0.02)  # always computed
            assert _state(skipping) == _state(reference)

    both(50)  # at rest: a few real steps, then skipped
    assert len(calls) < 10
    assert skipping.version == len(calls)  # the state caches' key moves only with a step that ran
    n = len(calls)
    both(30, lambda f: f.gimbal_sp_pitch_rad.__setitem__(2, -1.2))  # the gimbal moves while disarmed
    assert len(calls) > n + 15
    assert abs(skipping.gimbal_pitch_rad[2] + 1.2) < 1e-9
    n = len(calls)
    both(40, lambda f: f.motors_on.__setitem__(1, True) or f.sp_vel_ned_m_s.__setitem__(1, [0.0, 0.0, -1.0]))
    assert len(calls) == n + 40  # motors on: every step computed
    assert skipping.version == len(calls)
    assert skipping.pos_ned_m[1, 2] < -0.1  # and it climbs


def test_yaw_angle_setpoint_takes_the_rate_as_feed_forward():
    """PX4 semantics (mc_att_control): ψ̇ = K wrap(ψ_sp − ψ) + ψ̇_sp; with the angle on target the
    vehicle turns at the feed-forward rate; a rate alone is flown as it is."""
    f = Fleet(np.array([[0.0, 0.0, -10.0], [0.0, 10.0, -10.0]]), np.zeros(2))
    f.motors_on[:] = True
    f.sp_pos_ned_m[:] = np.nan
    f.sp_vel_ned_m_s[:] = 0.0
    f.sp_yaw_rad[:] = [0.0, np.nan]
    f.sp_yaw_rate_rad_s[:] = 0.2
    f.step(0.01)
    assert f.yaw_rate_rad_s == pytest.approx([0.2, 0.2])
    f.sp_yaw_rad[0] = f.yaw_rad[0] + 0.1
    f.step(0.01)
    assert f.yaw_rate_rad_s[0] == pytest.approx(0.2 + f.response.kp_yaw_1_s * 0.1, rel=0.05)

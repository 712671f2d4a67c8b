"""sim_bridge.world.dynamics.Fleet: the step of a fleet at rest skipped bit for bit; PX4's yaw loop
and the tilt's heading change."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.world.dynamics import Fleet, ResponseModel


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


def test_yaw_flies_px4s_slow_yaw_rate_loop():
    """PX4 semantics (mc_att_control) on SIH's slow yaw-rate loop (fitted to PX4 SITL, docs/SIM.md): a
    commanded rate arrives after the loop's latency and lagged; with the angle given, the rate is its
    feed-forward and the vehicle turns at it on the angle; a rate alone is flown short (PX4 holds the
    heading it last estimated as its yaw setpoint), and the angle lost is not recovered."""
    r = ResponseModel()
    f = Fleet(np.array([[0.0, 0.0, -10.0], [0.0, 10.0, -10.0]]), np.zeros(2))
    f.motors_on[:] = True
    f.sp_pos_ned_m[:] = np.nan
    f.sp_vel_ned_m_s[:] = 0.0
    f.sp_yaw_rate_rad_s[:] = 0.2
    t = 0.0
    for _ in range(400):
        f.sp_yaw_rad[:] = [0.2 * t, np.nan]
        f.step(0.01)
        t += 0.01
        if abs(t - 0.1) < 1e-9:
            assert np.all(np.abs(f.yaw_rate_rad_s) < 1e-9)  # nothing yet: the latency
    assert f.yaw_rate_rad_s[0] == pytest.approx(0.2, rel=0.02)
    assert abs(f.yaw_rad[0] - 0.2 * t) < 0.02                         # on the angle
    short = 0.2 / (1.0 + r.kp_yaw_1_s * r.yaw_heading_lag_s)
    assert f.yaw_rate_rad_s[1] == pytest.approx(short, rel=0.02)
    assert 0.2 * t - f.yaw_rad[1] > 0.1                             # behind, for good


def test_a_rolled_vehicle_that_pitches_turns_its_heading():
    """PX4 tilts along the shortest arc (roll and pitch first): flying sideways at SIH's drag tilt, a
    change of the forward speed turns the heading (ψ̇ = q sin φ / cos θ), and the rate loop takes it
    back only slowly; a vehicle flying along its heading keeps it."""
    def heading_swing(yaw_rad: float) -> float:
        f = Fleet(np.array([[0.0, 0.0, -50.0]]), np.full(1, yaw_rad))
        f.motors_on[:] = True
        f.on_ground[:] = False
        f.sp_shaped_xy[:] = False
        f.sp_pos_ned_m[:] = np.nan
        f.sp_yaw_rad[:] = np.nan
        f.sp_yaw_rate_rad_s[:] = 0.0
        f.sp_vel_ned_m_s[0] = (6.0, 0.0, 0.0)  # north at 6 m/s: ≈ 30° of tilt
        for _ in range(800):
            f.step(0.01)
        psi0, swing = float(f.yaw_rad[0]), 0.0
        f.sp_vel_ned_m_s[0] = (6.0, 3.0, 0.0)  # and sideways
        for _ in range(200):
            f.step(0.01)
            swing = max(swing, abs(math.remainder(float(f.yaw_rad[0]) - psi0, 2 * math.pi)))
        return swing

    assert heading_swing(math.pi / 2) > 0.03   # facing east, rolled by the northward drag tilt
    assert heading_swing(0.0) < 0.2 * heading_swing(math.pi / 2)


def test_a_setpoint_slewed_at_5_m_s2_arrives_late_twice():
    """PX4 puts no acceleration cap on an offboard velocity setpoint (its tilt limit only: measured 6-8
    m/s², docs/PX4.md) and its velocity loop lags the setpoint: a setpoint that itself ramps at 5 m/s²
    (the agent's rate limiter at MPC_ACC_HOR_MAX) is late by the ramp *and* the lag. Slewed at 20 m/s² (a
    mission's limits.setpoint_accel_xy_m_s2) the vehicle reaches a new 6 m/s sooner and covers more
    ground in the first 2 s, accelerating beyond 5 m/s² and within its 45° tilt (g·tan 45°)."""
    from swarm_ctl.config import LimitsConfig
    from swarm_ctl.control.saturation import saturate_command

    def fly(slew_m_s2: float) -> tuple[float, float, float]:
        lim = LimitsConfig(setpoint_accel_xy_m_s2=slew_m_s2)
        f = Fleet(np.array([[0.0, 0.0, -50.0]]), np.zeros(1))
        f.motors_on[:] = True
        f.sp_shaped_xy[:] = False  # OFFBOARD
        f.sp_pos_ned_m[:] = np.nan
        cmd, peak, t_4 = np.zeros(3), 0.0, np.inf
        for k in range(20):                            # 2 s at the control rate (10 Hz), physics at 100 Hz
            cmd = saturate_command([6.0, 0.0, 0.0], 0.0, 0.0, 0.0, lim, dt_s=0.1, prev_vel_ned_m_s=cmd)[0]
            f.sp_vel_ned_m_s[0] = cmd
            for j in range(10):
                v0 = f.vel_ned_m_s[0, 0]
                f.step(0.01)
                peak = max(peak, (f.vel_ned_m_s[0, 0] - v0) / 0.01)
                if f.vel_ned_m_s[0, 0] >= 4.0:
                    t_4 = min(t_4, 0.1 * k + 0.01 * (j + 1))
        return t_4, float(f.pos_ned_m[0, 0]), peak

    t_5, dist_5, peak_5 = fly(5.0)
    t_20, dist_20, peak_20 = fly(20.0)
    assert 5.0 < peak_20 <= 9.81 and peak_5 < peak_20
    assert t_20 < t_5 - 0.3 and dist_20 > dist_5 + 1.0          # it flies the new speed sooner


def test_hold_shapes_its_velocity_setpoint_at_mpc_acc_hor_max():
    """PX4's auto modes and HOLD fly a trajectory limited at MPC_ACC_HOR_MAX; OFFBOARD's setpoint is
    flown as it comes: from 8 m/s east, a position hold at the current point brakes at ≤ 5 m/s² when
    shaped, and harder (drag and up to 45° of tilt) when not."""
    def brake(shaped: bool) -> float:
        f = Fleet(np.array([[0.0, 0.0, -50.0]]), np.zeros(1))
        f.motors_on[:] = True
        f.on_ground[:] = False
        f.sp_pos_ned_m[:] = np.nan
        f.sp_shaped_xy[:] = False
        f.sp_vel_ned_m_s[0] = (0.0, 8.0, 0.0)
        for _ in range(1500):
            f.step(0.01)
        f.sp_shaped_xy[:] = shaped
        f.sp_vel_ned_m_s[0] = 0.0
        f.sp_pos_ned_m[0] = f.pos_ned_m[0]
        peak = 0.0
        for _ in range(300):
            v0 = f.vel_ned_m_s[0, 1]
            f.step(0.01)
            peak = max(peak, (v0 - f.vel_ned_m_s[0, 1]) / 0.01)
        return peak

    shaped, free = brake(True), brake(False)
    assert shaped <= 5.0 * 1.05 + 1.0 * 1.0 and free > shaped + 2.0


def test_level_top_speed_is_the_tilt_limit_against_the_drag():
    """SIH's quadx (drag 1.0 /s, MPC_TILTMAX_AIR 45°) tops out at g·tan 45° / d = 9.8 m/s level (PX4
    SITL, an east 12 m/s setpoint held 15 s: 9.96 m/s; docs/PX4.md "Top speed")."""
    assert 9.5 < _cruise(v_sp=(0.0, 12.0, 0.0), seconds=15.0)[-1] < 9.81


def _cruise(acc_ne=None, seconds: float = 3.0, v_sp=(0.0, 8.0, 0.0)) -> list[float]:
    """East speed of one airborne vehicle flying ``v_sp`` (with ``acc_ne`` fed forward) at 1 s steps."""
    f = Fleet(np.array([[0.0, 0.0, -50.0]]), 0.0)
    f.on_ground[:] = False
    f.motors_on[:] = True
    f.sp_pos_ned_m[:] = np.nan
    f.sp_shaped_xy[:] = False  # OFFBOARD
    f.sp_vel_ned_m_s[0] = v_sp
    if acc_ne is not None:
        f.sp_acc_ned_m_s2[0, :2] = acc_ne
    out = []
    for k in range(int(seconds * 100)):
        f.step(0.01)
        if (k + 1) % 100 == 0:
            out.append(float(f.vel_ned_m_s[0, 1]))
    return out


def test_a_zero_or_absent_acceleration_feed_forward_changes_nothing():
    assert _cruise((0.0, 0.0)) == _cruise(None) == _cruise((np.nan, np.nan))


def test_the_drag_fed_forward_removes_the_slow_tail():
    """PX4 SITL (px4_cruise_ff_steps.json): with a_ff = 1.0 /s · v_sp an 8 m/s step is at 7.63 m/s
    after 2 s and 7.89 after 3 s (the model 7.71 / 7.87); without, 5.96 / 6.26 (5.96 / 6.23), and 7.50 only
    after 12 s."""
    d = 1.0  # the model's drag_1_s (SIH_KDV / SIH_MASS)
    without, fed = _cruise(None), _cruise((0.0, d * 8.0))
    assert without[1] < 6.2 and without[2] < 6.6
    assert fed[1] > 7.4 and 7.8 < fed[2] < 8.2
    half = _cruise((0.0, 0.5 * d * 8.0))
    assert without[2] < half[2] < fed[2]
    # a feed-forward larger than the drag overshoots (the integrator must take the excess back)
    assert _cruise((0.0, 2.0 * d * 8.0), seconds=3.0)[2] > 8.3

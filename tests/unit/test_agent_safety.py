"""Safety layer: min separation, geofence, failsafe state machine (pure)."""

import numpy as np
import pytest

from swarm_ctl.agent.safety import (
    Decision,
    FailsafeMachine,
    FenceStatus,
    Mode,
    SafetyInputs,
    geofence_velocity,
    min_separation_velocity,
    orbit_velocity,
    safe_velocity,
)
from swarm_ctl.config import FailsafeConfig, GeofenceConfig, LimitsConfig, SwarmConfig

SW = SwarmConfig(min_separation_m=15.0)
FENCE = GeofenceConfig(radius_m=100.0, min_altitude_m=5.0, max_altitude_m=60.0, margin_m=10.0,
                       return_speed_m_s=2.0)


def test_separation_removes_approach_and_pushes_apart():
    pos = np.array([0.0, 0.0, -50.0])
    nb = np.array([[5.0, 0.0, -50.0]])  # 5 m north, inside d_min
    v = min_separation_velocity([3.0, 1.0, 0.0], pos, nb, SW, 5.0)
    assert v[0] < 0  # no longer approaching; pushed south
    assert v[1] == pytest.approx(1.0)  # tangential motion kept


def test_separation_inactive_outside_dmin():
    v = min_separation_velocity([3.0, 1.0, 0.0], [0, 0, -50], [[50.0, 0, -50]], SW, 5.0)
    assert np.allclose(v, [3.0, 1.0, 0.0])


def test_geofence_margin_removes_outward_component():
    v, st = geofence_velocity([2.0, 1.0, 0.0], [95.0, 0.0, -30.0], FENCE)
    assert st is FenceStatus.MARGIN and v[0] == pytest.approx(0.0) and v[1] == pytest.approx(1.0)
    v, st = geofence_velocity([-2.0, 1.0, 0.0], [95.0, 0.0, -30.0], FENCE)  # inward is fine
    assert st is FenceStatus.INSIDE and v[0] == pytest.approx(-2.0)


def test_geofence_outside_returns_inward():
    v, st = geofence_velocity([5.0, 0.0, 0.0], [0.0, 120.0, -30.0], FENCE)
    assert st is FenceStatus.OUTSIDE and v[1] == pytest.approx(-2.0) and abs(v[0]) < 1e-9
    v, st = geofence_velocity([0.0, 0.0, -1.0], [0.0, 0.0, -70.0], FENCE)
    assert st is FenceStatus.OUTSIDE and v[2] == pytest.approx(2.0)  # down to the band
    v, st = geofence_velocity([0.0, 0.0, 1.0], [0.0, 0.0, -2.0], FENCE)
    assert v[2] == pytest.approx(-2.0)  # climb back into the band


def test_safe_velocity_saturates_and_never_nan():
    lim = LimitsConfig(max_speed_xy_m_s=4.0, max_accel_xy_m_s2=100.0)
    c = safe_velocity([30.0, 40.0, float("nan")], float("nan"), 0.0, [0, 0, -30], [], [0, 0, 0], swarm=SW,
                      fence=FENCE, limits=lim, dt_s=0.1)
    assert np.all(np.isfinite(c.vel_ned_m_s)) and np.hypot(*c.vel_ned_m_s[:2]) == pytest.approx(4.0)
    assert c.yaw_rate_rad_s == 0.0


def test_safe_velocity_acceleration_limited():
    lim = LimitsConfig(max_accel_xy_m_s2=2.0)
    c = safe_velocity([10.0, 0.0, 0.0], 0.0, 0.0, [0, 0, -30], [], [0.0, 0.0, 0.0], swarm=SW, fence=FENCE,
                      limits=lim, dt_s=0.1)
    assert c.vel_ned_m_s[0] == pytest.approx(0.2)


def test_safe_velocity_slews_at_the_setpoint_limit_not_the_vehicles():
    """The rate limiter uses limits.setpoint_slew_m_s2 (setpoint_accel_xy_m_s2), not the vehicle's
    max_accel_xy_m_s2 (which the autopilot enforces)."""
    lim = LimitsConfig(max_accel_xy_m_s2=2.0, setpoint_accel_xy_m_s2=15.0)
    c = safe_velocity([10.0, 0.0, 0.0], 0.0, 0.0, [0, 0, -30], [], [0.0, 0.0, 0.0], swarm=SW, fence=FENCE,
                      limits=lim, dt_s=0.1)
    assert c.vel_ned_m_s[0] == pytest.approx(1.5)


def test_orbit_is_tangential_on_the_circle():
    v = orbit_velocity([10.0, 0.0, -30.0], [0.0, 0.0, 0.0], 10.0, 3.0)
    assert v[0] == pytest.approx(0.0) and abs(v[1]) == pytest.approx(3.0)


def _inp(t, link=0.1, det=0.1, est=True, batt=None, lost=()):
    return SafetyInputs(t, link, det, est, batt, tuple(lost))


def test_failsafe_track_search_and_target_lost_with_one_line_per_event():
    fm = FailsafeMachine(FailsafeConfig(target_lost_s=3.0, target_lost_action="orbit"), name="v1")
    assert fm.step(_inp(0, det=None, est=False)).mode is Mode.SEARCH
    d = fm.step(_inp(1, det=0.0))
    assert d.mode is Mode.TRACK and len(d.events) == 1
    assert fm.step(_inp(2, det=1.0)).events == ()
    d = fm.step(_inp(5, det=4.0))
    assert d.mode is Mode.TARGET_LOST_ORBIT and len(d.events) == 1 and "target lost" in d.events[0]
    assert fm.step(_inp(6, det=5.0)).events == ()  # no repeated line
    assert fm.step(_inp(7, det=0.0)).mode is Mode.TRACK


def test_failsafe_hold_variant():
    fm = FailsafeMachine(FailsafeConfig(target_lost_s=1.0, target_lost_action="hold"))
    fm.step(_inp(0))
    assert fm.step(_inp(3, det=2.0)).mode is Mode.TARGET_LOST_HOLD


def test_failsafe_link_lost_then_back_then_abort():
    fm = FailsafeMachine(FailsafeConfig(link_lost_s=1.0, link_lost_abort_s=5.0), end_action="land")
    fm.step(_inp(0))
    d = fm.step(_inp(2, link=1.5))
    assert d.mode is Mode.LINK_LOST and len(d.events) == 1
    d = fm.step(_inp(3, link=0.1))
    assert d.mode is Mode.TRACK and any("link back" in e for e in d.events)
    fm.step(_inp(10, link=2.0))
    d = fm.step(_inp(20, link=12.0))
    assert d.mode is Mode.END and d.end_action == "land" and d.reason == "link lost"


def test_failsafe_low_battery_is_latched_rtl():
    fm = FailsafeMachine(FailsafeConfig(low_battery_pct=25, low_battery_action="rtl"))
    d = fm.step(_inp(0, batt=20.0))
    assert d == Decision(Mode.END, "rtl", "low battery", d.events) and len(d.events) == 1
    d2 = fm.step(_inp(1, batt=90.0))
    assert d2.mode is Mode.END and d2.end_action == "rtl" and d2.events == ()


def test_failsafe_neighbour_lost_logged_and_hold_when_configured():
    fm = FailsafeMachine(FailsafeConfig(neighbour_lost_action="hold", target_lost_s=2.0))
    fm.step(_inp(0))
    d = fm.step(_inp(1, lost=[3]))
    assert d.mode is Mode.NEIGHBOUR_HOLD and any("neighbour 3 lost" in e for e in d.events)
    assert fm.step(_inp(4)).mode is Mode.TRACK
    fm2 = FailsafeMachine(FailsafeConfig(neighbour_lost_action="continue"))
    fm2.step(_inp(0))
    assert fm2.step(_inp(1, lost=[2])).mode is Mode.TRACK


def test_stop_latches_end_action():
    fm = FailsafeMachine(FailsafeConfig(), end_action="hold")
    d = fm.stop()
    assert d.mode is Mode.END and d.end_action == "hold"
    assert fm.step(_inp(1)).mode is Mode.END


def test_separation_guard_brakes_early_when_closing_fast():
    pos = np.array([0.0, 0.0, -50.0])
    nb = np.array([[12.0, 0.0, -50.0]])  # 12 m ahead, outside d_min = 8 m
    sw = SwarmConfig(min_separation_m=8.0, spacing_m=40.0)
    # closing at 4 m/s: braking distance 4²/3 + 4·0.5 ≈ 7.3 m -> guard active at 12 m
    v = min_separation_velocity([4.0, 0.0, 0.0], pos, nb, sw, 5.0, own_vel_ned_m_s=[4.0, 0.0, 0.0],
                                neighbours_vel_ned_m_s=[[0.0, 0.0, 0.0]])
    assert v[0] < 0.0
    # slow: no action at 12 m
    v = min_separation_velocity([0.5, 0.0, 0.0], pos, nb, sw, 5.0, own_vel_ned_m_s=[0.5, 0.0, 0.0],
                                neighbours_vel_ned_m_s=[[0.0, 0.0, 0.0]])
    assert v[0] == pytest.approx(0.5)


def test_failsafe_target_lost_for_too_long_ends_with_the_end_action():
    fm = FailsafeMachine(FailsafeConfig(target_lost_s=2.0, target_lost_end_s=10.0), end_action="land",
                         name="v1")
    fm.step(_inp(0, det=0.0))
    assert fm.step(_inp(5, det=5.0)).mode is Mode.TARGET_LOST_ORBIT
    d = fm.step(_inp(11, det=10.5))
    assert d.mode is Mode.END and d.end_action == "land" and d.reason == "target lost"
    assert any("target lost for 10 s > 10 s -> land" in e for e in d.events)
    assert fm.step(_inp(12, det=0.0)).mode is Mode.END  # latched
    never = FailsafeMachine(FailsafeConfig(target_lost_s=2.0, target_lost_end_s=None))
    assert never.step(_inp(1000, det=999.0)).mode is Mode.TARGET_LOST_ORBIT


@pytest.mark.parametrize("bad, field", [({"target_coast_s": 5.0, "target_lost_s": 3.0}, "failsafe"),
                                        ({"target_lost_end_s": 2.0, "target_lost_s": 3.0}, "failsafe"),
                                        ({"target_coast_s": 0.0}, "failsafe.target_coast_s")])
def test_target_loss_config_errors_name_the_field(bad, field):
    from swarm_ctl.config import CoreConfig, validate
    from swarm_ctl.errors import ConfigError

    class _M(CoreConfig):
        failsafe: FailsafeConfig = FailsafeConfig()

    with pytest.raises(ConfigError) as info:
        validate(_M, {"failsafe": bad})
    assert info.value.field == field


def test_hover_without_a_camera_pose_still_keeps_separation_and_the_fence():
    """The command while the camera pose is unknown: zero velocity through the safety layer."""
    from swarm_ctl.agent.control_step import ControlStep
    from swarm_ctl.config import MissionConfig

    cfg = MissionConfig.model_validate({"vehicles": [{"url": "udpin://127.0.0.1:1", "system_id": 1}],
                                        "swarm": {"min_separation_m": 15.0}})
    step = ControlStep(cfg, cfg.core(), 0.1)
    v = step.hover(np.array([0.0, 0.0, -50.0]), np.zeros(3), np.array([[0.0, 5.0, -50.0]]), np.zeros((1, 3)))
    assert v.vel_ned_m_s[1] < -0.1 and v.separation_active  # pushed away from the neighbour 5 m east
    v = ControlStep(cfg, cfg.core(), 0.1).hover(np.array([0.0, 0.0, -50.0]), np.zeros(3), np.zeros((0, 3)),
                                                np.zeros((0, 3)))
    assert np.allclose(v.vel_ned_m_s, 0.0)

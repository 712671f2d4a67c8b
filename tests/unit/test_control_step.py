"""The agent's control step: velocity-error feedback against a lagging velocity loop (issue 10)."""

from __future__ import annotations

import numpy as np

from swarm_ctl.agent.control_step import ControlStep, StepInputs
from swarm_ctl.agent.safety import Mode
from swarm_ctl.config import MissionConfig, sitl_vehicles


def _step(k_v: float, vel_meas, prev_cmd=None, *, target_vel=(5.0, 0.0, 0.0), fixed: bool = False,
          **control):
    """One TRACK step 86.6 m south of a target moving at ``target_vel`` (north by default), 50 m up,
    looking at it (centred); ``control`` overrides more of the mission's control section."""
    cfg = MissionConfig(vehicles=sitl_vehicles(1, host="127.0.0.1"),
                        camera={"mount": "fixed"} if fixed else {},
                        control={"velocity_error_gain": k_v, **control})
    core = cfg.core()
    cs = ControlStep(cfg, core, core.control.dt_s)
    if prev_cmd is not None:
        cs.prev_cmd = cs.prev_law = np.asarray(prev_cmd, float)  # the sent one and the law's (no trim)
    x = StepInputs(0.0, np.array([-86.6, 0.0, -50.0]), np.asarray(vel_meas, float), 0.0, np.radians(-30.0),
                   np.array([320.5, 240.5]), np.zeros(3), np.asarray(target_vel, float), np.zeros((0, 3)),
                   np.zeros((0, 3)), fixed_camera=fixed)
    return cs.compute(Mode.TRACK, x)


def test_velocity_error_feedback_boosts_a_lagging_vehicle_and_vanishes_when_caught_up():
    caught_up = _step(0.0, [5.0, 0.0, 0.0], prev_cmd=[5.0, 0.0, 0.0]).vel_ned_m_s
    assert np.allclose(caught_up[:2], [5.0, 0.0], atol=0.2)  # feed-forward = the target's velocity
    same = _step(1.0, caught_up, prev_cmd=caught_up).vel_ned_m_s
    assert np.allclose(same, caught_up, atol=0.05)  # nothing to compensate
    lagging = _step(1.0, [3.0, 0.0, 0.0], prev_cmd=caught_up).vel_ned_m_s
    plain = _step(0.0, [3.0, 0.0, 0.0], prev_cmd=caught_up).vel_ned_m_s
    # v + k_v (v − v_meas) = 7 m/s wanted; the acceleration limit (5 m/s² × 0.1 s) passes +0.5 per step
    assert lagging[0] > plain[0] + 0.45
    assert np.hypot(*lagging[:2]) <= 12.0 + 1e-9


def test_search_sweeps_the_camera_yaw_only_once_the_vehicle_flies_its_own_setpoints():
    """No estimate yet: the search yaws at SEARCH_YAW_RATE_RAD_S, but not during the take-off climb
    (``search_yaw`` off): there the launch heading is kept for the target to come into view."""
    from swarm_ctl.agent.control_step import SEARCH_YAW_RATE_RAD_S

    cfg = MissionConfig(vehicles=sitl_vehicles(1, host="127.0.0.1"))
    core = cfg.core()
    rates = {}
    for sweep in (True, False):
        cs = ControlStep(cfg, core, core.control.dt_s)
        x = StepInputs(0.0, np.array([0.0, 0.0, -3.0]), np.zeros(3), 0.0, np.radians(-35.0), None, None,
                       None, np.zeros((0, 3)), np.zeros((0, 3)), search_yaw=sweep)
        rates[sweep] = cs.compute(Mode.SEARCH, x).yaw_rate_rad_s
    assert rates[True] == SEARCH_YAW_RATE_RAD_S
    assert rates[False] == 0.0



def test_measured_rate_compensation_turns_the_camera_with_the_line_of_sight_the_vehicle_really_flies():
    """Target 86.6 m north moving east at 5 m/s, the vehicle lagging at 3 m/s east (its setpoint 5):
    the line of sight turns east at (5 − 3)/86.6 rad/s. With ``rate_compensation: measured`` the yaw
    rate carries that rotation; with ``command`` it assumes the vehicle flies its 5 m/s (none)."""

    def yaw_rate(mode: str, vel_meas) -> float:
        return _step(0.0, vel_meas, prev_cmd=[0.0, 5.0, 0.0], target_vel=(0.0, 5.0, 0.0), fixed=True,
                     rate_compensation=mode).yaw_rate_rad_s

    lag = yaw_rate("measured", [0.0, 3.0, 0.0]) - yaw_rate("command", [0.0, 3.0, 0.0])
    assert abs(lag - 2.0 / 86.6) < 0.2 * 2.0 / 86.6
    # a vehicle that flies its setpoint: the two agree
    assert abs(yaw_rate("measured", [0.0, 5.0, 0.0]) - yaw_rate("command", [0.0, 5.0, 0.0])) < 1e-3


def test_a_non_finite_measured_velocity_falls_back_to_the_command():
    """An autopilot's invalid velocity (NaN in LOCAL_POSITION_NED) neither raises nor reaches the
    setpoint: the step is the one without the measured velocity."""
    no_trim = {"velocity_trim_gain_1_s": 0.0}  # the trim acts on a finite measured velocity only
    for k_v in (0.0, 1.0):
        nan = _step(k_v, [np.nan, 0.0, 0.0], prev_cmd=[5.0, 0.0, 0.0], **no_trim)
        plain = _step(0.0, [5.0, 0.0, 0.0], prev_cmd=[5.0, 0.0, 0.0], **no_trim)
        assert np.all(np.isfinite(nan.vel_ned_m_s)) and np.isfinite(nan.yaw_rate_rad_s)
        assert np.allclose(nan.vel_ned_m_s, plain.vel_ned_m_s, atol=1e-9)


def test_geofence_is_about_home_not_the_local_origin():
    """PX4's local origin (EKF origin) need not be home: the fence cylinder is centred on home."""
    from swarm_ctl.agent.control_step import ControlStep, StepInputs
    from swarm_ctl.agent.safety import Mode
    from swarm_ctl.config import MissionConfig

    cfg = MissionConfig.model_validate({"vehicles": [{"url": "udpin://127.0.0.1:1", "system_id": 1}],
                                        "geofence": {"radius_m": 500.0}})
    home = np.array([800.0, 0.0, 0.0])  # home 800 m north of the origin
    x = StepInputs(0.0, np.array([0.0, 0.0, -50.0]), np.zeros(3), 0.0, -0.5, None, None, None,
                   np.zeros((0, 3)), np.zeros((0, 3)))
    v = ControlStep(cfg, cfg.core(), 0.1, home_ned_m=home).compute(Mode.TARGET_LOST_HOLD, x).vel_ned_m_s
    assert v[0] > 0.4  # 800 m from home, outside the 500 m fence: back towards home (north)
    v0 = ControlStep(cfg, cfg.core(), 0.1).compute(Mode.TARGET_LOST_HOLD, x).vel_ned_m_s
    assert abs(v0[0]) < 1e-6  # the same position with home at the origin: inside, nothing to do

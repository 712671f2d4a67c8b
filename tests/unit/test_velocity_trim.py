"""The velocity trim (swarm_ctl.control.velocity_trim): against the slow tail of PX4's velocity loop."""

from __future__ import annotations

import numpy as np
import pytest

from sim_bridge.world.dynamics import Fleet
from swarm_ctl.agent.control_step import ControlStep, StepInputs
from swarm_ctl.agent.safety import Mode
from swarm_ctl.config import MissionConfig, sitl_vehicles
from swarm_ctl.control.velocity_trim import VelocityTrim, trimmed_velocity, velocity_trim_update
from swarm_ctl.errors import GeometryError
from tests.support import load_tool

KW = {"gain_1_s": 1.0, "leak_s": 3.0, "max_m_s": 1.5, "filter_s": 0.0, "dt_s": 0.1}
Z = np.zeros(2)


def test_the_trim_integrates_the_shortfall_leaks_and_is_bounded():
    b, _ = velocity_trim_update(Z, Z, [5.0, 0.0, 0.0], [4.0, 0.0, 0.0], **KW)
    assert np.allclose(b, [0.1, 0.0])                      # Δt k_b (v_want − v_meas)
    b2, _ = velocity_trim_update(b, Z, [5.0, 0.0, 0.0], [5.0, 0.0, 0.0], **KW)
    assert np.allclose(b2, b * (1.0 - 0.1 / 3.0))          # caught up: it only leaks
    far, d_f = Z, Z
    for _ in range(200):
        far, d_f = velocity_trim_update(far, d_f, [0.0, 10.0, 0.0], [0.0, 0.0, 0.0], **KW)
    assert np.isclose(np.linalg.norm(far), 1.5) and far[1] > 0  # at b_max, along the shortfall
    # an invalid measured velocity (NaN) counts as no shortfall: the trim leaks only
    nan, _ = velocity_trim_update(b, Z, [5.0, 0.0, 0.0], [np.nan, 0.0, 0.0], **KW)
    assert np.allclose(nan, b2)


def test_the_shortfalls_filter_passes_a_steady_shortfall_and_stops_an_oscillating_one():
    """τ_f = 1.5 s: a steady 1 m/s shortfall reaches the trim (the filter settles on it); a 0.5 Hz
    one of the same size (the setpoint's tilt-oscillation band) is cut to a fraction."""
    kw = {**KW, "max_m_s": 5.0}
    t = np.arange(0.0, 30.0, 0.1)
    out = {}
    for name, d in (("steady", np.ones_like(t)), ("wobble", np.sin(2 * np.pi * 0.5 * t))):
        for f in (0.0, 1.5):
            b, d_f, hist = Z, Z, []
            for dk in d:
                b, d_f = velocity_trim_update(b, d_f, [dk, 0.0, 0.0], np.zeros(3), **{**kw, "filter_s": f})
                hist.append(b[0])
            out[name, f] = np.array(hist)[-100:]
    assert abs(out["steady", 1.5].mean() - out["steady", 0.0].mean()) < 0.05   # k_b τ_b = 3 m/s either way
    assert np.ptp(out["wobble", 1.5]) < 0.3 * np.ptp(out["wobble", 0.0])


def test_bad_trim_input_is_a_clear_error():
    with pytest.raises(GeometryError, match="leak"):
        velocity_trim_update(Z, Z, np.zeros(3), np.zeros(3), **{**KW, "leak_s": 0.0})
    with pytest.raises(GeometryError, match="must be finite"):
        velocity_trim_update([np.inf, 0.0], Z, np.zeros(3), np.zeros(3), **KW)
    with pytest.raises(GeometryError, match="shape"):
        velocity_trim_update(Z, Z, np.zeros(4), np.zeros(3), **KW)


def test_the_trimmed_setpoint_keeps_the_speed_limit_and_the_vertical():
    v = trimmed_velocity([11.0, 0.0, -1.0], [1.5, 0.0], 12.0)
    assert np.allclose(v, [12.0, 0.0, -1.0])
    v = trimmed_velocity([3.0, 4.0, 0.5], [0.0, 1.0], 12.0)
    assert np.allclose(v, [3.0, 5.0, 0.5])


def _fly(trim: VelocityTrim | None, want_m_s: float = 8.0, seconds: float = 15.0) -> np.ndarray:
    """The emulator's PX4-calibrated vehicle model (sim_bridge Fleet) asked for ``want_m_s`` north
    at 10 Hz, through the trim if given: its speed (T,) at every control step."""
    f = Fleet(np.array([[0.0, 0.0, -50.0]]), np.zeros(1))
    f.on_ground[:] = False
    f.motors_on[:] = True
    f.sp_pos_ned_m[:] = np.nan
    f.sp_yaw_rad[:] = np.nan
    speeds = []
    for _ in range(int(seconds / 0.1)):
        v = np.array([want_m_s, 0.0, 0.0])
        if trim is not None:
            v = trim.apply(v, f.vel_ned_m_s[0], 0.1, 12.0)
        f.sp_vel_ned_m_s[0] = v
        for _ in range(10):
            f.step(0.01)
        speeds.append(float(f.vel_ned_m_s[0, 0]))
    return np.array(speeds)


def test_the_trim_closes_the_slow_tail_of_the_emulated_px4_velocity_loop():
    """Without the trim the model reaches ≈ 83 % of an 8 m/s setpoint in 5 s (PX4 SITL's tail,
    docs/PX4.md); with it ≥ 95 %, and the overshoot stays within a fraction of b_max."""
    plain = _fly(None)
    trimmed = _fly(VelocityTrim(1.0, 3.0, 1.5))
    at_5s = 49  # the 50th step ends at 5.0 s
    assert plain[at_5s] < 0.9 * 8.0
    assert trimmed[at_5s] > 0.95 * 8.0
    assert trimmed.max() < 8.0 + 0.5
    assert abs(trimmed[-1] - 8.0) < 0.15
    assert abs(np.mean(trimmed[:at_5s] - 8.0)) < abs(np.mean(plain[:at_5s] - 8.0))


def _track_step(cs: ControlStep, vel_meas, mode: Mode = Mode.TRACK, *, fixed: bool = False):
    x = StepInputs(0.0, np.array([-86.6, 0.0, -50.0]), np.asarray(vel_meas, float), 0.0, np.radians(-30.0),
                   np.array([320.5, 240.5]), np.zeros(3), np.array([5.0, 0.0, 0.0]), np.zeros((0, 3)),
                   np.zeros((0, 3)), fixed_camera=fixed)
    return cs.compute(mode, x)


def test_the_agents_step_adds_the_trim_while_tracking_and_drops_it_otherwise():
    cfg = MissionConfig(vehicles=sitl_vehicles(1, host="127.0.0.1"),
                        control={"velocity_trim_gain_1_s": 1.0})
    core = cfg.core()
    on, off = ControlStep(cfg, core, core.control.dt_s), ControlStep(cfg, core.model_copy(update={
        "control": core.control.model_copy(update={"velocity_trim_gain_1_s": 0.0})}), core.control.dt_s)
    for _ in range(30):  # a vehicle stuck 2 m/s short of the target's 5 m/s
        a, b = _track_step(on, [3.0, 0.0, 0.0]), _track_step(off, [3.0, 0.0, 0.0])
    assert 1.0 < a.vel_ned_m_s[0] - b.vel_ned_m_s[0] <= 1.5 + 1e-9
    assert np.allclose(on.prev_law, off.prev_law, atol=1e-6)  # the law does not see the trim
    _track_step(on, [3.0, 0.0, 0.0], Mode.TARGET_LOST_HOLD)
    assert np.allclose(on.trim.trim_xy_m_s, 0.0)


def test_on_the_course_loop_the_trim_holds_the_range_better_and_centres_as_well():
    """tools/bench_loop.py, the double back with the IMM (seed 10, 80 s), neither the trim nor the
    acceleration feed-forward → the trim (k_b = 1): the range p95 falls (3.06 → 2.34 m), the centring
    unchanged; the missions' feed-forward (drag and lead) instead holds it better (2.24 m)."""
    loop = load_tool("bench_loop")
    kw = {"duration_s": 80.0, "skip_s": 25.0}
    base = ["estimator.motion_model=imm", "control.drag_feedforward_1_s=0", "control.lead_feedforward_gain=0"]
    plain = loop.run_course("double_back", 10, base, **kw)
    trim = loop.run_course("double_back", 10, [*base, "control.velocity_trim_gain_1_s=1"], **kw)
    assert trim["range_p95_m"] < 0.85 * plain["range_p95_m"]
    assert trim["centring_p95"] < 1.1 * plain["centring_p95"]
    assert trim["in_view"] > 0.99
    ff = loop.run_course("double_back", 10, ["estimator.motion_model=imm"], **kw)  # the missions' default
    assert ff["range_p95_m"] < 0.85 * plain["range_p95_m"]
    assert ff["centring_p95"] < 1.1 * plain["centring_p95"]


def test_the_trim_acts_only_on_the_mounts_it_is_configured_for():
    """``velocity_trim_mounts: [gimbal]``: a vehicle whose camera resolved to a fixed mount flies no
    trim, one with a gimbal does."""
    cfg = MissionConfig(vehicles=sitl_vehicles(1, host="127.0.0.1"),
                        control={"velocity_trim_gain_1_s": 1.0, "velocity_trim_mounts": ["gimbal"]})
    core = cfg.core()
    trims = {}
    for fixed in (False, True):
        cs = ControlStep(cfg, core, core.control.dt_s)
        for _ in range(10):
            _track_step(cs, [3.0, 0.0, 0.0], fixed=fixed)
        trims[fixed] = float(np.linalg.norm(cs.trim.trim_xy_m_s))
    assert trims[False] > 0.5 and trims[True] == 0.0


def test_an_invalid_measured_velocity_drops_the_trim_and_the_command_stays_finite():
    cfg = MissionConfig(vehicles=sitl_vehicles(1, host="127.0.0.1"), control={"velocity_trim_gain_1_s": 1.0})
    core = cfg.core()
    cs = ControlStep(cfg, core, core.control.dt_s)
    for _ in range(10):
        _track_step(cs, [3.0, 0.0, 0.0])
    assert np.linalg.norm(cs.trim.trim_xy_m_s) > 0.5
    cmd = _track_step(cs, [np.nan, 0.0, 0.0])
    assert np.all(np.isfinite(cmd.vel_ned_m_s)) and np.allclose(cs.trim.trim_xy_m_s, 0.0)

"""The acceleration feed-forward: a_ff = d·v_xy + κ·dv_sp/dt within its bound, its low-passes, clear
errors on bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_ctl.config import CoreConfig
from swarm_ctl.control.accel_feedforward import AccelFeedforward, drag_feedforward_ne_m_s2
from swarm_ctl.errors import GeometryError
from tests.support import load_tool


def test_the_feed_forward_is_the_drag_of_the_horizontal_setpoint():
    a = drag_feedforward_ne_m_s2([3.0, -4.0, 1.5], 0.98, 9.8)
    assert a == pytest.approx([2.94, -3.92])  # the vertical part is not fed forward
    # bounded, direction kept
    a = drag_feedforward_ne_m_s2([12.0, 0.0, 0.0], 1.0, 9.8)
    assert a == pytest.approx([9.8, 0.0])
    a = drag_feedforward_ne_m_s2(np.array([[6.0, 8.0], [0.0, 0.0]]), 1.0, 5.0)
    assert a[0] == pytest.approx([3.0, 4.0]) and np.all(a[1] == 0.0)
    assert np.all(drag_feedforward_ne_m_s2([5.0, 5.0, 0.0], 0.0, 9.8) == 0.0)


@pytest.mark.parametrize("vel,d,amax", [([math.nan, 0.0, 0.0], 1.0, 9.8), ([0.0, math.inf], 1.0, 9.8),
                                        ([1.0], 1.0, 9.8), ([1.0, 0.0], -0.1, 9.8), ([1.0, 0.0], 1.0, -1.0)])
def test_bad_input_is_refused(vel, d, amax):
    with pytest.raises(GeometryError):
        drag_feedforward_ne_m_s2(vel, d, amax)


def test_off_sends_none_and_the_low_pass_follows_the_setpoint():
    assert AccelFeedforward(0.0, 9.8).acceleration([5.0, 0.0, 0.0], 0.1) is None
    ff = AccelFeedforward(1.0, 9.8, filter_s=1.0)
    assert ff.acceleration([0.0, 0.0, 0.0], 0.1) == pytest.approx([0.0, 0.0])
    a1 = ff.acceleration([4.0, 0.0, 0.0], 0.1)
    assert a1[0] == pytest.approx(4.0 * (1 - math.exp(-0.1)))
    for _ in range(100):
        a = ff.acceleration([4.0, 0.0, 0.0], 0.1)
    assert a == pytest.approx([4.0, 0.0], abs=1e-3)
    ff.reset()  # a restarted stream starts from the setpoint itself
    assert ff.acceleration([-2.0, 1.0, 0.0], 0.1) == pytest.approx([-2.0, 1.0])
    with pytest.raises(GeometryError):
        ff.acceleration([math.nan, 0.0, 0.0], 0.1)


def test_config_names_the_field_and_why():
    c = CoreConfig(control={"drag_feedforward_1_s": 0.98})
    ff = AccelFeedforward.from_config(c.control)
    assert ff.enabled and ff.max_m_s2 == 9.8 and ff.filter_s == 0.0
    with pytest.raises(ValueError, match="drag_feedforward_1_s"):
        CoreConfig(control={"drag_feedforward_1_s": -1.0})
    with pytest.raises(ValueError, match="drag_feedforward_max_m_s2"):
        CoreConfig(control={"drag_feedforward_max_m_s2": 0.0})


def test_the_mounts_it_is_sent_for():
    c = CoreConfig(control={"drag_feedforward_1_s": 0.5, "drag_feedforward_mounts": ["gimbal"]})
    assert AccelFeedforward.from_config(c.control, fixed_camera=False).enabled
    fixed = AccelFeedforward.from_config(c.control, fixed_camera=True)
    assert not fixed.enabled and fixed.fixed_camera and fixed.acceleration([3.0, 0.0, 0.0], 0.1) is None
    with pytest.raises(ValueError, match="drag_feedforward_mounts"):
        CoreConfig(control={"drag_feedforward_mounts": ["belly"]})


def test_the_lead_is_the_setpoint_rate_of_change():
    # no drag, no low-pass: a setpoint ramping at 2 m/s² east gets exactly that lead
    ff = AccelFeedforward(0.0, 9.8, lead_gain=1.0, lead_filter_s=0.0)
    assert ff.enabled
    assert ff.acceleration([0.0, 0.0, 0.0], 0.1) == pytest.approx([0.0, 0.0])  # first: no derivative yet
    for k in range(1, 5):
        a = ff.acceleration([0.0, 0.2 * k, 0.0], 0.1)
        assert a == pytest.approx([0.0, 2.0])
    ff.lead_gain = 0.5
    assert ff.acceleration([0.0, 1.0, 0.0], 0.1) == pytest.approx([0.0, 1.0])
    assert ff.acceleration([0.0, 1.0, 0.0], 0.1) == pytest.approx([0.0, 0.0])  # a steady setpoint: none


def test_the_lead_low_pass_and_the_sum_with_the_drag_within_the_bound():
    tau = 0.3
    ff = AccelFeedforward(1.0, 9.8, lead_gain=1.0, lead_filter_s=tau)
    ff.acceleration([0.0, 0.0, 0.0], 0.1)
    a = ff.acceleration([1.0, 0.0, 0.0], 0.1)  # a 1 m/s step: drag 1 + the low-passed step's slope
    alpha = 1 - math.exp(-0.1 / tau)
    assert a == pytest.approx([1.0 + alpha * 1.0 / 0.1, 0.0])
    big = ff.acceleration([12.0, 0.0, 0.0], 0.1)  # drag 12 plus a lead: capped at 9.8, along +N
    assert np.linalg.norm(big) == pytest.approx(9.8) and big[1] == pytest.approx(0.0)
    ff.reset()  # a restarted stream has no derivative across the gap
    assert ff.acceleration([0.0, -4.0, 0.0], 0.1) == pytest.approx([0.0, -4.0])


def test_the_lead_config_and_its_mounts():
    c = CoreConfig(control={"lead_feedforward_gain": 0.7, "drag_feedforward_mounts": ["gimbal"]})
    g = AccelFeedforward.from_config(c.control, fixed_camera=False)
    assert g.enabled and g.drag_1_s == 0.0 and g.lead_gain == 0.7 and g.lead_filter_s == 0.3
    assert not AccelFeedforward.from_config(c.control, fixed_camera=True).enabled
    with pytest.raises(ValueError, match="lead_feedforward_gain"):
        CoreConfig(control={"lead_feedforward_gain": -0.1})
    with pytest.raises(ValueError, match="lead_feedforward_filter_s"):
        CoreConfig(control={"lead_feedforward_filter_s": math.inf})
    with pytest.raises(GeometryError):
        AccelFeedforward(0.0, 9.8, lead_gain=math.nan)


def test_a_paused_stream_restarts_without_a_derivative_across_the_gap():
    ff = AccelFeedforward(0.0, 20.0, lead_gain=1.0, max_gap_s=0.3)
    ff.acceleration([0.0, 0.0, 0.0], 0.1)
    assert ff.acceleration([1.0, 0.0, 0.0], 0.1) == pytest.approx([10.0, 0.0])
    assert ff.acceleration([5.0, 0.0, 0.0], 2.0) == pytest.approx([0.0, 0.0])  # 2 s later: restarted
    assert ff.acceleration([5.5, 0.0, 0.0], 0.1) == pytest.approx([5.0, 0.0])
    assert ff.acceleration([6.0, 0.0, 0.0], math.inf) == pytest.approx([0.0, 0.0])  # a new stream
    assert ff.acceleration([6.0, 0.0, 0.0], -0.1) == pytest.approx([0.0, 0.0])  # time went back
    c = CoreConfig(control={"lead_feedforward_gain": 1.0})
    assert AccelFeedforward.from_config(c.control).max_gap_s == pytest.approx(0.3)


def test_on_the_course_loop_the_lead_holds_the_range_through_stop_and_go():
    """tools/bench_loop.py, stop-and-go from the course's own start with the IMM (seed 10, 90 s, judged
    after the form-up's 33 s): the lead (κ 0.35, τ_a 0.3 s; off in missions) against none — the range
    p95 falls (3.49 → 2.91 m; κ 0.7: 2.78 m), the centring unchanged."""
    loop = load_tool("bench_loop")
    kw = {"duration_s": 90.0, "skip_s": 33.0, "start": "course"}
    imm = "estimator.motion_model=imm"
    plain = loop.run_course("stop_and_go", 10, [imm, "control.lead_feedforward_gain=0"], **kw)
    lead = loop.run_course("stop_and_go", 10, [imm, "control.lead_feedforward_gain=0.35"], **kw)
    assert lead["range_p95_m"] < 0.9 * plain["range_p95_m"]
    assert lead["centring_p95"] < 1.05 * plain["centring_p95"]
    assert lead["in_view"] > 0.99


def test_the_lead_is_bounded_on_its_own_so_a_stalled_stream_leaves_little_behind():
    # a 2 m/s jump in one period asks 20 m/s² of lead: it is capped at a_lead, then the drag is added
    ff = AccelFeedforward(0.5, 9.8, lead_gain=1.0, lead_max_m_s2=3.0)
    ff.acceleration([0.0, 4.0, 0.0], 0.1)
    a = ff.acceleration([0.0, 6.0, 0.0], 0.1)
    assert a == pytest.approx([0.0, 0.5 * 6.0 + 3.0])
    a = ff.acceleration([0.0, 0.0, 0.0], 0.1)  # braking: the lead's cap holds in every direction
    assert a == pytest.approx([0.0, -3.0])
    c = CoreConfig(control={"lead_feedforward_gain": 0.7})
    assert AccelFeedforward.from_config(c.control).lead_max_m_s2 == 3.0
    with pytest.raises(ValueError, match="lead_feedforward_max_m_s2"):
        CoreConfig(control={"lead_feedforward_max_m_s2": 0.0})

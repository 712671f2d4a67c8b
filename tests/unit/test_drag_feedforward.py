"""The drag feed-forward: a_ff = d·v_xy within its bound, its low-pass, clear errors on bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_ctl.config import CoreConfig
from swarm_ctl.control.drag_feedforward import DragFeedforward, drag_feedforward_ne_m_s2
from swarm_ctl.errors import GeometryError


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
    assert DragFeedforward(0.0, 9.8).acceleration([5.0, 0.0, 0.0], 0.1) is None
    ff = DragFeedforward(1.0, 9.8, filter_s=1.0)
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
    ff = DragFeedforward.from_config(c.control)
    assert ff.enabled and ff.max_m_s2 == 9.8 and ff.filter_s == 0.0
    with pytest.raises(ValueError, match="drag_feedforward_1_s"):
        CoreConfig(control={"drag_feedforward_1_s": -1.0})
    with pytest.raises(ValueError, match="drag_feedforward_max_m_s2"):
        CoreConfig(control={"drag_feedforward_max_m_s2": 0.0})


def test_the_mounts_it_is_sent_for():
    c = CoreConfig(control={"drag_feedforward_1_s": 0.5, "drag_feedforward_mounts": ["gimbal"]})
    assert DragFeedforward.from_config(c.control, fixed_camera=False).enabled
    fixed = DragFeedforward.from_config(c.control, fixed_camera=True)
    assert not fixed.enabled and fixed.fixed_camera and fixed.acceleration([3.0, 0.0, 0.0], 0.1) is None
    with pytest.raises(ValueError, match="drag_feedforward_mounts"):
        CoreConfig(control={"drag_feedforward_mounts": ["belly"]})

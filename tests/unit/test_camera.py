"""Pinhole camera model (swarm_ctl.geometry.camera)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_ctl.config import CameraConfig
from swarm_ctl.errors import DegenerateGeometry, GeometryError
from swarm_ctl.geometry.camera import MIN_DEPTH_M, PinholeCamera

CAM = PinholeCamera()


def test_table_1_defaults_give_80_deg_hfov():
    assert (CAM.width_px, CAM.height_px, CAM.cu_px, CAM.cv_px, CAM.fx_px, CAM.fy_px) == \
        (640, 480, 320.5, 240.5, 381.36, 381.36)
    assert math.degrees(CAM.hfov_rad) == pytest.approx(80.0, abs=0.01)
    assert math.degrees(CAM.vfov_rad) == pytest.approx(2 * math.degrees(math.atan(240 / 381.36)))
    assert CameraConfig().model() == CAM


def test_point_on_optical_axis_projects_to_principal_point():
    np.testing.assert_allclose(CAM.project([0.0, 0.0, 100.0]), [320.5, 240.5])


def test_projection_formula_hand_case():
    # u = c_u + f_x X/Z, v = c_v + f_y Y/Z
    np.testing.assert_allclose(CAM.project([10.0, -5.0, 50.0]), [320.5 + 381.36 * 0.2, 240.5 - 381.36 * 0.1])


def test_edge_of_image_is_half_hfov_off_axis():
    half = CAM.hfov_rad / 2
    uv = CAM.project([math.tan(half) * 10.0, 0.0, 10.0])
    assert uv[0] == pytest.approx(320.5 + 320.0)


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-300, 300), st.floats(-300, 300), st.floats(0.5, 500.0)
)
def test_project_unproject_round_trip(x, y, z):
    p = np.array([x, y, z])
    uv = CAM.project(p)
    np.testing.assert_allclose(CAM.unproject(uv, z), p, rtol=1e-9, atol=1e-9)


def test_batch_project_unproject_and_normalised_coordinates():
    rng = np.random.default_rng(0)
    p = np.column_stack([rng.normal(0, 20, (5, 2)), rng.uniform(10, 200, 5)]).reshape(5, 3)
    uv = CAM.project(p)
    assert uv.shape == (5, 2)
    x12 = CAM.normalized(uv)
    np.testing.assert_allclose(x12, p[:, :2] / p[:, 2:3], atol=1e-12)  # the paper's x1, x2
    np.testing.assert_allclose(CAM.pixels(x12), uv, atol=1e-9)
    np.testing.assert_allclose(CAM.unproject(uv, p[:, 2]), p, atol=1e-9)


@pytest.mark.parametrize("z", [0.0, -1.0, MIN_DEPTH_M / 2])
def test_behind_camera_raises_degenerate_geometry(z):
    with pytest.raises(DegenerateGeometry) as info:
        CAM.project([1.0, 1.0, z])
    assert info.value.reason == "behind_camera"
    assert isinstance(info.value, ValueError)


def test_project_many_marks_invalid_without_raising():
    uv, valid = CAM.project_many([[0.0, 0.0, 10.0], [0.0, 0.0, -10.0], [np.nan, 0.0, 5.0]])
    assert valid.tolist() == [True, False, False]
    np.testing.assert_allclose(uv[0], [320.5, 240.5])
    assert np.all(np.isnan(uv[1:]))


def test_in_fov_and_sees():
    uv = np.array([[0.0, 0.0], [640.0, 480.0], [320.0, 240.0], [-0.1, 100.0], [100.0, 480.1], [np.nan, 1.0]])
    assert CAM.in_fov(uv).tolist() == [True, True, True, False, False, False]
    pts = np.array([[0.0, 0.0, 10.0], [100.0, 0.0, 10.0], [0.0, 0.0, -10.0]])
    assert CAM.sees(pts).tolist() == [True, False, False]


def test_unit_coordinates_round_trip():
    uv = np.array([[0.0, 0.0], [640.0, 480.0], [320.0, 120.0]])
    unit = CAM.to_unit(uv)
    np.testing.assert_allclose(unit, [[0, 0], [1, 1], [0.5, 0.25]])
    np.testing.assert_allclose(CAM.from_unit(unit), uv)


def test_box_centre():
    np.testing.assert_allclose(PinholeCamera.box_centre([100.0, 50.0], [140.0, 90.0]), [120.0, 70.0])
    centre = PinholeCamera.box_centre([300.5, 220.5], [340.5, 260.5])
    np.testing.assert_allclose(CAM.normalized(centre), [0, 0])


def test_bad_input_raises():
    with pytest.raises(GeometryError, match="fx_px"):
        PinholeCamera(fx_px=0.0)
    with pytest.raises(GeometryError, match="width_px"):
        PinholeCamera(width_px=-640)
    with pytest.raises(GeometryError, match="cu_px"):
        PinholeCamera(cu_px=float("nan"))
    with pytest.raises(GeometryError, match="p_cam_m"):
        CAM.project([1.0, 2.0])
    with pytest.raises(GeometryError, match="depth_m"):
        CAM.unproject([320.0, 240.0], -1.0)
    with pytest.raises(GeometryError, match="uv_px"):
        CAM.normalized([1.0, 2.0, 3.0])

"""Metrics on hand-checked cases (swarm_ctl.metrics)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarm_ctl.errors import GeometryError
from swarm_ctl.geometry.camera import PinholeCamera
from swarm_ctl.metrics import (
    CAMERA_VIEW_ANGLE_RAD,
    angular_spacing_evenness,
    bearings_from_target,
    converged_iteration,
    effective_view_angle_rad,
    error_area,
    image_errors,
    pairwise_distances,
    range_error,
    spacing,
    speed_matching_error,
    total_view_angle_rad,
    view_errors,
)

CAM = PinholeCamera()


def deg(x):
    return np.degrees(x)


def evenly(n: int, offset_deg: float = 0.0) -> np.ndarray:
    return np.radians(offset_deg + 360.0 * np.arange(n) / n)


# --- e_x, e_y, e_z, e_a ----------------------------------------------------------------------------
def test_image_errors_hand_cases():
    uv = np.array([[320.5, 240.5], [0.0, 0.0], [641.0, 481.0], [400.5, 200.5]])
    e_x, e_y = image_errors(uv, CAM)
    np.testing.assert_allclose(e_x, [0.0, 1.0, 1.0, 80.0 / 320.5])
    np.testing.assert_allclose(e_y, [0.0, 1.0, 1.0, 40.0 / 240.5])
    np.testing.assert_allclose(error_area(e_x, e_y), [0.0, 1.0, 1.0, (80.0 / 320.5) * (40.0 / 240.5)])


def test_range_error_is_relative_deviation_from_desired_distance():
    rel = np.array([[100.0, 0.0, 0.0], [0.0, 60.0, 80.0], [0.0, 0.0, 0.0], [0.0, 150.0, 0.0]])
    np.testing.assert_allclose(range_error(rel, 100.0), [0.0, 0.0, 1.0, 0.5])


def test_view_errors_bundle_and_shapes_over_time_and_vehicles():
    rng = np.random.default_rng(1)
    uv = rng.uniform(0, 480, size=(7, 3, 2))
    rel = rng.normal(0, 100, size=(7, 3, 3))
    ve = view_errors(uv, rel, CAM, 100.0)
    assert ve.e_x.shape == ve.e_y.shape == ve.e_z.shape == ve.e_a.shape == (7, 3)
    np.testing.assert_allclose(ve.e_a, ve.e_x * ve.e_y)


@pytest.mark.parametrize("bad", [np.array([np.nan, 1.0]), np.zeros(3)])
def test_image_errors_reject_bad_input(bad):
    with pytest.raises(GeometryError, match="uv_px"):
        image_errors(bad, CAM)


def test_range_error_rejects_non_positive_distance():
    with pytest.raises(GeometryError, match="desired_distance_m"):
        range_error(np.ones(3), 0.0)
    with pytest.raises(GeometryError, match="desired_distance_m"):
        range_error(np.ones(3), -5.0)


# --- view angles -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("bearings_deg", "expected_deg"),
    [
        ([0.0, 120.0, 240.0], 240.0),  # 3 cameras 120° apart: no overlap
        (list(360.0 * np.arange(6) / 6), 360.0),  # 6 evenly spaced: full circle
        (list(360.0 * np.arange(5) / 5), 360.0),  # 5 evenly spaced: 72° gaps < 80°
        ([0.0, 40.0], 120.0),  # two overlapping by 40°
        ([170.0, -170.0], 100.0),  # wrap-around at ±180°: 20° apart -> 80 + 20
        ([179.0, -179.0, 180.0], 82.0),
        ([10.0], 80.0),
        ([30.0, 30.0, 30.0], 80.0),  # coincident cameras count once
        ([0.0, 80.0], 160.0),  # touching sectors
        ([0.0, 90.0, 180.0, 270.0], 320.0),  # four at 90°: 4·80 (10° gaps)
    ],
)
def test_effective_view_angle_hand_cases(bearings_deg, expected_deg):
    got = effective_view_angle_rad(np.radians(bearings_deg))
    assert deg(got) == pytest.approx(expected_deg, abs=1e-9)


def test_effective_view_angle_independent_of_rotation_and_order():
    rng = np.random.default_rng(2)
    phi = rng.uniform(-np.pi, np.pi, size=(50, 4))
    base = effective_view_angle_rad(phi)
    rot = effective_view_angle_rad(phi + 1.234)
    perm = effective_view_angle_rad(phi[:, ::-1])
    np.testing.assert_allclose(rot, base, atol=1e-9)
    np.testing.assert_allclose(perm, base, atol=1e-9)
    assert np.all(base <= 2 * np.pi + 1e-12)
    assert np.all(base >= CAMERA_VIEW_ANGLE_RAD - 1e-12)
    assert np.all(base <= 4 * CAMERA_VIEW_ANGLE_RAD + 1e-12)


def test_effective_view_angle_matches_brute_force_union():
    rng = np.random.default_rng(3)
    grid = np.radians(np.arange(0.0, 360.0, 0.01))
    for _ in range(20):
        phi = rng.uniform(-np.pi, np.pi, size=rng.integers(1, 7))
        diff = np.abs((grid[:, None] - phi[None, :] + np.pi) % (2 * np.pi) - np.pi)
        covered = (diff <= CAMERA_VIEW_ANGLE_RAD / 2).any(axis=1).mean() * 360.0
        assert deg(effective_view_angle_rad(phi)) == pytest.approx(covered, abs=0.05)


def test_effective_view_angle_vectorised_with_valid_mask():
    phi = np.stack([evenly(3), evenly(3, 10.0)])  # (T=2, N=3)
    np.testing.assert_allclose(deg(effective_view_angle_rad(phi)), [240.0, 240.0])
    valid = np.array([[True, False, True], [False, False, False]])
    np.testing.assert_allclose(deg(effective_view_angle_rad(phi, valid=valid)), [160.0, 0.0])
    assert deg(effective_view_angle_rad(np.zeros((2, 0)))).tolist() == [0.0, 0.0]


def test_total_view_angle_is_n_times_80_deg():
    assert deg(total_view_angle_rad(3)) == pytest.approx(240.0)
    assert deg(total_view_angle_rad(6)) == pytest.approx(480.0)
    np.testing.assert_allclose(deg(total_view_angle_rad(np.array([1, 2]))), [80.0, 160.0])
    mask = np.array([[True, True, False], [True, True, True]])
    np.testing.assert_allclose(deg(total_view_angle_rad(mask)), [160.0, 240.0])
    assert deg(total_view_angle_rad(2, math.radians(60.0))) == pytest.approx(120.0)


def test_bearings_from_target_ned_convention():
    target = np.array([10.0, 20.0, 0.0])
    offsets = np.array([[100.0, 0.0, -50.0], [0.0, 100.0, -50.0], [-100.0, 0.0, -50.0], [0.0, -100.0, -50.0]])
    uavs = target + offsets
    np.testing.assert_allclose(deg(bearings_from_target(uavs, target)), [0.0, 90.0, 180.0, -90.0])
    # vectorised over time
    traj = np.stack([uavs, uavs + 5.0])
    tgt = np.stack([target, target + 5.0])
    assert bearings_from_target(traj, tgt).shape == (2, 4)


def test_angular_spacing_evenness():
    assert angular_spacing_evenness(evenly(3)) == pytest.approx(1.0)
    assert angular_spacing_evenness(evenly(7, 33.0)) == pytest.approx(1.0)
    assert angular_spacing_evenness(np.zeros(4)) == pytest.approx(0.0)
    assert angular_spacing_evenness(np.array([0.3])) == pytest.approx(1.0)
    # two at 0°, 90°: gaps 90°, 270° vs 180° each -> 1 − 180/360
    assert angular_spacing_evenness(np.radians([0.0, 90.0])) == pytest.approx(0.5)


# --- spacing and speed -----------------------------------------------------------------------------
def test_spacing_hand_case():
    pos = np.array([[0.0, 0.0, -50.0], [3.0, 4.0, -50.0], [6.0, 0.0, -50.0]])
    D = pairwise_distances(pos)
    assert D[0, 1] == pytest.approx(5.0) and D[1, 2] == pytest.approx(5.0) and D[0, 2] == pytest.approx(6.0)
    np.testing.assert_allclose(D, D.T)
    s = spacing(pos)
    assert float(s.min_m) == pytest.approx(5.0)
    assert float(s.mean_m) == pytest.approx(16.0 / 3.0)
    np.testing.assert_allclose(s.nearest_m, [5.0, 5.0, 5.0])
    stacked = spacing(np.stack([pos, 2 * pos]), horizontal=True)
    np.testing.assert_allclose(stacked.min_m, [5.0, 10.0])
    assert np.isinf(spacing(pos[:1]).min_m)


def test_speed_matching_error():
    v_uav = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0], [6.0, 8.0, 0.0]])
    v_q = np.array([0.0, 5.0, 0.0])
    np.testing.assert_allclose(speed_matching_error(v_uav, v_q), [0.0, 1.0, 1.0])
    # standing target: guarded by the floor, finite
    err = speed_matching_error(v_uav, np.zeros(3), min_target_speed_m_s=1.0)
    np.testing.assert_allclose(err, [5.0, 0.0, 10.0])
    assert np.all(np.isfinite(speed_matching_error(v_uav, np.zeros(3))))


# --- convergence -----------------------------------------------------------------------------------
def test_converged_iteration():
    e = np.full((100, 3), 1e-4)
    assert converged_iteration(e) == 0
    e[:40, 1] = 0.5
    assert converged_iteration(e) == 40
    e[70, 2] = 2e-3  # a late glitch resets convergence
    assert converged_iteration(e) == 71
    e[-1, 0] = 1.0
    assert converged_iteration(e) is None
    assert converged_iteration(np.array([1.0, 1e-5, 1e-5]), threshold=1e-3) == 1
    assert converged_iteration(np.zeros((0, 3))) is None
    assert converged_iteration(np.full(5, 1e-3)) is None  # strict "<"
    # NaN (target not seen) counts as not converged
    e = np.full((10, 2), 1e-5)
    e[3, 1] = np.nan
    assert converged_iteration(e) == 4
    e[-1, 0] = np.nan
    assert converged_iteration(e) is None

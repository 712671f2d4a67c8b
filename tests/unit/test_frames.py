"""Frame conventions and conversions (swarm_ctl.geometry.frames)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from swarm_ctl.errors import GeometryError
from swarm_ctl.geometry.frames import (
    R_GC,
    Home,
    LocalGeodetic,
    camera_to_ned,
    euler_zyx_from_rot,
    geodetic_to_ned,
    global_position_int_to_ned,
    look_at_yaw_pitch,
    ned_to_camera,
    ned_to_geodetic,
    ned_to_global_position_int,
    origin_from_home,
    quat_wxyz_from_rot,
    rot_from_quat_wxyz,
    rot_ned_from_body,
    rot_ned_from_camera,
    wrap_pi,
)

X, Y, Z = np.eye(3)
# PX4 SITL's default home (Zürich)
HOME_LAT, HOME_LON, HOME_ALT = 47.397742, 8.545594, 488.0
WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3


# --- rotation conventions ------------------------------------------------------------------------
def test_yaw_90_maps_body_forward_to_east():
    R = rot_ned_from_body(math.pi / 2)
    np.testing.assert_allclose(R @ X, Y, atol=1e-12)  # forward -> east
    np.testing.assert_allclose(R @ Y, -X, atol=1e-12)  # right -> south
    np.testing.assert_allclose(R @ Z, Z, atol=1e-12)  # down stays down


def test_positive_pitch_is_nose_up_and_positive_roll_is_right_wing_down():
    fwd = rot_ned_from_body(0.0, math.radians(10.0)) @ X
    assert fwd[2] < 0  # negative down = up
    right = rot_ned_from_body(0.0, 0.0, math.radians(10.0)) @ Y
    assert right[2] > 0


def test_zyx_order_and_batch_shape():
    yaw, pitch, roll = 0.3, -0.2, 0.1
    R = rot_ned_from_body(yaw, pitch, roll)

    def rz(a):
        return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])

    def ry(a):
        return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])

    def rx(a):
        return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])

    np.testing.assert_allclose(R, rz(yaw) @ ry(pitch) @ rx(roll), atol=1e-12)
    batch = rot_ned_from_body(np.array([0.0, 0.5, 1.0]), 0.1)
    assert batch.shape == (3, 3, 3)
    np.testing.assert_allclose(batch[1], rot_ned_from_body(0.5, 0.1), atol=1e-12)
    np.testing.assert_allclose(euler_zyx_from_rot(R), [yaw, pitch, roll], atol=1e-12)


def test_camera_axes_level_gimbal():
    R = rot_ned_from_camera(0.0, 0.0)
    np.testing.assert_allclose(R @ Z, X, atol=1e-12)  # optical axis north
    np.testing.assert_allclose(R @ X, Y, atol=1e-12)  # image right = east
    np.testing.assert_allclose(R @ Y, Z, atol=1e-12)  # image down = down
    np.testing.assert_allclose(R_GC @ np.array([0.0, 0.0, 1.0]), X)  # z_C = x_G


def test_camera_pitch_minus_90_looks_down():
    R = rot_ned_from_camera(0.0, -math.pi / 2)
    np.testing.assert_allclose(R @ Z, Z, atol=1e-12)  # optical axis = down
    np.testing.assert_allclose(R @ X, Y, atol=1e-12)  # image right = east
    np.testing.assert_allclose(R @ Y, -X, atol=1e-12)  # image down = south (top of image = north)
    # yawed gimbal looking down: image right follows the yaw
    R90 = rot_ned_from_camera(math.pi / 2, -math.pi / 2)
    np.testing.assert_allclose(R90 @ Z, Z, atol=1e-12)
    np.testing.assert_allclose(R90 @ X, -X, atol=1e-12)


def test_rotations_are_proper():
    rng = np.random.default_rng(0)
    angles = rng.uniform(-math.pi, math.pi, size=(20, 2))
    R = rot_ned_from_camera(angles[:, 0], angles[:, 1] / 2)
    RtR = np.einsum("nji,njk->nik", R, R)
    np.testing.assert_allclose(RtR, np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


def test_ned_camera_round_trip_and_look_at():
    rng = np.random.default_rng(1)
    cam = np.array([-80.0, 30.0, -50.0])
    target = np.array([5.0, -7.0, 0.0])
    yaw, pitch = look_at_yaw_pitch(cam, target)
    assert pitch < 0  # below the horizon
    R = rot_ned_from_camera(yaw, pitch)
    p_c = ned_to_camera(target, cam, R)
    np.testing.assert_allclose(p_c[:2], 0.0, atol=1e-9)  # on the optical axis
    assert p_c[2] == pytest.approx(np.linalg.norm(target - cam))
    pts = rng.normal(0, 50, size=(10, 3))
    np.testing.assert_allclose(camera_to_ned(ned_to_camera(pts, cam, R), cam, R), pts, atol=1e-9)


def test_wrap_pi():
    np.testing.assert_allclose(wrap_pi([0.0, math.pi, -math.pi, 3 * math.pi / 2, 7.0]),
                               [0.0, -math.pi, -math.pi, -math.pi / 2, 7.0 - 2 * math.pi])


def test_non_finite_angles_raise():
    with pytest.raises(GeometryError, match="yaw_rad"):
        rot_ned_from_body(float("nan"))
    with pytest.raises(GeometryError, match="pitch_rad"):
        rot_ned_from_camera(0.0, float("inf"))


# --- quaternions -----------------------------------------------------------------------------------
def test_quaternion_known_value_yaw_90():
    q = quat_wxyz_from_rot(rot_ned_from_body(math.pi / 2))
    np.testing.assert_allclose(q, [math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)], atol=1e-12)


def test_quaternion_round_trips():
    rng = np.random.default_rng(2)
    R = Rotation.random(50, random_state=3).as_matrix()
    q = quat_wxyz_from_rot(R)
    assert q.shape == (50, 4) and np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(rot_from_quat_wxyz(q), R, atol=1e-12)
    # q and −q are the same rotation; non-unit quaternions are normalised
    q1 = rng.normal(size=4)
    np.testing.assert_allclose(rot_from_quat_wxyz(q1), rot_from_quat_wxyz(-3.0 * q1), atol=1e-12)
    np.testing.assert_allclose(quat_wxyz_from_rot(rot_from_quat_wxyz(q[7])), q[7], atol=1e-12)


def test_quaternion_bad_input():
    with pytest.raises(GeometryError, match="zero norm"):
        rot_from_quat_wxyz([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(GeometryError, match="4 components"):
        rot_from_quat_wxyz([1.0, 0.0, 0.0])
    with pytest.raises(GeometryError, match="finite"):
        rot_from_quat_wxyz([np.nan, 0.0, 0.0, 1.0])


# --- geodetic <-> NED --------------------------------------------------------------------------------
def _radii(lat_deg):
    s2 = math.sin(math.radians(lat_deg)) ** 2
    n = WGS84_A / math.sqrt(1 - WGS84_E2 * s2)  # prime vertical
    m = WGS84_A * (1 - WGS84_E2) / (1 - WGS84_E2 * s2) ** 1.5  # meridional
    return m, n


def test_geodetic_to_ned_known_small_offsets():
    m, n = _radii(HOME_LAT)
    dlat, dlon = 1e-4, 2e-4
    ned = geodetic_to_ned(HOME_LAT + dlat, HOME_LON + dlon, HOME_ALT + 10.0, HOME_LAT, HOME_LON, HOME_ALT)
    assert ned[0] == pytest.approx(m * math.radians(dlat), abs=0.01)  # ≈ 11.12 m
    assert ned[1] == pytest.approx(n * math.cos(math.radians(HOME_LAT)) * math.radians(dlon), abs=0.01)
    assert ned[2] == pytest.approx(-10.0, abs=0.01)
    assert 11.0 < ned[0] < 11.3 and 15.0 < ned[1] < 15.2
    np.testing.assert_allclose(geodetic_to_ned(HOME_LAT, HOME_LON, HOME_ALT, HOME_LAT, HOME_LON, HOME_ALT),
                               0.0, atol=1e-9)


def test_geodetic_ned_round_trip():
    rng = np.random.default_rng(4)
    pts = rng.uniform(-2000, 2000, size=(20, 3)) * np.array([1, 1, 0.05])
    lat, lon, alt = ned_to_geodetic(pts, HOME_LAT, HOME_LON, HOME_ALT)
    back = geodetic_to_ned(lat, lon, alt, HOME_LAT, HOME_LON, HOME_ALT)
    assert back.shape == (20, 3)
    np.testing.assert_allclose(back, pts, atol=1e-6)


def test_global_position_int_integer_conversions():
    home = (473977420, 85455940, 488000)  # degE7, degE7, mm
    assert np.allclose(global_position_int_to_ned(*home, *home), 0.0, atol=1e-9)
    pos = np.array([123.456, -78.9, -50.0])
    lat_e7, lon_e7, alt_mm = ned_to_global_position_int(pos, *home)
    assert all(isinstance(v, int) for v in (lat_e7, lon_e7, alt_mm))
    # 50 m above a 488 m home; the local tangent plane rises d²/2R ≈ 1.7 mm above the ellipsoid at 146 m
    assert alt_mm == pytest.approx(538000 + 146.6**2 / (2 * 6.371e6) * 1000, abs=1)
    back = global_position_int_to_ned(lat_e7, lon_e7, alt_mm, *home)
    # 1e-7 deg ≈ 1.1 cm of latitude; mm in altitude
    np.testing.assert_allclose(back[:2], pos[:2], atol=0.012)
    assert back[2] == pytest.approx(pos[2], abs=0.002)
    # one LSB of latitude is about 1.1 cm north
    d = global_position_int_to_ned(home[0] + 1, home[1], home[2], *home)
    assert d[0] == pytest.approx(0.0111, abs=0.0003)


def test_local_geodetic_matches_pymap3d_within_bound():
    home = Home(47.397742, 8.545594, 488.0)
    geo = LocalGeodetic.about(home)
    for ned in ([100.0, 0.0, -50.0], [0.0, 500.0, -20.0], [-1000.0, 1000.0, -100.0]):
        lat, lon, alt = geo.to_geodetic(ned)
        exact = geodetic_to_ned(lat, lon, alt, home.lat_deg, home.lon_deg, home.alt_m)
        d = math.hypot(ned[0], ned[1])
        bound = d * d / 6.37e6 + 0.02  # second order in the distance from home
        assert np.linalg.norm(exact - np.array(ned)) < bound
        lat2, lon2, alt2 = ned_to_geodetic(np.array(ned), home.lat_deg, home.lon_deg, home.alt_m)
        assert np.linalg.norm(geo.to_ned(float(lat2), float(lon2), float(alt2)) - np.array(ned)) < bound


def test_origin_from_home_position_matches_pymap3d():
    """HOME_POSITION (geodetic home + its local x, y, z) -> the local origin's geodetic point."""
    import pymap3d

    home, p_home = Home(47.397742, 8.545594, 488.0), np.array([120.0, -80.0, 3.0])
    o = origin_from_home(home, p_home)
    lat, lon, alt = pymap3d.ned2geodetic(*(-p_home), home.lat_deg, home.lon_deg, home.alt_m)
    assert (o.lat_deg, o.lon_deg) == pytest.approx((lat, lon), abs=1e-7)
    assert o.alt_m == pytest.approx(alt, abs=0.01)
    # the home, expressed about that origin, is where HOME_POSITION says it is
    back = np.asarray(pymap3d.geodetic2ned(home.lat_deg, home.lon_deg, home.alt_m,
                                           o.lat_deg, o.lon_deg, o.alt_m))
    assert back == pytest.approx(p_home, abs=0.02)

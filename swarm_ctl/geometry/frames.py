"""Frames, rotations and geodetic <-> local NED conversion (exact, and the fast local tangent plane).

Frames (all right-handed):

* **N** world NED: x north, y east, z down (m), origin at the home point.
* **B** body FRD: x forward, y right, z down. ``R_NB = Rz(yaw) Ry(pitch) Rx(roll)`` (ZYX Euler,
  aerospace convention; yaw positive from north towards east, i.e. clockwise seen from above).
* **G** gimbal FRD: like B but attached to the camera mount; its attitude is given in the earth
  frame as (yaw, pitch), roll 0 (a stabilised gimbal).  MAVLink convention: pitch > 0 looks up,
  so a camera looking down has negative pitch.
* **C** camera (optical): x right, y down, z along the optical axis. ``R_GC`` is the fixed
  permutation ``x_C = y_G``, ``y_C = z_G``, ``z_C = x_G``.

Rotation matrices are named ``R_AB``: they map vectors expressed in B into A (``v_A = R_AB v_B``).
Quaternions are ``[w, x, y, z]`` (MAVLink / MAVSDK order), active, body -> world.
Every function accepts a leading batch dimension where it says so.

Geodetic <-> local NED: exact WGS-84 (pymap3d) in :func:`geodetic_to_ned` / :func:`ned_to_geodetic`
and the GLOBAL_POSITION_INT helpers; :class:`LocalGeodetic` is the fast first-order tangent plane
about a :class:`Home` that the swarm bus (:mod:`swarm_ctl.bus.codec`) encodes with, and
:func:`origin_from_home` the local frame's geodetic origin from HOME_POSITION.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymap3d
from scipy.spatial.transform import Rotation

from swarm_ctl.errors import GeometryError

# Columns are the camera axes expressed in the gimbal frame: x_C = y_G, y_C = z_G, z_C = x_G.
R_GC = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

_DEG_E7 = 1e7


def _finite(name: str, value: np.ndarray) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name} must be finite, got {value!r}")
    return arr


def rot_ned_from_body(yaw_rad, pitch_rad=0.0, roll_rad=0.0) -> np.ndarray:
    """``R_NB = Rz(yaw) · Ry(pitch) · Rx(roll)`` (ZYX Euler, radians).

    Scalars give a (3, 3) matrix; arrays of shape (N,) give (N, 3, 3).
    """
    yaw, pitch, roll = np.broadcast_arrays(
        _finite("yaw_rad", yaw_rad), _finite("pitch_rad", pitch_rad), _finite("roll_rad", roll_rad)
    )
    angles = np.stack([yaw, pitch, roll], axis=-1)
    return Rotation.from_euler("ZYX", angles.reshape(-1, 3)).as_matrix().reshape(angles.shape[:-1] + (3, 3))


def rot_ned_from_camera(yaw_rad, pitch_rad) -> np.ndarray:
    """``R_NC = R_NG(yaw, pitch) · R_GC`` for a stabilised gimbal (earth-frame yaw, pitch; roll 0).

    ``pitch_rad < 0`` tilts the optical axis below the horizon. Scalars -> (3, 3); (N,) -> (N, 3, 3).
    Scalars take a closed form (same matrix to rounding, ~30× cheaper than the scipy path):
    ``R_NC = [[−sψ, cψ sθ, cψ cθ], [cψ, sψ sθ, sψ cθ], [0, cθ, −sθ]]``.
    """
    if isinstance(yaw_rad, (float, int)) and isinstance(pitch_rad, (float, int)):
        if not (math.isfinite(yaw_rad) and math.isfinite(pitch_rad)):
            _finite("yaw_rad", yaw_rad)
            _finite("pitch_rad", pitch_rad)
        cy, sy, cp, sp = math.cos(yaw_rad), math.sin(yaw_rad), math.cos(pitch_rad), math.sin(pitch_rad)
        return np.array([[-sy, cy * sp, cy * cp], [cy, sy * sp, sy * cp], [0.0, cp, -sp]])
    return rot_ned_from_body(yaw_rad, pitch_rad) @ R_GC


def ned_to_camera(p_ned_m, cam_pos_ned_m, R_NC) -> np.ndarray:
    """``p_C = R_NCᵀ (p_N − c_N)``: a world point in the camera frame.

    Shapes: ``p_ned_m`` (..., 3), ``cam_pos_ned_m`` (..., 3), ``R_NC`` (..., 3, 3) broadcast together.
    """
    d = np.asarray(p_ned_m, float) - np.asarray(cam_pos_ned_m, float)
    return np.einsum("...ji,...j->...i", np.asarray(R_NC, float), d)


def camera_to_ned(p_cam_m, cam_pos_ned_m, R_NC) -> np.ndarray:
    """``p_N = c_N + R_NC p_C`` (inverse of :func:`ned_to_camera`)."""
    return np.asarray(cam_pos_ned_m, float) + np.einsum(
        "...ij,...j->...i", np.asarray(R_NC, float), np.asarray(p_cam_m, float)
    )


def look_at_yaw_pitch(cam_pos_ned_m, target_ned_m) -> tuple[np.ndarray, np.ndarray]:
    """Earth-frame (yaw, pitch) that points the optical axis from the camera at the target.

    ``yaw = atan2(dE, dN)``, ``pitch = atan2(−dD, ‖(dN, dE)‖)`` (negative when the target is below).
    Shapes (..., 3) -> two arrays of shape (...).
    """
    d = np.asarray(target_ned_m, float) - np.asarray(cam_pos_ned_m, float)
    yaw = np.arctan2(d[..., 1], d[..., 0])
    pitch = np.arctan2(-d[..., 2], np.hypot(d[..., 0], d[..., 1]))
    return yaw, pitch


def wrap_pi(angle_rad):
    """Wrap angles to [−π, π)."""
    return (np.asarray(angle_rad, float) + np.pi) % (2.0 * np.pi) - np.pi


def quat_wxyz_from_rot(R) -> np.ndarray:
    """Rotation matrix (..., 3, 3) -> quaternion [w, x, y, z] (..., 4), w >= 0."""
    R = np.asarray(R, float)
    q_xyzw = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()
    q = np.concatenate([q_xyzw[:, 3:], q_xyzw[:, :3]], axis=1)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(R.shape[:-2] + (4,))


def rot_from_quat_wxyz(q_wxyz) -> np.ndarray:
    """Quaternion [w, x, y, z] (..., 4) -> rotation matrix (..., 3, 3); rejects zero/non-finite ones."""
    q = _finite("q_wxyz", q_wxyz)
    if q.shape[-1] != 4:
        raise GeometryError(f"q_wxyz must have 4 components, got shape {q.shape}")
    norm = np.linalg.norm(q, axis=-1)
    if np.any(norm < 1e-9):
        raise GeometryError("q_wxyz has zero norm")
    flat = q.reshape(-1, 4)
    R = Rotation.from_quat(np.concatenate([flat[:, 1:], flat[:, :1]], axis=1)).as_matrix()
    return R.reshape(q.shape[:-1] + (3, 3))


def euler_zyx_from_rot(R) -> np.ndarray:
    """Rotation matrix (..., 3, 3) -> [yaw, pitch, roll] (..., 3) in radians (ZYX)."""
    R = np.asarray(R, float)
    e = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_euler("ZYX")
    return e.reshape(R.shape[:-2] + (3,))


def geodetic_to_ned(lat_deg, lon_deg, alt_m, home_lat_deg, home_lon_deg, home_alt_m) -> np.ndarray:
    """WGS-84 geodetic -> local NED (m) about the home point (pymap3d ``geodetic2ned``).

    ``alt_m`` and ``home_alt_m`` are ellipsoid (or both AMSL) heights; only their difference matters.
    """
    n, e, d = pymap3d.geodetic2ned(lat_deg, lon_deg, alt_m, home_lat_deg, home_lon_deg, home_alt_m)
    return np.stack(np.broadcast_arrays(n, e, d), axis=-1).astype(float)


def ned_to_geodetic(
    pos_ned_m, home_lat_deg, home_lon_deg, home_alt_m
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local NED (..., 3) about the home point -> (lat_deg, lon_deg, alt_m) (pymap3d ``ned2geodetic``)."""
    p = _finite("pos_ned_m", pos_ned_m)
    lat, lon, alt = pymap3d.ned2geodetic(
        p[..., 0], p[..., 1], p[..., 2], home_lat_deg, home_lon_deg, home_alt_m
    )
    return np.asarray(lat, float), np.asarray(lon, float), np.asarray(alt, float)


def global_position_int_to_ned(
    lat_e7: int, lon_e7: int, alt_mm: int, home_lat_e7: int, home_lon_e7: int, home_alt_mm: int
) -> np.ndarray:
    """GLOBAL_POSITION_INT fields (degE7, degE7, mm AMSL) -> NED (m) about a HOME_POSITION (same units)."""
    return geodetic_to_ned(
        lat_e7 / _DEG_E7,
        lon_e7 / _DEG_E7,
        alt_mm / 1000.0,
        home_lat_e7 / _DEG_E7,
        home_lon_e7 / _DEG_E7,
        home_alt_mm / 1000.0,
    )


def ned_to_global_position_int(
    pos_ned_m, home_lat_e7: int, home_lon_e7: int, home_alt_mm: int
) -> tuple[int, int, int]:
    """NED (m) about home -> GLOBAL_POSITION_INT (lat_e7, lon_e7, alt_mm), rounded to the wire's integers."""
    lat, lon, alt = ned_to_geodetic(
        pos_ned_m, home_lat_e7 / _DEG_E7, home_lon_e7 / _DEG_E7, home_alt_mm / 1000.0
    )
    return int(round(float(lat) * _DEG_E7)), int(round(float(lon) * _DEG_E7)), int(round(float(alt) * 1000.0))


# --------------------------------------------------------------------------------------------
# the fast local-tangent-plane conversion (the swarm bus's)
# --------------------------------------------------------------------------------------------
_WGS84_A_M = 6378137.0
_WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True, slots=True)
class Home:
    """Geodetic origin of a vehicle's local NED frame (degrees, metres AMSL)."""

    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True, slots=True)
class LocalGeodetic:
    """Local-tangent-plane conversion about a home point (fast, for the bus's 10 Hz × N traffic).

    ``φ = φ₀ + n/(M + h₀)``, ``λ = λ₀ + e/((N + h₀) cos φ₀)``, ``alt = h₀ − d`` with the WGS-84 radii
    of curvature ``M = a(1−e²)/(1−e² sin²φ₀)^{3/2}``, ``N = a/(1−e² sin²φ₀)^{1/2}``. The error is
    second order in the distance from home (≈ d²/R: 0.04 m at 500 m, 0.35 m at 1.5 km — well under
    the separation distances); exact :mod:`pymap3d` conversions (:func:`ned_to_geodetic`,
    :func:`geodetic_to_ned`) would cost ~0.5 ms per message. The swarm bus's wire integers are
    this conversion's: the exact one differs by up to ≈ 20 mm of altitude at 500 m.
    """

    lat_deg: float
    lon_deg: float
    alt_m: float
    m_per_rad_lat: float
    m_per_rad_lon: float

    @classmethod
    def about(cls, home: Home) -> LocalGeodetic:
        phi = math.radians(home.lat_deg)
        w = 1.0 - _WGS84_E2 * math.sin(phi) ** 2
        M = _WGS84_A_M * (1.0 - _WGS84_E2) / w ** 1.5
        N = _WGS84_A_M / math.sqrt(w)
        return cls(home.lat_deg, home.lon_deg, home.alt_m, M + home.alt_m,
                   (N + home.alt_m) * max(math.cos(phi), 1e-9))

    def to_geodetic(self, pos_ned_m) -> tuple[float, float, float]:
        n, e, d = (float(x) for x in pos_ned_m)
        return (self.lat_deg + math.degrees(n / self.m_per_rad_lat),
                self.lon_deg + math.degrees(e / self.m_per_rad_lon), self.alt_m - d)

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        return np.array([math.radians(lat_deg - self.lat_deg) * self.m_per_rad_lat,
                         math.radians(lon_deg - self.lon_deg) * self.m_per_rad_lon, self.alt_m - alt_m])


def origin_from_home(home: Home, home_pos_ned_m) -> Home:
    """Geodetic point of the local frame's origin (PX4: the EKF origin, GPS_GLOBAL_ORIGIN) from
    HOME_POSITION: its geodetic ``home`` and its position ``(x, y, z)`` in the local frame, which need
    not be 0 (a vehicle armed away from where its EKF started). ``origin = home ⊕ (−p_home)``."""
    return Home(*LocalGeodetic.about(home).to_geodetic(-np.asarray(home_pos_ned_m, float)))

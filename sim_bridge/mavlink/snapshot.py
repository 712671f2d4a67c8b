"""Per-physics-step copies of the fleet state the message builders read: the snapshot and geodetic cache."""

from __future__ import annotations

import numpy as np

from swarm_ctl.geometry.frames import ned_to_geodetic


class Snapshot:
    """Python-list copy of the fleet state, refreshed once per physics step.

    The high-rate builders read these lists instead of indexing numpy arrays per message
    (``pos``/``vel`` (N × 3, reported position), ``att`` (N × [roll, pitch, yaw, yaw_rate])).
    """

    def __init__(self) -> None:
        #: the physics step these copies are of
        self.step = -1
        self.pos: list[list[float]] = []
        self.vel: list[list[float]] = []
        self.att: list[list[float]] = []

    def update(self, step: int, fleet) -> None:
        if step == self.step:
            return
        self.step = step
        # numpy copies for the fleet-wide builders (FleetStreams), lists for the per-vehicle ones
        self.pos_arr = np.array(fleet.reported_pos_ned_m(), float)
        self.vel_arr = fleet.vel_ned_m_s.copy()
        self.att_arr = np.column_stack([fleet.roll_rad, fleet.pitch_rad, fleet.yaw_rad, fleet.yaw_rate_rad_s])
        self.pos = self.pos_arr.tolist()
        self.vel = self.vel_arr.tolist()
        self.att = self.att_arr.tolist()


class GeoCache:
    """lat/lon/alt of every vehicle's reported position, once per physics step.

    Exact conversion (:func:`swarm_ctl.geometry.frames.ned_to_geodetic`, WGS-84 via pymap3d) at an
    anchor every ``anchor_every`` updates, first-order in between::

        [lat, lon] = [lat, lon](p_a) + J(p_a) · (p − p_a)[n, e],   alt = alt(p_a) − (d − d_a)

    with the Jacobian ``J`` taken from the same exact conversion 1 m north/east of the anchor.
    Between anchors a vehicle moves ≤ 12 m/s · 0.2 s, so the linearisation error is far below the
    wire's resolution (1e-7 deg ≈ 1 cm, 1 mm); the exact conversion costs ~0.3 ms per call.
    """

    def __init__(
        self, home_lat_deg: float, home_lon_deg: float, home_alt_m: float, anchor_every: int = 10
    ) -> None:
        self.home = (home_lat_deg, home_lon_deg, home_alt_m)
        self.anchor_every = anchor_every
        self._tick = -1
        self._count = 0
        self._anchor: np.ndarray | None = None
        self.lat_e7: list[int] = []
        self.lon_e7: list[int] = []
        self.alt_mm: list[int] = []

    def _set_anchor(self, p: np.ndarray) -> None:
        lat, lon, alt = (np.atleast_1d(x) for x in ned_to_geodetic(p, *self.home))
        lat_n, lon_n, _ = (np.atleast_1d(x) for x in ned_to_geodetic(p + (1.0, 0.0, 0.0), *self.home))
        lat_e, lon_e, _ = (np.atleast_1d(x) for x in ned_to_geodetic(p + (0.0, 1.0, 0.0), *self.home))
        self._anchor = p.copy()
        self._geo0 = (lat, lon, alt)
        # J = ∂(lat, lon)/∂(n, e) per vehicle (deg/m)
        self._jac = (lat_n - lat, lat_e - lat, lon_n - lon, lon_e - lon)

    def update(self, tick: int, pos_ned_m: np.ndarray) -> None:
        if tick == self._tick:
            return
        self._tick = tick
        p = np.atleast_2d(np.asarray(pos_ned_m, float))
        if self._anchor is None or self._anchor.shape != p.shape or self._count % self.anchor_every == 0:
            self._set_anchor(p)
        self._count += 1
        d = p - self._anchor
        lat0, lon0, alt0 = self._geo0
        j_ln, j_le, j_on, j_oe = self._jac
        lat = lat0 + j_ln * d[:, 0] + j_le * d[:, 1]
        lon = lon0 + j_on * d[:, 0] + j_oe * d[:, 1]
        alt = alt0 - d[:, 2]
        #: (N,) int64 arrays (fleet-wide builders) and the same as lists (per-vehicle builders)
        self.lat_e7_arr = np.round(lat * 1e7).astype(np.int64)
        self.lon_e7_arr = np.round(lon * 1e7).astype(np.int64)
        self.alt_mm_arr = np.round(alt * 1e3).astype(np.int64)
        self.lat_e7 = self.lat_e7_arr.tolist()
        self.lon_e7 = self.lon_e7_arr.tolist()
        self.alt_mm = self.alt_mm_arr.tolist()

"""A car on a street route: straight legs between waypoints, every interior corner rounded by a fillet.

* geometry: straight legs between ``points_ne_m``, every interior corner rounded by a circular fillet of
  radius r tangent to both legs (tangent length ``T = r tan(θ/2)``, θ the turn angle) — :func:`route_path`;
* speed: ``v_lim(s) = min(v_leg, √(a_lat r))`` on arcs, ``v_leg`` on straights; the profile runs from
  rest to rest with ``|dv/dt| ≤ a`` (forward/backward pass on ``v² ≤ v_prev² + 2 a Δs``);
* position is the exact straight/arc geometry at the arc length ``s(t)``, ``v = ṡ · tangent(s)``.

Used as the ``route`` motion of :mod:`sim_bridge.world.target` (the course suite's street grid,
hairpins and sprints).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim_bridge.world.motion_core import motion_output, motion_times, ne_to_ned
from swarm_ctl.errors import GeometryError

__all__ = ["RouteMotion", "route_path"]


def _route_vertices(points_ne_m, closed: bool, laps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Driven polyline: vertices (M+1, 2), their index in ``points_ne_m`` (M+1,), per-lap leg index (M,)."""
    pts = np.asarray(points_ne_m, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2 or not np.all(np.isfinite(pts)):
        raise GeometryError(
            f"points_ne_m: a route needs at least 2 finite [north, east] points, got {points_ne_m!r}"
        )
    n = pts.shape[0]
    idx = np.concatenate([np.tile(np.arange(n), laps), [0]]) if closed else np.arange(n)
    verts = pts[idx]
    same = np.flatnonzero(np.linalg.norm(np.diff(verts, axis=0), axis=1) < 1e-9)
    if same.size:
        a, b = idx[same[0]], idx[same[0] + 1]
        hint = " (a closed route's closing leg is implied: do not repeat the first point)" if b == 0 else ""
        raise GeometryError(f"points_ne_m.{b} equals points_ne_m.{a}: consecutive points must differ{hint}")
    return verts, idx, (idx[:-1] if closed else np.arange(n - 1))


def route_path(points_ne_m, turn_radius_m: float, *, closed: bool = False, laps: int = 1) -> dict:
    """Straights and fillet arcs of a route, as arrays over segments (raises GeometryError naming a corner).

    Corner at vertex V between unit legs d_in, d_out: θ = ∠(d_in, d_out), σ = sign(d_in × d_out),
    ``T = r tan(θ/2)`` must be ≤ half of both adjacent legs; tangent points ``A = V − T d_in``,
    ``B = V + T d_out``; centre ``C = A + σ r rot90(d_in)``; on the arc ``φ = φ_A + σ u/r``,
    ``p = C + r [cos φ, sin φ]``, tangent ``σ [−sin φ, cos φ]`` (the plane is (north, east)).
    Keys: ``kind`` (0 straight, 1 arc), ``s0_m``, ``len_m``, ``p0`` / ``d`` (straights), ``c``, ``r_m``,
    ``phi0_rad``, ``sigma`` (arcs), ``leg_in`` / ``leg_out`` (per-lap leg indices).
    """
    r = float(turn_radius_m)
    if not (r > 0 and math.isfinite(r)):
        raise GeometryError(f"turn_radius_m must be > 0, got {turn_radius_m!r}")
    if int(laps) < 1 or (int(laps) > 1 and not closed):
        raise GeometryError(f"laps = {laps!r}: must be ≥ 1, and > 1 only for a closed route (closed: true)")
    verts, idx, legs = _route_vertices(points_ne_m, closed, int(laps))
    seg = {k: [] for k in ("kind", "len_m", "p0", "d", "c", "r_m", "phi0_rad", "sigma", "leg_in", "leg_out")}

    def add(kind, length, p0, d, c=(0.0, 0.0), phi0=0.0, sigma=0.0, leg_in=0, leg_out=0):
        if length > 1e-12:
            vals = (kind, length, p0, d, c, r if kind else 1.0, phi0, sigma, leg_in, leg_out)
            for k, v in zip(seg, vals, strict=True):
                seg[k].append(v)

    delta = np.diff(verts, axis=0)
    length = np.linalg.norm(delta, axis=1)
    unit = delta / length[:, None]
    start = verts[0]
    for j in range(1, len(verts) - 1):
        din, dout = unit[j - 1], unit[j]
        cross, dot = din[0] * dout[1] - din[1] * dout[0], float(din @ dout)
        theta = math.atan2(abs(cross), dot)
        where = f"corner {j} (points_ne_m.{idx[j]})"
        if theta > math.pi - 1e-6:
            raise GeometryError(
                f"{where} is a U-turn (≈ 180°), which no fillet can round: a U-turn needs "
                "two corners (e.g. two 90° turns at least 2·turn_radius_m apart)"
            )
        t_m = r * math.tan(theta / 2)
        half = 0.5 * min(length[j - 1], length[j])
        if t_m > half + 1e-9:
            hint = "; a U-turn needs two corners" if theta > 2.0 else ""
            raise GeometryError(
                f"{where}: a {math.degrees(theta):.1f}° turn with turn_radius_m = {r:g} needs the tangent "
                f"length T = r·tan(θ/2) = {t_m:.2f} m, more than half of an adjacent leg ({half:.2f} m): "
                f"lower turn_radius_m or move the points apart{hint}"
            )
        a_pt = verts[j] - t_m * din
        add(0, float(np.linalg.norm(a_pt - start)), start, din, leg_in=legs[j - 1], leg_out=legs[j - 1])
        sigma = 1.0 if cross > 0 else -1.0
        c = a_pt + sigma * r * np.array([-din[1], din[0]])
        add(1, r * theta, a_pt, din, c, math.atan2(*(a_pt - c)[::-1]), sigma, legs[j - 1], legs[j])
        start = verts[j] + t_m * dout
    add(0, float(np.linalg.norm(verts[-1] - start)), start, unit[-1], leg_in=legs[-1], leg_out=legs[-1])
    out = {k: np.asarray(v, dtype=float) for k, v in seg.items()}
    out["s0_m"] = np.concatenate([[0.0], np.cumsum(out["len_m"])[:-1]])
    return out


@dataclass(frozen=True)
class RouteMotion:
    """A car driving a street route, from rest at ``points_ne_m[0]`` (t = 0) to rest at its end.

    Geometry: :func:`route_path` (straights; corners rounded by fillets of ``turn_radius_m``); a closed
    route returns to its first point and is driven ``laps`` times (junction corners filleted, not the
    very start and end).  Per-lap legs: n − 1 (open) or n (closed, the last one back to the start);
    ``leg_speeds_m_s`` (one per leg) overrides ``speed_m_s``.  Speed limit on the arc-length grid
    (Δs ≤ ``DS_M``): ``v_leg`` on straights, ``min(v_in, v_out, √(a_lat r))`` on arcs; forward / backward
    passes ``v_i² = min(v_lim,i², v_{i∓1}² + 2 a Δs)`` from rest to rest (closed form with running
    minima); ``t_{i+1} = t_i + 2 Δs / (v_i + v_{i+1})``; between nodes the acceleration is constant, so
    ``s(t) = s_i + v_i τ + ½ a_i τ²`` and ``ṡ = v`` exactly.  ``p = path(s(t))``, ``v = ṡ tangent(s)``.
    """

    points_ne_m: tuple[tuple[float, float], ...]
    speed_m_s: float = 8.0
    leg_speeds_m_s: tuple[float, ...] | None = None
    turn_radius_m: float = 10.0
    max_lat_accel_m_s2: float = 3.0
    accel_m_s2: float = 2.0
    closed: bool = False
    laps: int = 1
    _path: dict = field(init=False, repr=False, compare=False)
    _table: tuple = field(init=False, repr=False, compare=False)

    #: maximum arc-length step of the speed-profile grid (m)
    DS_M = 0.2

    def __post_init__(self) -> None:
        path = route_path(self.points_ne_m, self.turn_radius_m, closed=self.closed, laps=self.laps)
        n_legs = len(self.points_ne_m) - (0 if self.closed else 1)
        legs_v = np.asarray(
            self.leg_speeds_m_s if self.leg_speeds_m_s is not None else [self.speed_m_s] * n_legs, dtype=float
        )
        if legs_v.shape != (n_legs,) or not np.all(legs_v > 0) or not np.all(np.isfinite(legs_v)):
            given = self.speed_m_s if self.leg_speeds_m_s is None else self.leg_speeds_m_s
            raise GeometryError(
                f"leg_speeds_m_s / speed_m_s: need {n_legs} speeds > 0 (one per leg), got {given!r}"
            )
        if not (self.accel_m_s2 > 0 and self.max_lat_accel_m_s2 > 0):
            raise GeometryError("accel_m_s2 and max_lat_accel_m_s2 must be > 0")
        li, lo = path["leg_in"].astype(int), path["leg_out"].astype(int)
        lim = np.minimum(legs_v[li], legs_v[lo])
        v_arc = math.sqrt(self.max_lat_accel_m_s2 * self.turn_radius_m)  # a_lat = v²/r on the fillet
        lim = np.where(path["kind"] == 1, np.minimum(lim, v_arc), lim)
        # grid: ≥ 2 steps per segment; a segment-start node takes the lower limit of its two segments
        n_seg = np.maximum(2, np.ceil(path["len_m"] / self.DS_M)).astype(int)
        grid = zip(path["s0_m"], path["len_m"], n_seg, strict=True)
        s = np.concatenate(
            [s0 + ln * np.arange(k) / k for s0, ln, k in grid] + [[path["s0_m"][-1] + path["len_m"][-1]]]
        )
        seg_of = np.repeat(np.arange(len(n_seg)), n_seg)
        w_lim = np.concatenate([lim[seg_of] ** 2, [0.0]])
        first = np.concatenate([[0], np.cumsum(n_seg)[:-1]])
        w_lim[first[1:]] = np.minimum(lim[:-1], lim[1:]) ** 2
        w_lim[0] = 0.0
        # forward  w_i = min(L_i, w_{i-1} + 2aΔs):  w − S = running min of (L − S), S = 2a s
        two_a_s = 2 * self.accel_m_s2 * s
        w = np.minimum.accumulate(w_lim - two_a_s) + two_a_s
        # backward w_i = min(w_i, w_{i+1} + 2aΔs):  w − R, R = 2a (s_end − s)
        rem = two_a_s[-1] - two_a_s
        w = np.minimum.accumulate((w - rem)[::-1])[::-1] + rem
        v = np.sqrt(np.clip(w, 0.0, None))
        v[0] = v[-1] = 0.0
        dt = 2 * np.diff(s) / (v[:-1] + v[1:])
        t = np.concatenate([[0.0], np.cumsum(dt)])
        object.__setattr__(self, "_path", path)
        object.__setattr__(self, "_table", (t, s, v, np.diff(v) / dt))

    @property
    def duration_s(self) -> float:
        """Time from the start until the car stands at the end of the route."""
        return float(self._table[0][-1])

    @property
    def length_m(self) -> float:
        return float(self._table[1][-1])

    def pose_at(self, s_m) -> tuple[np.ndarray, np.ndarray]:
        """Exact path point (K, 2) and unit tangent (K, 2) at arc lengths ``s_m`` (K,), clipped."""
        g = self._path
        s = np.clip(np.atleast_1d(np.asarray(s_m, dtype=float)), 0.0, self.length_m)
        k = np.clip(np.searchsorted(g["s0_m"], s, side="right") - 1, 0, len(g["s0_m"]) - 1)
        u = np.minimum(s - g["s0_m"][k], g["len_m"][k])[:, None]
        arc = (g["kind"][k] == 1)[:, None]
        phi = g["phi0_rad"][k] + g["sigma"][k] * u[:, 0] / g["r_m"][k]
        ring = np.stack([np.cos(phi), np.sin(phi)], axis=1)
        p = np.where(arc, g["c"][k] + g["r_m"][k][:, None] * ring, g["p0"][k] + u * g["d"][k])
        tan = np.where(arc, g["sigma"][k][:, None] * np.stack([-ring[:, 1], ring[:, 0]], axis=1), g["d"][k])
        return p, tan

    def state(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        t, scalar = motion_times(t_s)
        tn, sn, vn, an = self._table
        tt = np.clip(t, 0.0, tn[-1])
        i = np.clip(np.searchsorted(tn, tt, side="right") - 1, 0, len(an) - 1)
        tau = tt - tn[i]
        # constant acceleration between nodes: s = s_i + v_i τ + ½ a_i τ², ṡ = v_i + a_i τ
        s = np.clip(sn[i] + vn[i] * tau + 0.5 * an[i] * tau**2, sn[i], sn[i + 1])
        speed = np.clip(vn[i] + an[i] * tau, 0.0, None) * ((t > 0) & (t < tn[-1]))
        p, tan = self.pose_at(s)
        return motion_output(
            ne_to_ned(p[:, 0], p[:, 1]), ne_to_ned(speed * tan[:, 0], speed * tan[:, 1]), scalar
        )

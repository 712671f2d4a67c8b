"""The neighbour table (pure): what this agent knows of each neighbour, in *its own* NED frame.

Updates with explicit times (our clock's seconds), neighbours within range γ, stale peers dropped
after a timeout (each drop returned so the caller can log it once). What a neighbour shares
arrives decoded by :mod:`swarm_ctl.bus.codec`; the table never sees the wire. A position given
with the time it was sent (the neighbour's clock) teaches the neighbour's :class:`PeerClock`; its
ray and target estimate then carry the time they were taken, in ours (``taken_s``, ``t_s``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm_ctl.bus.peer_clock import PeerClock

#: A shared ray's origin is the sender's position from the same datagram: at most this old (s).
RAY_POSITION_MAX_AGE_S = 0.05
#: ... and it must lie ``dist`` from the ray point within this (m; the geodetic encoding's rounding).
RAY_DIST_TOLERANCE_M = 0.1


@dataclass(frozen=True, slots=True)
class TargetShare:
    """A neighbour's target estimate, already converted into *our* NED frame."""

    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    cov: np.ndarray  # (6, 6) diagonal [pos m², vel m²/s²] from FOLLOW_TARGET.position_cov / acc

    @property
    def mean(self) -> np.ndarray:
        return np.concatenate([self.pos_ned_m, self.vel_ned_m_s])
    sees_target: bool


@dataclass(frozen=True, slots=True)
class RayShare:
    """A neighbour's detection ray in *our* NED frame: from ``origin_ned_m`` (its camera) through
    ``point_ned_m``, received at ``t_s`` and taken at ``taken_s`` (our clock; the receipt when the
    neighbour's clock is not known)."""

    t_s: float
    origin_ned_m: np.ndarray
    point_ned_m: np.ndarray
    taken_s: float


@dataclass(slots=True)
class PeerState:
    """Latest known state of one neighbour, in *our* NED frame; times in our clock's seconds.

    Updated in place by :class:`PeerTable` (cheap at N² bus traffic); treat it as read-only."""

    system_id: int
    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    target: TargetShare | None = None
    status: int = 0
    status_t_s: float = 0.0
    system_status: int = 0
    ray: RayShare | None = None
    clock: PeerClock | None = None  # the neighbour's clock in ours (from its positions' send times)
    pos_taken_s: float = 0.0  # when its latest position was taken (our clock)


class PeerTable:
    """Neighbour table (pure, explicit times). One entry per system id."""

    def __init__(self, own_system_id: int, stale_after_s: float) -> None:
        self.own_system_id = own_system_id
        self.stale_after_s = stale_after_s
        self._peers: dict[int, PeerState] = {}

    def __len__(self) -> int:
        return len(self._peers)

    def get(self, system_id: int) -> PeerState | None:
        return self._peers.get(system_id)

    def all(self) -> list[PeerState]:
        return list(self._peers.values())

    def update_position(self, system_id: int, t_s: float, pos_ned_m, vel_ned_m_s,
                        sent_s: float | None = None) -> None:
        """The neighbour's position, received at ``t_s``; ``sent_s``: its send time on its own clock."""
        if system_id == self.own_system_id:
            return
        old = self._peers.get(system_id)
        pos = np.asarray(pos_ned_m, float)
        vel = np.asarray(vel_ned_m_s, float)
        if old is None:
            old = self._peers[system_id] = PeerState(system_id, t_s, pos, vel)
        else:
            old.t_s, old.pos_ned_m, old.vel_ned_m_s = t_s, pos, vel
        if sent_s is not None and math.isfinite(sent_s):
            if old.clock is None:
                old.clock = PeerClock()
            old.clock.observe(sent_s, t_s)
        old.pos_taken_s = self.taken_s(system_id, sent_s, t_s)

    def taken_s(self, system_id: int, sent_s: float | None, t_s: float) -> float:
        """A time the neighbour sent (its clock) in ours; the receipt ``t_s`` when it cannot be read."""
        p = self._peers.get(system_id)
        if sent_s is None or p is None or p.clock is None or not math.isfinite(sent_s):
            return t_s
        local = p.clock.to_local(sent_s)
        return t_s if local is None else min(local, t_s)

    def update_target(self, system_id: int, share: TargetShare) -> None:
        old = self._peers.get(system_id)
        if system_id == self.own_system_id or old is None:
            return  # a target share only counts once we know where the peer is
        old.target = share

    def update_ray(self, system_id: int, t_s: float, point_ned_m, dist_m: float) -> bool:
        """A ray from the peer's latest position through ``point_ned_m``; refused (False) when the
        peer's position is unknown or older than this datagram can be, or the ray is inconsistent
        with ``dist_m`` (a datagram split or reordered on the way)."""
        old = self._peers.get(system_id)
        if system_id == self.own_system_id or old is None or t_s - old.t_s > RAY_POSITION_MAX_AGE_S:
            return False
        point = np.asarray(point_ned_m, float)
        d = math.dist(old.pos_ned_m, point)
        if not (d > 1.0 and abs(d - dist_m) <= RAY_DIST_TOLERANCE_M + 1e-3 * dist_m):
            return False
        # the ray is sent with the position of its datagram, at most half a control period after its frame
        old.ray = RayShare(t_s, old.pos_ned_m.copy(), point, min(old.pos_taken_s, t_s))
        return True

    def rays(self, since_s: float, now_s: float, max_age_s: float) -> list[tuple[int, RayShare]]:
        """Neighbours' rays received after ``since_s`` and at most ``max_age_s`` old, newest first."""
        out = [(p.system_id, p.ray) for p in self._peers.values()
               if p.ray is not None and p.ray.t_s > since_s and now_s - p.ray.t_s <= max_age_s]
        out.sort(key=lambda x: -x[1].t_s)
        return out

    def update_status(self, system_id: int, t_s: float, status: int, system_status: int) -> None:
        old = self._peers.get(system_id)
        if system_id == self.own_system_id or old is None:
            return
        old.status, old.status_t_s, old.system_status = status, t_s, system_status

    def prune(self, now_s: float) -> list[int]:
        """Drop peers not heard for ``stale_after_s``; return their system ids (log each once)."""
        gone = [sid for sid, p in self._peers.items() if now_s - p.t_s > self.stale_after_s]
        for sid in gone:
            del self._peers[sid]
        return gone

    def neighbours(self, own_pos_ned_m, range_m: float, now_s: float | None = None) -> list[PeerState]:
        """Fresh peers within ``range_m`` (γ) of ``own_pos_ned_m``, nearest first."""
        own = [float(x) for x in own_pos_ned_m]
        out = []
        for p in self._peers.values():
            if now_s is not None and now_s - p.t_s > self.stale_after_s:
                continue
            d = math.dist(own, p.pos_ned_m)
            if d <= range_m:
                out.append((d, p))
        out.sort(key=lambda dp: dp[0])
        return [p for _, p in out]

    def target_shares(self, now_s: float, max_age_s: float) -> list[tuple[int, TargetShare]]:
        """Fresh shared target estimates (``now − t ≤ max_age_s``)."""
        return [(p.system_id, p.target) for p in self._peers.values()
                if p.target is not None and now_s - p.target.t_s <= max_age_s]

"""Swarm bus: agents share position, velocity, target estimate and status with their neighbours.

Wire format — standard MAVLink 2 messages (pymavlink codec), source system = the agent's vehicle
system id, source component = ``bus.component_id`` (191, onboard computer):

* ``GLOBAL_POSITION_INT`` (33) — the agent's own position (lat/lon degE7, alt mm AMSL) and NED
  velocity (cm/s). Geodetic because each vehicle's local NED has its own origin (its home).
* ``FOLLOW_TARGET`` (144) — the agent's target estimate: lat/lon/alt, NED velocity, and
  ``position_cov`` = variances (m²) of the north, east, down position; ``custom_state`` bit 0 = the
  agent's own camera sees the target now. ``est_capabilities`` = POS | VEL. FOLLOW_TARGET has no
  velocity covariance, so ``acc`` carries the variances of v_N, v_E, v_D (m²/s²) — ACCEL is *not*
  set in ``est_capabilities``, so a standard reader ignores the field.

  The variances are a *conservative diagonal bound* of the full 6×6 covariance P:
  ``c · diag(P)`` with ``c = λ_max(D^{-1/2} P D^{-1/2})`` (D = diag P), the smallest c with
  ``c·D ⪰ P``. A receiver fusing it by covariance intersection therefore never becomes
  over-confident, although the cross-correlations are not transmitted.
* ``CAMERA_TRACKING_GEO_STATUS`` (276) — the agent's *own* detection of this tick (``bus.share_detections``),
  right after its GLOBAL_POSITION_INT in the same datagram: ``lat``/``lon``/``alt`` = a point on the
  detection's ray, ``dist`` (m) its distance from the camera, i.e. the ray runs from the position just
  sent (the camera is co-located with the vehicle) through that point. A receiver updates its own
  filter with the ray (:func:`swarm_ctl.estimation.target_ukf.ray_observation`): the cameras see the
  target from different sides, so one's poorly observed range is another's well observed bearing.
  ``h_acc``/``v_acc``/``vel_*``/``hdg`` are NaN (unknown).
* ``HEARTBEAT`` (0) at 1 Hz — MAV_TYPE_ONBOARD_CONTROLLER; ``custom_mode`` = agent phase code,
  ``system_status`` = MAV_STATE (ACTIVE tracking, CRITICAL in a failsafe).

Security (``bus.signing``): with a mission key every frame is MAVLink 2-signed (link id = the
sender's system id, timestamps from the wall clock) and :class:`BusHub` drops, before any agent
sees them, frames that are unsigned, signed with another key or altered, on the wrong link id,
outside the replay window, or not newer than the newest accepted from that sender
(:class:`swarm_ctl.wire.signing.SignatureCheck`); each rejection is counted by reason
(:meth:`BusHub.security_report`, shown by ``mission status``) and logged at most once per reason
per 10 s. Garbage is counted in both modes.

Transport: UDP multicast on the loopback interface by default (group/port configurable), or UDP
broadcast (bound to the broadcast address, not to every interface). Every agent receives its own
datagrams back; they are recognised by system id and ignored. A message carrying our system id
that we did not send means a duplicate system id on the network: it is logged loudly (once) and
counted in :attr:`SwarmBus.duplicate_sysid`.

The neighbour table (:class:`PeerTable`) is pure: updates with explicit times, neighbours within
range γ, stale peers dropped after a timeout (each drop returned so the caller can log it once).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import socket
import struct
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.config import SwarmBusConfig
from swarm_ctl.wire.ratelog import RateLimitedLog
from swarm_ctl.wire.signing import SignatureCheck, enable_signing, key_id, load_key, refresh_timestamp

log = logging.getLogger(__name__)

BUS_RCVBUF_BYTES = 1 << 20
#: A shared ray's origin is the sender's position from the same datagram: at most this old (s).
RAY_POSITION_MAX_AGE_S = 0.05
#: ... and it must lie ``dist`` from the ray point within this (m; the geodetic encoding's rounding).
RAY_DIST_TOLERANCE_M = 0.1
FOLLOW_TARGET_POS = 1
FOLLOW_TARGET_VEL = 2
CUSTOM_STATE_SEES_TARGET = 1


@dataclass(frozen=True, slots=True)
class Home:
    """Geodetic origin of a vehicle's local NED frame (degrees, metres AMSL)."""

    lat_deg: float
    lon_deg: float
    alt_m: float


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
    ``point_ned_m``, received at ``t_s`` (our clock)."""

    t_s: float
    origin_ned_m: np.ndarray
    point_ned_m: np.ndarray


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


@dataclass(frozen=True, slots=True)
class OwnState:
    """What an agent publishes about itself (own NED frame)."""

    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    yaw_rad: float = 0.0
    target_pos_ned_m: np.ndarray | None = None
    target_vel_ned_m_s: np.ndarray | None = None
    target_cov: np.ndarray | None = None  # (6, 6) full covariance of [pos, vel]
    sees_target: bool = False
    status: int = 0
    system_status: int = mavlink2.MAV_STATE_ACTIVE
    #: this tick's own detection: camera → a point on its ray (NED m), relative to ``pos_ned_m``
    ray_ned_m: np.ndarray | None = None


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

    def update_position(self, system_id: int, t_s: float, pos_ned_m, vel_ned_m_s) -> None:
        if system_id == self.own_system_id:
            return
        old = self._peers.get(system_id)
        pos = np.asarray(pos_ned_m, float)
        vel = np.asarray(vel_ned_m_s, float)
        if old is None:
            self._peers[system_id] = PeerState(system_id, t_s, pos, vel)
        else:
            old.t_s, old.pos_ned_m, old.vel_ned_m_s = t_s, pos, vel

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
        old.ray = RayShare(t_s, old.pos_ned_m.copy(), point)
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


# --------------------------------------------------------------------------------------------
# encoding (pure)
# --------------------------------------------------------------------------------------------
_WGS84_A_M = 6378137.0
_WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True, slots=True)
class LocalGeodetic:
    """Local-tangent-plane conversion about a home point (fast, for the bus's 10 Hz × N traffic).

    ``φ = φ₀ + n/(M + h₀)``, ``λ = λ₀ + e/((N + h₀) cos φ₀)``, ``alt = h₀ − d`` with the WGS-84 radii
    of curvature ``M = a(1−e²)/(1−e² sin²φ₀)^{3/2}``, ``N = a/(1−e² sin²φ₀)^{1/2}``. The error is
    second order in the distance from home (≈ d²/R: 0.04 m at 500 m, 0.35 m at 1.5 km — well under
    the separation distances); exact :mod:`pymap3d` conversions would cost ~0.5 ms per message.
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


def _local(home: Home) -> LocalGeodetic:
    return home if isinstance(home, LocalGeodetic) else LocalGeodetic.about(home)


def conservative_diagonal(cov) -> np.ndarray:
    """Variances ``c · diag(P)`` with ``c = λ_max(D^{-1/2} P D^{-1/2})`` so that ``diag(c·d) ⪰ P``.

    Non-finite or non-positive diagonals become a large variance (1e4) — never NaN on the wire.
    """
    P = np.asarray(cov, float)
    d = np.diag(P).copy()
    if not np.all(np.isfinite(P)) or np.any(d <= 0):
        return np.full(P.shape[0], 1e4)
    s = 1.0 / np.sqrt(d)
    corr = 0.5 * (P + P.T) * s[:, None] * s[None, :]
    c = max(1.0, float(np.linalg.eigvalsh(corr)[-1]))
    return np.minimum(c * d, 1e8)


def _finite_list(x) -> list[float]:
    """``np.nan_to_num(x).tolist()`` for a short vector (NaN → 0, ±inf → ±float max), without numpy."""
    out = []
    for c in x:
        c = float(c)
        out.append(c if c - c == 0.0 else (0.0 if c != c else math.copysign(_FLOAT_MAX, c)))
    return out


_FLOAT_MAX = float(np.finfo(float).max)


def encode_own_state(own: OwnState, home: Home | LocalGeodetic,
                     time_boot_ms: int) -> list[mavlink2.MAVLink_message]:
    """OwnState -> GLOBAL_POSITION_INT (+ FOLLOW_TARGET when there is an estimate)."""
    geo = _local(home)
    lat, lon, alt = geo.to_geodetic(own.pos_ned_m)
    v = _finite_list(own.vel_ned_m_s)
    hdg = int(round(math.degrees(float(own.yaw_rad)) % 360.0 * 100)) % 36000
    t_ms = int(time_boot_ms) & 0xFFFFFFFF
    msgs: list[mavlink2.MAVLink_message] = [mavlink2.MAVLink_global_position_int_message(
        t_ms, int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)), int(round(float(alt) * 1000)),
        int(round(-float(own.pos_ned_m[2]) * 1000)),
        *(int(round(min(max(c * 100.0, -32768.0), 32767.0))) for c in v), hdg)]
    if own.target_pos_ned_m is not None:
        tlat, tlon, talt = geo.to_geodetic(own.target_pos_ned_m)
        tv = [0.0, 0.0, 0.0] if own.target_vel_ned_m_s is None else _finite_list(own.target_vel_ned_m_s)
        var = np.full(6, 1e4) if own.target_cov is None else conservative_diagonal(own.target_cov)
        msgs.append(mavlink2.MAVLink_follow_target_message(
            t_ms, FOLLOW_TARGET_POS | FOLLOW_TARGET_VEL, int(round(float(tlat) * 1e7)),
            int(round(float(tlon) * 1e7)), float(talt), [float(x) for x in tv], [float(x) for x in var[3:]],
            [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [float(x) for x in var[:3]],
            CUSTOM_STATE_SEES_TARGET if own.sees_target else 0))
    if own.ray_ned_m is not None:
        ray = np.asarray(own.ray_ned_m, float)
        dist = float(np.linalg.norm(ray))
        if math.isfinite(dist) and dist > 1.0:
            plat, plon, palt = geo.to_geodetic(np.asarray(own.pos_ned_m, float) + ray)
            nan = math.nan
            msgs.append(mavlink2.MAVLink_camera_tracking_geo_status_message(
                mavlink2.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, int(round(float(plat) * 1e7)),
                int(round(float(plon) * 1e7)), float(palt), nan, nan, nan, nan, nan, nan, dist, nan, nan))
    return msgs


def encode_status(own: OwnState) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, int(own.status) & 0xFFFFFFFF,
        int(own.system_status), 3)


def decode_into(table: PeerTable, msg: mavlink2.MAVLink_message, home: Home | LocalGeodetic,
                now_s: float) -> bool:
    """Apply one bus message to ``table`` (positions converted into our NED about ``home``)."""
    sid = msg.get_srcSystem()
    mid = msg.get_msgId()
    if mid == mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
        pos = _local(home).to_ned(msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0)
        table.update_position(sid, now_s, pos, np.array([msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0]))
        return True
    if mid == mavlink2.MAVLINK_MSG_ID_FOLLOW_TARGET:
        if not msg.est_capabilities & FOLLOW_TARGET_POS:
            return False
        vel_l = list(msg.vel) if msg.est_capabilities & FOLLOW_TARGET_VEL else [0.0, 0.0, 0.0]
        if not (math.isfinite(msg.alt) and all(math.isfinite(v) for v in vel_l)):
            return False
        pos = _local(home).to_ned(msg.lat / 1e7, msg.lon / 1e7, msg.alt)
        vel = np.array(vel_l, float)
        # variances: NaN → large, clipped to [1e-6, 1e8] (never NaN into the filter)
        var = [min(max(v, 1e-6), 1e8) if math.isfinite(v) else (1e8 if v > 0 else 1e4)
               for v in (*msg.position_cov, *msg.acc)]
        cov = np.diag(var)
        table.update_target(sid, TargetShare(now_s, pos, vel, cov, bool(msg.custom_state & 1)))
        return True
    if mid == mavlink2.MAVLINK_MSG_ID_CAMERA_TRACKING_GEO_STATUS:
        if msg.tracking_status != mavlink2.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE or not (
                math.isfinite(msg.alt) and math.isfinite(msg.dist) and 1.0 < msg.dist < 1e4):
            return False
        point = _local(home).to_ned(msg.lat / 1e7, msg.lon / 1e7, msg.alt)
        return table.update_ray(sid, now_s, point, float(msg.dist))
    if mid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT and msg.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER:
        table.update_status(sid, now_s, msg.custom_mode, msg.system_status)
        return True
    return False


# --------------------------------------------------------------------------------------------
# the bus (I/O)
# --------------------------------------------------------------------------------------------
def _open_socket(cfg: SwarmBusConfig) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    # room for ≈ 1000 datagrams: a stalled event loop (a loaded machine) must not drop bus traffic
    # at the 212 kB default (≈ 250 datagrams); the kernel caps it at net.core.rmem_max
    with contextlib.suppress(OSError):
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, BUS_RCVBUF_BYTES)
    if hasattr(socket, "SO_REUSEPORT"):
        with contextlib.suppress(OSError):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    if cfg.mode == "multicast":
        s.bind((cfg.group, cfg.port))
        mreq = struct.pack("4s4s", socket.inet_aton(cfg.group), socket.inet_aton(cfg.interface))
        s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(cfg.interface))
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, cfg.ttl)
    else:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        s.bind((cfg.broadcast_address, cfg.port))  # broadcasts to that address only, not every interface
    s.setblocking(False)
    return s


class _BusProtocol(asyncio.DatagramProtocol):
    def __init__(self, hub: BusHub) -> None:
        self._hub = hub

    def datagram_received(self, data: bytes, addr) -> None:  # type: ignore[override]
        self._hub._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        log.debug("swarm bus socket error: %s", exc)


_UNSET = object()


class BusHub:
    """One bus socket per process: every datagram is parsed (and, with a mission key, its signatures
    checked) once and handed to each local agent's :class:`SwarmBus` (the agents of one process
    also hear each other through the multicast loop).

    ``key``: the mission key; by default loaded from ``cfg.signing`` (key file or environment
    variable; :class:`~swarm_ctl.errors.ConfigError` if it is named but unusable), None = unsigned.
    """

    def __init__(self, cfg: SwarmBusConfig, key: bytes | None | object = _UNSET) -> None:
        self.cfg = cfg
        self.dest = (cfg.group if cfg.mode == "multicast" else cfg.broadcast_address, cfg.port)
        self.buses: list[SwarmBus] = []
        self.key: bytes | None = (load_key(cfg.signing.key_file, cfg.signing.key_env)
                                  if key is _UNSET else key)  # type: ignore[assignment]
        self._check = None if self.key is None else SignatureCheck(
            self.key, window_s=cfg.signing.replay_window_s, expected_link_id=lambda sysid, _comp: sysid)
        self.accepted = 0
        self.rejected: Counter[str] = Counter()
        self.last_rejected: dict[str, object] | None = None
        self._rejectlog = RateLimitedLog(log, 10.0)
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self._transport: asyncio.DatagramTransport | None = None

    @property
    def signed(self) -> bool:
        return self.key is not None

    @property
    def bad(self) -> int:
        """Unparseable input (garbage, bad CRC, truncated frames)."""
        return self.rejected["garbage"]

    async def open(self) -> BusHub:
        if self._transport is None:
            loop = asyncio.get_running_loop()
            sock = _open_socket(self.cfg)
            self._transport, _ = await loop.create_datagram_endpoint(lambda: _BusProtocol(self), sock=sock)
            if self.signed:
                log.info("swarm bus %s %s:%d open, MAVLink 2 signed (key id %s, replay window %.1f s)",
                         self.cfg.mode, *self.dest, key_id(self.key), self.cfg.signing.replay_window_s)
            else:
                log.warning("swarm bus %s %s:%d open UNSIGNED: anyone who can send to it can steer the "
                            "swarm (set bus.signing.key_file; `swarm-ctl keygen PATH` writes a key)",
                            self.cfg.mode, *self.dest)
        return self

    def attach(self, bus: SwarmBus) -> None:
        if bus not in self.buses:
            self.buses.append(bus)

    def detach(self, bus: SwarmBus) -> None:
        if bus in self.buses:
            self.buses.remove(bus)

    def sendto(self, buf: bytes) -> None:
        if self._transport is None:
            raise OSError("swarm bus closed")
        self._transport.sendto(buf, self.dest)

    def _reject(self, reason: str, addr, msg: mavlink2.MAVLink_message | None) -> None:
        self.rejected[reason] += 1
        who = "" if msg is None else \
            f" {msg.get_type()} from system {msg.get_srcSystem()}/{msg.get_srcComponent()}"
        src = f"{addr[0]}:{addr[1]}" if addr else "?"
        self.last_rejected = {"reason": reason, "address": src,
                              "system_id": None if msg is None else msg.get_srcSystem()}
        self._rejectlog.fault(f"swarm bus: rejected ({reason})", f"{src}{who}")

    def _on_datagram(self, data: bytes, addr=None) -> None:
        garbage = False
        try:
            msgs = self._parser.parse_buffer(data) or []
            garbage = self._parser.buf_len() > 0  # a datagram carries whole frames: rest = truncated
        except Exception:  # pymavlink raises assorted errors on garbage: count, never crash
            msgs, garbage = [], True
        if garbage:
            self._parser = mavlink2.MAVLink(None)
            self._parser.robust_parsing = True
        check = self._check
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                garbage = True
                continue
            if check is not None:
                reason = check.check(m)
                if reason is not None:
                    self._reject(reason, addr, m)
                    continue
            self.accepted += 1
            for bus in self.buses:
                bus._on_message(m)
        if garbage:  # counted once per datagram
            self._reject("garbage", addr, None)

    def security_report(self) -> dict[str, object]:
        """For ``mission status``: signing on/off, frames accepted, rejections by reason."""
        return {"signed": self.signed, "key_id": key_id(self.key) if self.key is not None else None,
                "replay_window_s": self.cfg.signing.replay_window_s if self.signed else None,
                "accepted": self.accepted, "rejected": sum(self.rejected.values()),
                "rejected_by_reason": dict(sorted(self.rejected.items())),
                "last_rejected": self.last_rejected}

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None


@dataclass(slots=True)
class BusStats:
    sent: int = 0
    received: int = 0
    own_echo: int = 0
    bad: int = 0
    send_errors: int = 0
    dropped_peers: list[int] = field(default_factory=list)


class SwarmBus:
    """One agent's endpoint on the swarm bus. ``home`` must be set before messages are used."""

    def __init__(self, cfg: SwarmBusConfig, system_id: int, stale_after_s: float, clock,
                 hub: BusHub | None = None) -> None:
        self.cfg = cfg
        self.system_id = system_id
        self.clock = clock
        self.table = PeerTable(system_id, stale_after_s)
        self._home: Home | None = None
        self._geo: LocalGeodetic | None = None
        self.stats = BusStats()
        self.duplicate_sysid = 0
        self._codec = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=cfg.component_id)
        self._sent_seq: deque[int] = deque(maxlen=64)
        self._hub = hub
        self._own_hub = hub is None
        self._open = False
        self._last_status_s = -1e9

    @property
    def home(self) -> Home | None:
        return self._home

    @home.setter
    def home(self, home: Home | None) -> None:
        self._home = home
        self._geo = None if home is None else LocalGeodetic.about(home)

    async def open(self) -> SwarmBus:
        if self._hub is None:
            self._hub = BusHub(self.cfg)
        await self._hub.open()
        if self._hub.key is not None:  # link id = our system id (one signing stream per vehicle)
            enable_signing(self._codec, self._hub.key, link_id=self.system_id)
        self._hub.attach(self)
        self._open = True
        return self

    def close(self) -> None:
        if self._hub is not None and self._open:
            self._hub.detach(self)
            if self._own_hub:
                self._hub.close()
        self._open = False

    def _send(self, msg: mavlink2.MAVLink_message) -> None:
        self._send_many([msg])

    def _send_many(self, msgs: list[mavlink2.MAVLink_message]) -> None:
        if not self._open or self._hub is None:
            return
        frames = []
        if self._codec.signing.sign_outgoing:
            refresh_timestamp(self._codec)
        for msg in msgs:
            frame = msg.pack(self._codec)
            self._sent_seq.append(frame[4])  # MAVLink 2: seq is byte 4
            self._codec.seq = (self._codec.seq + 1) % 256
            frames.append(frame)
        buf = b"".join(frames)
        try:
            self._hub.sendto(buf)
            self.stats.sent += 1
        except OSError as exc:
            self.stats.send_errors += 1
            log.debug("swarm bus send failed: %s", exc)

    def publish(self, own: OwnState, time_boot_ms: int, status_period_s: float = 1.0) -> None:
        """Send our state (and the status HEARTBEAT once per ``status_period_s``) — all frames of one
        publication in one datagram (one system call)."""
        if self._geo is None:
            return
        msgs = encode_own_state(own, self._geo, time_boot_ms)
        now = self.clock.now()
        if now - self._last_status_s >= status_period_s:
            self._last_status_s = now
            msgs.append(encode_status(own))
        self._send_many(msgs)

    def _on_message(self, m: mavlink2.MAVLink_message) -> None:
        if m.get_srcSystem() == self.system_id:
            if m.get_srcComponent() == self.cfg.component_id and m.get_seq() in self._sent_seq:
                self.stats.own_echo += 1
            else:
                if self.duplicate_sysid == 0:
                    log.error("swarm bus: another agent uses system id %d — duplicate system ids "
                              "on one network; fix the mission config", self.system_id)
                self.duplicate_sysid += 1
            return
        self.stats.received += 1
        if self._geo is not None:
            decode_into(self.table, m, self._geo, self.clock.now())

    def prune(self) -> list[int]:
        gone = self.table.prune(self.clock.now())
        self.stats.dropped_peers.extend(gone)
        return gone

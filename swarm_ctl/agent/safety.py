"""Safety layer (pure): limits, minimum separation, geofence and the failsafe state machine.

Applied to every command after the core's ``compute_command`` and before it goes on the wire, in
this order (:func:`safe_velocity`):

1. **Minimum separation** — inside ``d_min`` the core's hard repulsion
   ``Σ_j s (1 − ‖r_ij‖/d_min) r_ij/‖r_ij‖`` is added and any velocity component *towards* a
   neighbour closer than ``d_min`` is removed: ``v ← v − min(0, v·n̂_ij) n̂_ij`` with
   ``n̂_ij = (r_i − r_j)/‖r_i − r_j‖``.
2. **Geofence** — a cylinder about home (radius R, altitude band [h_min, h_max]): within
   ``margin`` of a wall the outward component is removed; beyond a wall the velocity becomes
   ``return_speed`` straight back in (per axis group, horizontal and vertical).
3. **Speed / acceleration limits** — the core's direction-preserving saturation
   (:func:`swarm_ctl.control.saturation.saturate_command`).

The failsafe logic is :class:`FailsafeMachine`: inputs are ages (s) of the vehicle link, of the
last detection and of the estimate, the battery and the list of neighbours just lost; output is a
:class:`Decision` (what the control loop does) plus one log line per *event* (state change), never
one per tick.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from swarm_ctl.config import FailsafeConfig, GeofenceConfig, LimitsConfig, SwarmConfig
from swarm_ctl.control.saturation import saturate_command
from swarm_ctl.control.swarm import separation_velocity

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------------
# velocity shaping
# --------------------------------------------------------------------------------------------
#: Braking model of the separation guard: deceleration the vehicle achieves (m/s²) and the reaction
#: latency (bus + control + PX4 response, s). Conservative for PX4's MPC_ACC_HOR defaults.
SEPARATION_BRAKE_M_S2 = 1.5
SEPARATION_LATENCY_S = 0.5


def min_separation_velocity(vel_ned_m_s, pos_ned_m, neighbours_ned_m, swarm: SwarmConfig,
                            repulsion_speed_m_s: float, *, own_vel_ned_m_s=None,
                            neighbours_vel_ned_m_s=None) -> np.ndarray:
    """Minimum-separation guard: keep every neighbour outside ``d_min`` *after braking*.

    For neighbour j, ``r = p_i − p_j``, ``n̂ = r/‖r‖``, closing speed ``c = max(0, −(v_i − v_j)·n̂)``
    (measured velocities; 0 when unknown) and braking distance ``b = c²/(2 a) + c τ``. The guard is
    active when ``‖r‖ − b < d_min``; then

    * ``v ← v − min(0, (v − v_j)·n̂) n̂`` — no commanded approach relative to the neighbour, and
    * ``v ← v + s · min(1, (d_min + b − ‖r‖)/d_min) · n̂`` — a push apart growing with the
      (predicted) penetration, ``s = repulsion_speed_m_s``;

    plus the core's hard repulsion inside ``d_min``. Not acceleration-limited by the caller.
    """
    v = np.asarray(vel_ned_m_s, float).copy()
    nb = np.asarray(neighbours_ned_m, float).reshape(-1, 3)
    d_min = swarm.min_separation_m
    if nb.shape[0] == 0 or d_min <= 0:
        return v
    p = np.asarray(pos_ned_m, float)
    d = p[None, :] - nb
    n = np.linalg.norm(d, axis=1)
    v_own = np.zeros(3) if own_vel_ned_m_s is None else np.nan_to_num(np.asarray(own_vel_ned_m_s, float))
    v_nb = (np.zeros_like(nb) if neighbours_vel_ned_m_s is None
            else np.nan_to_num(np.asarray(neighbours_vel_ned_m_s, float).reshape(-1, 3)))
    units = d / np.maximum(n, 1e-6)[:, None]
    closing = np.maximum(0.0, -np.einsum("ij,ij->i", v_own[None, :] - v_nb, units))
    brake = closing ** 2 / (2.0 * SEPARATION_BRAKE_M_S2) + closing * SEPARATION_LATENCY_S
    guard = (n - brake < d_min) & (n > 1e-6)
    if not np.any(guard):
        return v
    if np.any(n < d_min):
        v = v + separation_velocity(p, nb, swarm, repulsion_speed_m_s)
    for unit, vj, depth in zip(units[guard], v_nb[guard], (d_min + brake - n)[guard], strict=True):
        # no approach relative to the neighbour: v ← v − min(0, (v − v_j)·n̂) n̂
        v = v - min(0.0, float((v - vj) @ unit)) * unit
        v = v + repulsion_speed_m_s * min(1.0, max(0.0, float(depth)) / d_min) * unit
    return v


class FenceStatus(enum.Enum):
    INSIDE = "inside"
    MARGIN = "margin"
    OUTSIDE = "outside"


def geofence_velocity(vel_ned_m_s, pos_ned_m, fence: GeofenceConfig) -> tuple[np.ndarray, FenceStatus]:
    """Shape ``vel`` for a cylinder about home; returns the new velocity and where we are."""
    v = np.asarray(vel_ned_m_s, float).copy()
    p = np.asarray(pos_ned_m, float)
    status = FenceStatus.INSIDE
    r = math.hypot(p[0], p[1])
    if r > 1e-9:
        radial = p[:2] / r
        v_out = float(v[:2] @ radial)
        if r > fence.radius_m:
            # outside: straight back in at return_speed
            v[:2] = -radial * fence.return_speed_m_s
            status = FenceStatus.OUTSIDE
        elif r > fence.radius_m - fence.margin_m and v_out > 0:
            v[:2] = v[:2] - v_out * radial
            status = FenceStatus.MARGIN
    alt = -p[2]
    if alt > fence.max_altitude_m:
        v[2] = fence.return_speed_m_s  # down is positive
        status = FenceStatus.OUTSIDE
    elif alt < fence.min_altitude_m:
        v[2] = -fence.return_speed_m_s
        status = FenceStatus.OUTSIDE
    elif alt > fence.max_altitude_m - fence.margin_m and v[2] < 0:
        v[2] = 0.0
        status = status if status is FenceStatus.OUTSIDE else FenceStatus.MARGIN
    elif alt < fence.min_altitude_m + fence.margin_m and v[2] > 0:
        v[2] = 0.0
        status = status if status is FenceStatus.OUTSIDE else FenceStatus.MARGIN
    return v, status


@dataclass(frozen=True, slots=True)
class SafeCommand:
    vel_ned_m_s: np.ndarray
    yaw_rate_rad_s: float
    gimbal_pitch_rate_rad_s: float
    fence: FenceStatus
    separation_active: bool


def _finite_copy(x) -> np.ndarray:
    """``np.nan_to_num(np.asarray(x, float))`` (a float copy, NaN → 0, ±inf → ±max) — cheap when finite."""
    a = np.array(x, dtype=float)
    return a if np.isfinite(a).all() else np.nan_to_num(a)


def safe_velocity(vel_ned_m_s, yaw_rate_rad_s: float, gimbal_pitch_rate_rad_s: float, pos_ned_m,
                  neighbours_ned_m, prev_vel_ned_m_s, *, swarm: SwarmConfig, fence: GeofenceConfig,
                  limits: LimitsConfig, dt_s: float, gimbal_pitch_rad: float | None = None,
                  enforce_fence_altitude: bool = True, own_vel_ned_m_s=None,
                  neighbours_vel_ned_m_s=None) -> SafeCommand:
    """Separation → geofence → saturation (speed, acceleration, rates). Never returns NaN."""
    v = _finite_copy(vel_ned_m_s)
    nb = np.asarray(neighbours_ned_m, float).reshape(-1, 3)
    v_sep = min_separation_velocity(v, pos_ned_m, nb, swarm, min(limits.max_speed_xy_m_s, 5.0),
                                    own_vel_ned_m_s=own_vel_ned_m_s,
                                    neighbours_vel_ned_m_s=neighbours_vel_ned_m_s)
    # np.allclose(v_sep, v) without its overhead (both finite): |a − b| ≤ 1e-8 + 1e-5·|b|
    separation = not bool(np.all(np.abs(v_sep - v) <= 1e-8 + 1e-5 * np.abs(v)))
    if enforce_fence_altitude:
        v_f, status = geofence_velocity(v_sep, pos_ned_m, fence)
    else:  # during take-off / landing only the horizontal walls apply
        v_f, status = geofence_velocity(v_sep, pos_ned_m, fence.model_copy(
            update={"min_altitude_m": 0.0, "max_altitude_m": 1e9}))
    prev = None if prev_vel_ned_m_s is None else _finite_copy(prev_vel_ned_m_s)
    yaw = 0.0 if not math.isfinite(yaw_rate_rad_s) else yaw_rate_rad_s
    pitch = 0.0 if not math.isfinite(gimbal_pitch_rate_rad_s) else gimbal_pitch_rate_rad_s
    gp = gimbal_pitch_rad if gimbal_pitch_rad is not None and math.isfinite(gimbal_pitch_rad) else None
    v_s, yaw_s, pitch_s, _ = saturate_command(v_f, yaw, pitch, 0.0, limits, gimbal_pitch_rad=gp, dt_s=dt_s,
                                              prev_vel_ned_m_s=prev)
    if separation:
        # the hard repulsion is not acceleration limited (it must win); speed limits still apply
        v_s2, _, _, _ = saturate_command(v_f, yaw, pitch, 0.0, limits)
        v_s = v_s2
    return SafeCommand(v_s, yaw_s, pitch_s, status, separation)


# --------------------------------------------------------------------------------------------
# failsafe state machine
# --------------------------------------------------------------------------------------------
class Mode(enum.Enum):
    """What the control loop does this tick."""

    TRACK = "track"            # a fresh estimate: IBVS + swarm
    SEARCH = "search"          # never had an estimate: slow yaw sweep
    TARGET_LOST_HOLD = "target_lost_hold"
    TARGET_LOST_ORBIT = "target_lost_orbit"
    NEIGHBOUR_HOLD = "neighbour_hold"
    LINK_LOST = "link_lost"    # the vehicle is not heard; PX4's own failsafe acts
    END = "end"                # terminal: leave OFFBOARD and run ``end_action``


@dataclass(frozen=True, slots=True)
class SafetyInputs:
    t_s: float
    link_age_s: float
    detection_age_s: float | None   # own or shared detection; None = never
    have_estimate: bool
    battery_pct: float | None = None
    lost_neighbours: tuple[int, ...] = ()
    neighbours: int = 0
    ground_age_s: float | None = None   # since a ground station was last heard; None = never heard


@dataclass(frozen=True, slots=True)
class Decision:
    mode: Mode
    end_action: str | None = None        # "land" | "rtl" | "hold" when mode is END
    reason: str = ""
    events: tuple[str, ...] = ()


@dataclass(slots=True)
class FailsafeMachine:
    """Pure failsafe state machine; :meth:`step` returns the decision and the event lines.

    Priority: low battery (latched, END with ``low_battery_action``) > link lost > link lost for
    ``link_lost_abort_s`` (END, ``end_action``) > ground lost for ``ground_lost_s`` once heard (END,
    ``ground_lost_action`` or ``end_action``; off by default: the mission flies on) > neighbour lost
    (hold, if configured, until a neighbour is heard again or ``target_lost_s`` passes) > target
    lost for ``target_lost_end_s`` (END, ``end_action``) > target lost (hold / orbit) > search > track.
    """

    cfg: FailsafeConfig
    end_action: str = "land"
    name: str = "agent"
    mode: Mode = Mode.SEARCH
    _link_lost_since: float | None = None
    _neighbour_hold_until: float = -math.inf
    _latched: Decision | None = None
    history: list[str] = field(default_factory=list)

    def _event(self, events: list[str], text: str) -> None:
        line = f"{self.name}: {text}"
        events.append(line)
        self.history.append(line)

    def stop(self, reason: str = "mission stop") -> Decision:
        """Operator stop: END with the configured end action (latched)."""
        if self._latched is None:
            events: list[str] = []
            self._event(events, f"{reason} -> {self.end_action}")
            self._latched = Decision(Mode.END, self.end_action, reason, tuple(events))
            self.mode = Mode.END
            return self._latched
        return Decision(Mode.END, self._latched.end_action, self._latched.reason)

    def step(self, x: SafetyInputs) -> Decision:
        if self._latched is not None:
            return Decision(Mode.END, self._latched.end_action, self._latched.reason)
        events: list[str] = []
        for sid in x.lost_neighbours:
            self._event(events, f"neighbour {sid} lost (silent > {self.cfg.neighbour_lost_s:g} s), "
                                f"{self.cfg.neighbour_lost_action}")
            if self.cfg.neighbour_lost_action == "hold":
                self._neighbour_hold_until = x.t_s + self.cfg.target_lost_s
        if x.battery_pct is not None and x.battery_pct < self.cfg.low_battery_pct:
            self._event(events, f"low battery {x.battery_pct:.0f}% < {self.cfg.low_battery_pct:g}% "
                                f"-> {self.cfg.low_battery_action}")
            self._latched = Decision(Mode.END, self.cfg.low_battery_action, "low battery", tuple(events))
            self.mode = Mode.END
            return self._latched
        if x.link_age_s > self.cfg.link_lost_s:
            if self._link_lost_since is None:
                self._link_lost_since = x.t_s - x.link_age_s
                self._event(events, f"vehicle link lost (no telemetry for {x.link_age_s:.1f} s); "
                                    "vehicle failsafe applies")
            if x.t_s - self._link_lost_since > self.cfg.link_lost_abort_s:
                self._event(events, f"vehicle link lost for > {self.cfg.link_lost_abort_s:g} s -> "
                                    f"{self.end_action}")
                self._latched = Decision(Mode.END, self.end_action, "link lost", tuple(events))
                self.mode = Mode.END
                return self._latched
            return self._set(Mode.LINK_LOST, events, "link lost")
        if self._link_lost_since is not None:
            self._event(events, f"vehicle link back after {x.t_s - self._link_lost_since:.1f} s")
            self._link_lost_since = None
        if ground_lost(self.cfg, x.ground_age_s):
            action = self.cfg.ground_lost_action or self.end_action
            self._event(events, f"ground lost (silent for {x.ground_age_s:.1f} s > "
                                f"{self.cfg.ground_lost_s:g} s) -> {action}")
            self._latched = Decision(Mode.END, action, "ground lost", tuple(events))
            self.mode = Mode.END
            return self._latched
        if x.t_s < self._neighbour_hold_until:
            return self._set(Mode.NEIGHBOUR_HOLD, events, "neighbour lost")
        if not x.have_estimate or x.detection_age_s is None:
            return self._set(Mode.SEARCH, events, "no estimate")
        end_s = self.cfg.target_lost_end_s
        if end_s is not None and x.detection_age_s > end_s:
            self._event(events, f"target lost for {x.detection_age_s:.0f} s > {end_s:g} s "
                                f"-> {self.end_action}")
            self._latched = Decision(Mode.END, self.end_action, "target lost", tuple(events))
            self.mode = Mode.END
            return self._latched
        if x.detection_age_s > self.cfg.target_lost_s:
            mode = Mode.TARGET_LOST_ORBIT if self.cfg.target_lost_action == "orbit" else Mode.TARGET_LOST_HOLD
            return self._set(mode, events, f"target lost for {x.detection_age_s:.1f} s")
        return self._set(Mode.TRACK, events, "")

    def _set(self, mode: Mode, events: list[str], reason: str) -> Decision:
        if mode is not self.mode:
            old = self.mode
            self.mode = mode
            if mode in (Mode.TARGET_LOST_HOLD, Mode.TARGET_LOST_ORBIT):
                self._event(events, f"{reason} -> {mode.value}")
            elif mode is Mode.TRACK:
                self._event(events, f"tracking (was {old.value})")
            elif mode is Mode.SEARCH:
                self._event(events, f"searching ({reason})")
            elif mode is Mode.NEIGHBOUR_HOLD:
                self._event(events, "holding after neighbour loss")
        return Decision(mode, None, reason, tuple(events))


def ground_lost(cfg: FailsafeConfig, ground_age_s: float | None) -> bool:
    """The ground counts as lost once heard and then silent for more than ``failsafe.ground_lost_s``
    (never with ``ground_lost_s`` null, the default, nor before a ground was heard)."""
    return cfg.ground_lost_s is not None and ground_age_s is not None and ground_age_s > cfg.ground_lost_s


def orbit_velocity(pos_ned_m, centre_ned_m, radius_m: float, speed_m_s: float,
                   gain: float = 0.5) -> np.ndarray:
    """Horizontal orbit about ``centre`` at ``radius``: tangential ``speed`` + radial P-correction.

    ``v = s·t̂ + k (R − ρ) ρ̂``, ``ρ = ‖p_xy − c_xy‖``; v_D = 0 (altitude is held by the caller).
    """
    d = np.asarray(pos_ned_m, float)[:2] - np.asarray(centre_ned_m, float)[:2]
    rho = float(np.hypot(*d))
    if rho < 1e-6:
        return np.array([speed_m_s, 0.0, 0.0])
    rh = d / rho
    tangent = np.array([-rh[1], rh[0]])
    v = speed_m_s * tangent + gain * (radius_m - rho) * rh
    return np.array([v[0], v[1], 0.0])

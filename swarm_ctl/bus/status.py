"""An agent's status report on the swarm bus (pure): :class:`AgentReport` ↔ three standard messages.

Every agent sends, once a second from connect to its end (also while it waits for the start), in
one datagram, as its bus identity (system id = its vehicle's, component ``bus.component_id``):

* ``HEARTBEAT`` (0) — ``type`` MAV_TYPE_ONBOARD_CONTROLLER, ``autopilot`` MAV_AUTOPILOT_INVALID,
  ``custom_mode`` = the agent's phase code (index of :class:`swarm_ctl.agent.lifecycle.Phase`),
  ``base_mode`` = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_SAFETY_ARMED when its vehicle is
  armed, ``system_status`` = MAV_STATE_STANDBY while it waits for the start, ACTIVE, CRITICAL in a
  vehicle-link failsafe or at its end action, EMERGENCY once it failed.
* ``HIGH_LATENCY2`` (235) — MAVLink's compact one-message vehicle summary: ``custom_mode`` = the
  vehicle's PX4 mode, upper 16 bits of its HEARTBEAT ``custom_mode`` (main mode | sub mode << 8, as
  PX4 itself fills HIGH_LATENCY2; 0 = not known), ``latitude`` / ``longitude`` (degE7) / ``altitude``
  (m AMSL) of the vehicle, ``battery`` (%, −1 unknown), ``failure_flags`` HL_FAILURE_FLAG_OFFBOARD_LINK
  = the agent does not hear its vehicle, HL_FAILURE_FLAG_MISSION = the agent failed, ``custom0`` =
  the control mode code (index of :class:`swarm_ctl.agent.safety.Mode`), ``custom1`` = neighbours
  heard on the bus (≤ 127), ``custom2`` = flags: bit 0 its own camera sees the target (target lock),
  bit 1 waiting for the ground's start, bit 2 the ground is lost (``failsafe.ground_lost_s``).
* ``SYS_STATUS`` (1) — the agent's bus security counters (saturating at 65535): ``errors_comm`` =
  bus frames its hub rejected (every reason), ``errors_count1`` = ground commands (COMMAND_LONG)
  rejected, ``errors_count2`` = frames rejected unsigned, ``errors_count3`` = with a bad signature
  (a foreign key, altered bytes), ``errors_count4`` = replays (replay, outside the window, wrong link
  id); ``battery_remaining`` = the vehicle's (%); the sensor bitmasks claim nothing (0).

Decoding (:func:`decode_into`) fills a report table keyed by system id; a standard reader (a GCS)
shows the messages for what they are.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import common as mavlink2

U16_MAX = 0xFFFF
FLAG_SEES_TARGET = 1
FLAG_WAITING_START = 2
FLAG_GROUND_LOST = 4
_REPLAY_REASONS = ("replay", "outside window", "link id")


@dataclass(frozen=True, slots=True)
class AgentReport:
    """What an agent reports about itself (and its vehicle) to the ground."""

    phase_code: int = 0
    control_mode_code: int = 0
    vehicle_custom_mode: int | None = None   # the vehicle's PX4 HEARTBEAT custom_mode (uint32)
    armed: bool = False
    vehicle_link_ok: bool = False
    failed: bool = False
    sees_target: bool = False
    waiting_start: bool = False
    ground_lost: bool = False
    neighbours: int = 0
    battery_pct: float | None = None
    system_status: int = mavlink2.MAV_STATE_ACTIVE
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_amsl_m: float | None = None
    bus_rejected: int = 0
    ground_rejected: int = 0
    unsigned_rejected: int = 0
    bad_signature_rejected: int = 0
    replay_rejected: int = 0
    #: receive time (the listener's clock, s) of each part, filled by :func:`decode_into`
    heartbeat_t_s: float | None = None
    summary_t_s: float | None = None
    counters_t_s: float | None = None


def report_counters(rejected_by_reason: Mapping[str, int], rejected_commands: int) -> dict[str, int]:
    """The SYS_STATUS counters of :class:`AgentReport` from a hub's rejection counts."""
    return {"bus_rejected": sum(rejected_by_reason.values()), "ground_rejected": rejected_commands,
            "unsigned_rejected": rejected_by_reason.get("unsigned", 0),
            "bad_signature_rejected": rejected_by_reason.get("bad signature", 0),
            "replay_rejected": sum(rejected_by_reason.get(r, 0) for r in _REPLAY_REASONS)}


def _u16(n: int) -> int:
    return min(max(int(n), 0), U16_MAX)


def _i8(x: float, lo: int = -128, hi: int = 127) -> int:
    return int(min(max(round(x), lo), hi))


def encode_report(r: AgentReport, time_boot_ms: int) -> list[mavlink2.MAVLink_message]:
    """HEARTBEAT + HIGH_LATENCY2 + SYS_STATUS of ``r`` (see the module doc for the fields)."""
    m = mavlink2
    base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if r.armed else 0)
    hb = m.MAVLink_heartbeat_message(m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, base,
                                     int(r.phase_code) & 0xFFFFFFFF, int(r.system_status), 3)
    battery = -1 if r.battery_pct is None or not math.isfinite(r.battery_pct) else _i8(r.battery_pct, 0, 100)
    fails = ((0 if r.vehicle_link_ok else mavlink2.HL_FAILURE_FLAG_OFFBOARD_LINK)
             | (mavlink2.HL_FAILURE_FLAG_MISSION if r.failed else 0))
    flags = ((FLAG_SEES_TARGET if r.sees_target else 0) | (FLAG_WAITING_START if r.waiting_start else 0)
             | (FLAG_GROUND_LOST if r.ground_lost else 0))
    mode16 = 0 if r.vehicle_custom_mode is None else (int(r.vehicle_custom_mode) >> 16) & U16_MAX
    have_pos = None not in (r.lat_deg, r.lon_deg, r.alt_amsl_m) and all(
        math.isfinite(v) for v in (r.lat_deg, r.lon_deg, r.alt_amsl_m))
    lat = int(round(r.lat_deg * 1e7)) if have_pos else 0
    lon = int(round(r.lon_deg * 1e7)) if have_pos else 0
    alt = int(min(max(round(r.alt_amsl_m), -32768), 32767)) if have_pos else 0
    hl = mavlink2.MAVLink_high_latency2_message(
        int(time_boot_ms) & 0xFFFFFFFF, m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_PX4, mode16,
        lat, lon, alt, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, battery, 0, fails,
        _i8(r.control_mode_code), _i8(r.neighbours, 0), flags)
    ss = mavlink2.MAVLink_sys_status_message(
        0, 0, 0, 0, U16_MAX, -1, battery, 0, _u16(r.bus_rejected), _u16(r.ground_rejected),
        _u16(r.unsigned_rejected), _u16(r.bad_signature_rejected), _u16(r.replay_rejected))
    return [hb, hl, ss]


def decode_into(reports: dict[int, AgentReport], msg: mavlink2.MAVLink_message, now_s: float) -> bool:
    """Apply one agent message to ``reports`` (system id -> report); False when it is not one."""
    sid = msg.get_srcSystem()
    mid = msg.get_msgId()
    old = reports.get(sid, AgentReport())
    if mid == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
        if msg.type != mavlink2.MAV_TYPE_ONBOARD_CONTROLLER:
            return False
        reports[sid] = replace(old, phase_code=int(msg.custom_mode), system_status=int(msg.system_status),
                               armed=bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED),
                               heartbeat_t_s=now_s)
        return True
    if mid == mavlink2.MAVLINK_MSG_ID_HIGH_LATENCY2:
        have_pos = msg.latitude != 0 or msg.longitude != 0
        reports[sid] = replace(
            old, vehicle_custom_mode=None if msg.custom_mode == 0 else int(msg.custom_mode) << 16,
            vehicle_link_ok=not msg.failure_flags & mavlink2.HL_FAILURE_FLAG_OFFBOARD_LINK,
            failed=bool(msg.failure_flags & mavlink2.HL_FAILURE_FLAG_MISSION),
            control_mode_code=int(msg.custom0), neighbours=max(int(msg.custom1), 0),
            sees_target=bool(msg.custom2 & FLAG_SEES_TARGET),
            waiting_start=bool(msg.custom2 & FLAG_WAITING_START),
            ground_lost=bool(msg.custom2 & FLAG_GROUND_LOST),
            battery_pct=None if msg.battery < 0 else float(msg.battery),
            lat_deg=msg.latitude / 1e7 if have_pos else None,
            lon_deg=msg.longitude / 1e7 if have_pos else None,
            alt_amsl_m=float(msg.altitude) if have_pos else None, summary_t_s=now_s)
        return True
    if mid == mavlink2.MAVLINK_MSG_ID_SYS_STATUS:
        reports[sid] = replace(old, bus_rejected=int(msg.errors_comm), ground_rejected=int(msg.errors_count1),
                               unsigned_rejected=int(msg.errors_count2),
                               bad_signature_rejected=int(msg.errors_count3),
                               replay_rejected=int(msg.errors_count4), counters_t_s=now_s)
        return True
    return False

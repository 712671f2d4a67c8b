"""PX4's modes, command results and timings as the emulated commander uses them.

Mode numbers come from pymavlink (``mavutil.PX4_CUSTOM_MAIN_MODE_*`` / ``PX4_CUSTOM_SUB_MODE_*``),
the encoding from PX4 ``src/modules/commander/px4_custom_mode.h``; the mode machine itself is
:mod:`sim_bridge.autopilot.commander`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.wire.px4_modes import OffboardLossAction

MAIN_MANUAL = mavutil.PX4_CUSTOM_MAIN_MODE_MANUAL
MAIN_ALTCTL = mavutil.PX4_CUSTOM_MAIN_MODE_ALTCTL
MAIN_POSCTL = mavutil.PX4_CUSTOM_MAIN_MODE_POSCTL
MAIN_AUTO = mavutil.PX4_CUSTOM_MAIN_MODE_AUTO
MAIN_ACRO = mavutil.PX4_CUSTOM_MAIN_MODE_ACRO
MAIN_OFFBOARD = mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD
MAIN_STABILIZED = mavutil.PX4_CUSTOM_MAIN_MODE_STABILIZED
SUB_READY = mavutil.PX4_CUSTOM_SUB_MODE_AUTO_READY
SUB_TAKEOFF = mavutil.PX4_CUSTOM_SUB_MODE_AUTO_TAKEOFF
SUB_LOITER = mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LOITER
SUB_MISSION = mavutil.PX4_CUSTOM_SUB_MODE_AUTO_MISSION
SUB_RTL = mavutil.PX4_CUSTOM_SUB_MODE_AUTO_RTL
SUB_LAND = mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LAND

Mode = tuple[int, int]  # (main, sub)
HOLD: Mode = (MAIN_AUTO, SUB_LOITER)
TAKEOFF: Mode = (MAIN_AUTO, SUB_TAKEOFF)
LAND: Mode = (MAIN_AUTO, SUB_LAND)
RTL: Mode = (MAIN_AUTO, SUB_RTL)
MISSION: Mode = (MAIN_AUTO, SUB_MISSION)
OFFBOARD: Mode = (MAIN_OFFBOARD, 0)
POSCTL: Mode = (MAIN_POSCTL, 0)
ALTCTL: Mode = (MAIN_ALTCTL, 0)
MANUAL: Mode = (MAIN_MANUAL, 0)
MANUAL_MODES = {MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_ACRO, MAIN_STABILIZED}
#: modes PX4 never returns to after a disarm (mode_req_prevent_arming, or a takeoff intention)
PREVENT_ARMING = {(MAIN_AUTO, SUB_LAND), (MAIN_AUTO, SUB_RTL), (MAIN_AUTO, SUB_TAKEOFF)}
AUTO_SUBS = {SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND}

MODE_NAMES = {
    HOLD: "HOLD",
    TAKEOFF: "TAKEOFF",
    LAND: "LAND",
    RTL: "RTL",
    MISSION: "MISSION",
    OFFBOARD: "OFFBOARD",
    POSCTL: "POSCTL",
    ALTCTL: "ALTCTL",
    MANUAL: "MANUAL",
    (MAIN_ACRO, 0): "ACRO",
    (MAIN_STABILIZED, 0): "STABILIZED",
    (MAIN_AUTO, SUB_READY): "READY",
}

#: key of a mode in pymavlink's ``mavutil.px4_map`` (base_mode flags PX4 puts in HEARTBEAT): the
#: display name, except that pymavlink calls HOLD "LOITER"
_PX4_MAP_KEY = {m: "LOITER" if m == HOLD else MODE_NAMES[m]
                for m in (HOLD, TAKEOFF, LAND, RTL, MISSION, OFFBOARD, POSCTL, ALTCTL, MANUAL)}

ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink2.MAV_RESULT_DENIED
UNSUPPORTED = mavlink2.MAV_RESULT_UNSUPPORTED
FAILED = mavlink2.MAV_RESULT_FAILED

#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces arming/disarming (Commander.cpp)
FORCE_MAGIC = 21196

# COM_OBL_RC_ACT values (commander_params.c; the agent checks them too: swarm_ctl.wire.px4_modes)
OBL_POSITION, OBL_ALTITUDE, OBL_MANUAL, OBL_RETURN, OBL_LAND, OBL_HOLD, OBL_TERMINATE, OBL_DISARM = (
    int(a) for a in OffboardLossAction)


def custom_mode(mode: Mode) -> int:
    """HEARTBEAT.custom_mode = main << 16 | sub << 24 (px4_custom_mode.h)."""
    return (mode[0] << 16) | (mode[1] << 24)


def base_mode_flags(mode: Mode, armed: bool) -> int:
    """HEARTBEAT.base_mode: pymavlink's PX4 flags for the mode, plus SAFETY_ARMED when armed."""
    key = _PX4_MAP_KEY.get(mode)
    flags = mavutil.px4_map[key][0] if key else mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    return flags | (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)


@dataclass(frozen=True, slots=True)
class Px4Timing:
    """Timings of the PX4 behaviour (simulated seconds), defaults as measured on PX4 SITL."""

    first_local_position_s: float = 0.5
    first_heartbeat_s: float = 1.3
    arming_ready_s: float = 4.0
    failsafe_switch_delay_s: float = 0.1  # "Failsafe activated" -> mode change
    mode_ack_delay_s: float = 0.005  # second (commander) ACK of a mode command
    takeoff_spool_up_s: float = 2.5  # NAV_TAKEOFF: command -> lift-off
    offboard_spool_up_s: float = 1.0  # OFFBOARD: armed with a climb setpoint -> lift-off
    offboard_takeoff_ramp_s: float = 1.5
    offboard_ramp_speed_xy_m_s: float = 2.0  # horizontal speed allowed at the end of that ramp
    land_detect_s: float = 3.0  # PX4's land detector: 3 stages of LNDMC_TRIG_TIME (1 s)
    descend_no_rc_m_s: float = 0.65


@dataclass(slots=True)
class OffboardSetpoint:
    """The last accepted SET_POSITION_TARGET_LOCAL_NED, converted to LOCAL_NED (NaN = not used)."""

    pos_ned_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    vel_ned_m_s: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    #: acceleration feed-forward (PX4 adds it to its velocity loop's output), NaN = not used
    acc_ned_m_s2: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    yaw_rad: float = math.nan
    yaw_rate_rad_s: float = math.nan

    def wants_climb(self, pos_ned_m: np.ndarray) -> bool:
        vz = self.vel_ned_m_s[2]
        pz = self.pos_ned_m[2]
        return (math.isfinite(vz) and vz < -0.1) or (math.isfinite(pz) and pz < pos_ned_m[2] - 0.3)

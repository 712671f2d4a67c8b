"""PX4 commander/navigator behaviour of one vehicle: modes, arming, offboard contract, failsafes.

Sources followed (PX4-Autopilot): ``src/modules/commander/px4_custom_mode.h`` (mode encoding),
``src/modules/commander/Commander.cpp`` (arming, DO_SET_MODE, auto-disarm), ``commander_params.c``
(COM_OF_LOSS_T, COM_OBL_RC_ACT, COM_DISARM_PRFLT, COM_DISARM_LAND), ``src/modules/navigator``
(takeoff, land, RTL), docs.px4.io "Offboard Mode" and "Safety"; and the behaviour measured on PX4
SITL (SIH) recorded in docs/PX4.md.  Quirks reproduced on purpose:

* a mode command is ACKed twice (ACCEPTED at once by the MAVLink layer, the commander's result a
  few ms later) — :meth:`Px4Autopilot.set_mode` returns both;
* OFFBOARD is *available* while a setpoint is *current*: the last one arrived within COM_OF_LOSS_T
  (measured on PX4 SITL: one setpoint, then DO_SET_MODE 0–0.95 s later is accepted, 1.2 s later
  refused), so MAVSDK's "one set_velocity_ned, then start()" enters OFFBOARD at once;
* any mode (incl. OFFBOARD without setpoints) is accepted while disarmed; arming in OFFBOARD
  without a stream, or in LAND/RTL, is TEMPORARILY_REJECTED;
* after any disarm the vehicle reverts to the last requested mode that does not prevent arming
  and is not a takeoff (``UserModeIntention::_nav_state_after_disarming``: not LAND/RTL/TAKEOFF) —
  often OFFBOARD, so the next arm needs HOLD first; HOLD after take-off, hold, land;
* auto-disarm COM_DISARM_PRFLT s after arming without takeoff, COM_DISARM_LAND s after landing;
* NAV_TAKEOFF while disarmed is ACCEPTED and nothing flies; NaN altitude -> MIS_TAKEOFF_ALT;
* taking off: NAV_TAKEOFF leaves the ground ≈ 2.5 s after the command and climbs at
  MPC_TKO_SPEED; in OFFBOARD (armed, a climb setpoint) ≈ 1 s spool-up, then a ≈ 1.5 s climb-rate
  ramp during which horizontal setpoints are flown, but slowly (measured on SITL: 0.4 m/s after
  1 s, 2.2 m/s after 2.5 s of a 10 m/s setpoint);
* offboard loss: "Failsafe activated" after COM_OF_LOSS_T, mode change 0.1 s later into
  COM_OBL_RC_ACT; Position/Altitude/Manual with no RC descend at 0.65 m/s and land; when the stream
  resumes, the vehicle returns to OFFBOARD by itself (non-terminal actions).

Mode numbers, results and timings: :mod:`sim_bridge.autopilot.modes`.

Longer than 500 lines on purpose: it is one class, the mode machine, whose commands (arm, mode,
take-off, reposition, terminate) and per-tick rules (landed, offboard loss, geofence, mode
progress) share the same private state and read best together.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.autopilot.modes import (
    ACCEPTED,
    ALTCTL,
    AUTO_SUBS,
    HOLD,
    LAND,
    MAIN_AUTO,
    MAIN_OFFBOARD,
    MANUAL,
    MANUAL_MODES,
    MISSION,
    MODE_NAMES,
    OBL_ALTITUDE,
    OBL_DISARM,
    OBL_HOLD,
    OBL_LAND,
    OBL_MANUAL,
    OBL_POSITION,
    OBL_RETURN,
    OBL_TERMINATE,
    OFFBOARD,
    POSCTL,
    PREVENT_ARMING,
    RTL,
    SUB_MISSION,
    TAKEOFF,
    TEMPORARILY_REJECTED,
    Mode,
    OffboardSetpoint,
    Px4Timing,
)
from sim_bridge.autopilot.params import ParamStore
from sim_bridge.world.dynamics import Fleet

StatusTextFn = Callable[[int, str], None]


class Px4Autopilot:
    """Mode machine of vehicle ``i`` of ``fleet``; writes the fleet's setpoint arrays for that index.

    Time ``t`` (simulated seconds since the emulator started) is passed into every method; nothing
    reads a clock.  ``statustext(severity, text)`` is called for PX4's user-visible messages.
    """

    def __init__(
        self,
        i: int,
        fleet: Fleet,
        params: ParamStore,
        *,
        home_ned_m: np.ndarray,
        airborne: bool,
        timing: Px4Timing | None = None,
        statustext: StatusTextFn | None = None,
        boot_t: float = 0.0,
    ) -> None:
        self.i = i
        self.fleet = fleet
        self.params = params
        self.timing = timing or Px4Timing()
        self.statustext = statustext or (lambda sev, text: None)
        self.home_ned_m = np.asarray(home_ned_m, float).copy()
        self.boot_t = boot_t
        self.armed = airborne
        self.took_off = airborne
        self.nav: Mode = HOLD
        self.user: Mode = HOLD
        #: the mode taken after a disarm (UserModeIntention: last request that does not prevent arming)
        self.after_disarm: Mode = HOLD
        self.failsafe: int | None = None
        self._failsafe_t: float | None = None
        self._failsafe_pending = False
        self.armed_t = boot_t
        self.landed_state = (
            mavlink2.MAV_LANDED_STATE_IN_AIR if airborne else mavlink2.MAV_LANDED_STATE_ON_GROUND
        )
        self._contact_t: float | None = None
        self._landed_t: float | None = boot_t if not airborne else None
        self.setpoint = OffboardSetpoint()
        self._sp_last_t: float | None = None
        self._ob_phase: str | None = None
        self._ob_phase_t = 0.0
        self._rtl_phase = ""
        self._takeoff_alt_m = 0.0
        self._geofence_breached = False
        self.terminated = False
        #: simulated times of the last mode change / disarm (for tests and logs)
        self.mode_t = boot_t
        self.disarmed_t: float | None = None
        self._hold_here()

    # ------------------------------------------------------------------------------------------
    # state queries
    @property
    def mode_name(self) -> str:
        return MODE_NAMES.get(self.nav, f"{self.nav[0]}/{self.nav[1]}")

    def ready_to_arm(self, t: float) -> bool:
        return t - self.boot_t >= self.timing.arming_ready_s

    @property
    def last_setpoint_t(self) -> float | None:
        """Simulated time of the last valid offboard setpoint (None: never)."""
        return self._sp_last_t

    def offboard_current(self, t: float) -> bool:
        """A setpoint arrived within COM_OF_LOSS_T (keeps OFFBOARD)."""
        loss_t = max(self.params["COM_OF_LOSS_T"], 0.02)
        return self._sp_last_t is not None and t - self._sp_last_t <= loss_t

    def offboard_available(self, t: float) -> bool:
        """OFFBOARD may be entered: a setpoint is current (PX4 has no minimum streaming time)."""
        return self.offboard_current(t)

    # ------------------------------------------------------------------------------------------
    # inputs
    def on_setpoint(self, t: float, sp: OffboardSetpoint) -> None:
        """Record a valid offboard setpoint (counts for availability in any mode; flown only in OFFBOARD)."""
        self._sp_last_t = t
        self.setpoint = sp
        if self.nav == OFFBOARD:
            self._apply()

    def arm(self, t: float, arm: bool, force: bool) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM -> MAV_RESULT (Commander::arm / disarm)."""
        if arm:
            if self.armed:
                return ACCEPTED
            if not force:
                if not self.ready_to_arm(t):
                    self.statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Arming denied: system not ready")
                    return TEMPORARILY_REJECTED
                if self.nav == OFFBOARD and not self.offboard_available(t):
                    self.statustext(
                        mavlink2.MAV_SEVERITY_CRITICAL, "Arming denied: Resolve system health failures first"
                    )
                    return TEMPORARILY_REJECTED
                if self.nav in (LAND, RTL, MISSION) or self.nav[0] in MANUAL_MODES:
                    self.statustext(
                        mavlink2.MAV_SEVERITY_CRITICAL, "Arming denied: Resolve system health failures first"
                    )
                    return TEMPORARILY_REJECTED
            self.armed = True
            self.terminated = False
            self.took_off = not bool(self.fleet.on_ground[self.i])
            self.armed_t = t
            self._landed_t = t if not self.took_off else None
            self._contact_t = None
            self.home_ned_m = self.fleet.pos_ned_m[self.i].copy()
            self.home_ned_m[2] = self.fleet.ground_down_m
            self.statustext(mavlink2.MAV_SEVERITY_INFO, "Armed by external command")
            self._enter(self.nav, t)
            return ACCEPTED
        if not self.armed:
            return ACCEPTED
        if not force and self.landed_state != mavlink2.MAV_LANDED_STATE_ON_GROUND:
            self.statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return TEMPORARILY_REJECTED
        self._disarm(t, "Disarmed by external command")
        return ACCEPTED

    def set_mode(self, t: float, base_mode: float, main: float, sub: float) -> tuple[int, int]:
        """MAV_CMD_DO_SET_MODE -> (immediate ACK, commander ACK) results.

        As measured on PX4 SITL: without the custom-mode flag, or with an unknown main mode, both
        ACKs are ACCEPTED and nothing changes; AUTO with sub-mode 0 is MISSION; an unknown AUTO
        sub-mode is TEMPORARILY_REJECTED ("Unsupported auto mode"); manual/OFFBOARD sub-modes are
        ignored.
        """
        if not int(base_mode) & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return ACCEPTED, ACCEPTED
        m, s = int(main), int(sub)
        if m == MAIN_AUTO:
            s = s if s in AUTO_SUBS else (SUB_MISSION if s == 0 else -1)
            if s < 0:
                self.statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Unsupported auto mode")
                return ACCEPTED, TEMPORARILY_REJECTED
        elif m in MANUAL_MODES or m == MAIN_OFFBOARD:
            s = 0
        else:
            return ACCEPTED, ACCEPTED
        mode: Mode = (m, s)
        return ACCEPTED, self.request_mode(t, mode)

    def request_mode(self, t: float, mode: Mode) -> int:
        """A user mode request (DO_SET_MODE, NAV_LAND, NAV_RTL...) -> MAV_RESULT."""
        if self.armed:
            if mode == OFFBOARD and not self.offboard_available(t):
                self.statustext(
                    mavlink2.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available"
                )
                return TEMPORARILY_REJECTED
            if mode[0] in MANUAL_MODES:
                self.statustext(mavlink2.MAV_SEVERITY_CRITICAL, "No manual control input")
                return TEMPORARILY_REJECTED
            if mode == MISSION:
                self.statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Mission rejected: no mission")
                return TEMPORARILY_REJECTED
        self.user = mode
        if mode not in PREVENT_ARMING:
            self.after_disarm = mode
        self.failsafe = None
        self._failsafe_pending = False
        self._enter(mode, t)
        return ACCEPTED

    def takeoff(self, t: float, alt_amsl_m: float, home_alt_amsl_m: float) -> int:
        """MAV_CMD_NAV_TAKEOFF (param7 AMSL altitude; NaN -> MIS_TAKEOFF_ALT above home)."""
        rel = (
            self.params["MIS_TAKEOFF_ALT"] if not math.isfinite(alt_amsl_m) else alt_amsl_m - home_alt_amsl_m
        )
        self._takeoff_alt_m = max(float(rel), 0.5)
        if not self.armed:
            # PX4 (measured): accepted, the mode becomes TAKEOFF, nothing flies, no text
            self.user = self.nav = TAKEOFF
            self.mode_t = t
            return ACCEPTED
        if not math.isfinite(alt_amsl_m):
            self.statustext(mavlink2.MAV_SEVERITY_INFO, f"Using default takeoff altitude: {rel:.1f} m")
        self.user = TAKEOFF
        self.failsafe = None
        self._enter(TAKEOFF, t)
        return ACCEPTED

    def reposition(self, t: float, target_ned_m: np.ndarray, yaw_rad: float) -> int:
        """MAV_CMD_DO_REPOSITION (MAVSDK ``goto_location``): fly to a point and hold there (HOLD)."""
        if not self.armed or self.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND:
            return TEMPORARILY_REJECTED
        self.user = self.after_disarm = HOLD
        self.failsafe = None
        self._failsafe_pending = False
        self.nav = HOLD
        self._ob_phase = None
        p = self.fleet.pos_ned_m[self.i]
        self._hold_pos = np.array(
            [target_ned_m[k] if math.isfinite(target_ned_m[k]) else p[k] for k in range(3)]
        )
        if math.isfinite(yaw_rad):
            self._hold_yaw = yaw_rad
        self._apply()
        self.fleet.sp_speed_xy_m_s[self.i] = self.params["MPC_XY_CRUISE"]
        return ACCEPTED

    def terminate(self, t: float) -> int:
        """MAV_CMD_DO_FLIGHTTERMINATION: motors off, the vehicle falls."""
        self.terminated = True
        self.statustext(mavlink2.MAV_SEVERITY_EMERGENCY, "Flight termination active")
        self._disarm(t, "Disarmed by flight termination")
        return ACCEPTED

    # ------------------------------------------------------------------------------------------
    # periodic update (every physics step)
    def tick(self, t: float) -> None:
        f, i = self.fleet, self.i
        on_ground = bool(f.on_ground[i])
        if self.armed:
            self._tick_landed(t, on_ground)
            if not self.armed:
                return
            self._tick_offboard_loss(t)
            self._tick_geofence(t)
            self._tick_mode(t, on_ground)

    def _tick_landed(self, t: float, on_ground: bool) -> None:
        f, i = self.fleet, self.i
        tm = self.timing
        climbing = on_ground and (
            f.sp_vel_ned_m_s[i, 2] < -0.05
            or f.sp_pos_ned_m[i, 2] < f.pos_ned_m[i, 2] - 0.2
            or self._ob_phase is not None
        )
        if not on_ground:
            self._contact_t = None
            if self._landed_t is not None or not self.took_off:
                self.statustext(mavlink2.MAV_SEVERITY_INFO, "Takeoff detected")  # PX4's land detector
            self._landed_t = None
            if not self.took_off:
                self.took_off = True
            if self.nav == TAKEOFF or self._ob_phase == "ramp":
                self.landed_state = mavlink2.MAV_LANDED_STATE_TAKEOFF
            elif self.nav == LAND or self._rtl_phase == "land" or self.nav[0] in MANUAL_MODES:
                self.landed_state = mavlink2.MAV_LANDED_STATE_LANDING
            else:
                self.landed_state = mavlink2.MAV_LANDED_STATE_IN_AIR
            return
        if climbing:
            self._contact_t = None
            return
        if self._landed_t is None:
            if self._contact_t is None:
                self._contact_t = t
            if t - self._contact_t >= tm.land_detect_s:
                self._landed_t = t
                self.landed_state = mavlink2.MAV_LANDED_STATE_ON_GROUND
                if self.took_off:
                    self.statustext(mavlink2.MAV_SEVERITY_INFO, "Landing detected")
            return
        self.landed_state = mavlink2.MAV_LANDED_STATE_ON_GROUND
        if self.took_off:
            delay = self.params["COM_DISARM_LAND"]
            if delay >= 0 and t - self._landed_t >= delay:
                self._disarm(t, "Disarmed by landing")
        else:
            delay = self.params["COM_DISARM_PRFLT"]
            if delay > 0 and t - self.armed_t >= delay:
                self._disarm(t, "Disarmed by auto preflight disarming")

    def _tick_offboard_loss(self, t: float) -> None:
        if self.user != OFFBOARD:
            return
        if self.failsafe is None:
            if self.nav == OFFBOARD and not self.offboard_current(t):
                if not self._failsafe_pending:
                    self._failsafe_pending = True
                    self._failsafe_t = t
                    self.statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Failsafe activated")
                elif t - (self._failsafe_t or t) >= self.timing.failsafe_switch_delay_s:
                    self._failsafe_pending = False
                    self._start_failsafe(t, int(self.params["COM_OBL_RC_ACT"]))
            elif self._failsafe_pending and self.offboard_current(t):
                self._failsafe_pending = False
            return
        if self.failsafe not in (OBL_TERMINATE, OBL_DISARM) and self.offboard_available(t):
            self.statustext(mavlink2.MAV_SEVERITY_INFO, "Offboard signal regained")
            self.failsafe = None
            self._enter(OFFBOARD, t)

    def _start_failsafe(self, t: float, action: int) -> None:
        self.failsafe = action
        if action == OBL_TERMINATE:
            self.terminate(t)
            return
        if action == OBL_DISARM:
            self._disarm(t, "Disarmed by failsafe")
            return
        mode = {
            OBL_POSITION: POSCTL,
            OBL_ALTITUDE: ALTCTL,
            OBL_MANUAL: MANUAL,
            OBL_RETURN: RTL,
            OBL_LAND: LAND,
            OBL_HOLD: HOLD,
        }.get(action, POSCTL)
        self._enter(mode, t)

    def _tick_geofence(self, t: float) -> None:
        p = self.fleet.pos_ned_m[self.i]
        d_h = self.params["GF_MAX_HOR_DIST"]
        d_v = self.params["GF_MAX_VER_DIST"]
        out = (d_h > 0 and math.hypot(p[0] - self.home_ned_m[0], p[1] - self.home_ned_m[1]) > d_h) or (
            d_v > 0 and self.home_ned_m[2] - p[2] > d_v
        )
        if out and not self._geofence_breached:
            self._geofence_breached = True
            self.statustext(mavlink2.MAV_SEVERITY_CRITICAL, "Geofence exceeded")
            action = int(self.params["GF_ACTION"])
            mode = {2: HOLD, 3: RTL, 5: LAND}.get(action)
            if action == 4:
                self.terminate(t)
            elif mode is not None:
                self.user = mode
                self.failsafe = None
                self._enter(mode, t)
        elif not out:
            self._geofence_breached = False

    def _tick_mode(self, t: float, on_ground: bool) -> None:
        f, i, tm = self.fleet, self.i, self.timing
        if self.nav == TAKEOFF:
            if self._ob_phase == "spool":
                if t - self._ob_phase_t >= tm.takeoff_spool_up_s:
                    self._ob_phase, self._ob_phase_t = "ramp", t
                    self._apply()
                return
            alt_down = self.home_ned_m[2] - self._takeoff_alt_m
            if self._ob_phase == "ramp":
                # PX4 ramps the climb rate up over MPC_TKO_RAMP_T
                frac = (t - self._ob_phase_t) / max(self.params["MPC_TKO_RAMP_T"], 0.1)
                if frac >= 1.0:
                    self._ob_phase = None
                    self._apply()
                else:
                    f.sp_speed_up_m_s[i] = max(0.1, frac) * self.params["MPC_TKO_SPEED"]
            if abs(f.pos_ned_m[i, 2] - alt_down) < self.params["NAV_MC_ALT_RAD"]:
                # the navigator's takeoff is done within NAV_MC_ALT_RAD (PX4: HOLD at ≈ 2.0 m of 2.5 m);
                # HOLD then holds the takeoff altitude (it settles at 2.5 m)
                self.user = HOLD
                self._enter(HOLD, t)
                self._hold_pos[2] = alt_down
                self._apply()
        elif self.nav == OFFBOARD:
            if self._ob_phase is None and on_ground and self.setpoint.wants_climb(f.pos_ned_m[i]):
                self._ob_phase, self._ob_phase_t = "spool", t
                self._apply()
            elif self._ob_phase == "spool" and t - self._ob_phase_t >= tm.offboard_spool_up_s:
                self._ob_phase, self._ob_phase_t = "ramp", t
                self._apply()
            elif self._ob_phase == "ramp":
                frac = (t - self._ob_phase_t) / tm.offboard_takeoff_ramp_s
                if frac >= 1.0:
                    self._ob_phase = None
                    self._apply()
                else:
                    f.sp_speed_up_m_s[i] = max(0.2, frac) * f.max_speed_up_m_s[i]
                    f.sp_speed_xy_m_s[i] = max(0.2, frac) * tm.offboard_ramp_speed_xy_m_s
        elif self.nav == RTL:
            p = f.pos_ned_m[i]
            if self._rtl_phase == "climb" and abs(p[2] - f.sp_pos_ned_m[i, 2]) < 0.5:
                self._rtl_phase = "return"
                self._apply()
            elif (
                self._rtl_phase == "return"
                and math.hypot(p[0] - self.home_ned_m[0], p[1] - self.home_ned_m[1]) < 1.0
            ):
                self._rtl_phase = "land"
                self._apply()

    # ------------------------------------------------------------------------------------------
    # internals
    def _disarm(self, t: float, why: str) -> None:
        self.armed = False
        self.disarmed_t = t
        self.mode_t = t
        self.failsafe = None
        self._failsafe_pending = False
        self._ob_phase = None
        self.statustext(mavlink2.MAV_SEVERITY_INFO, why)
        # PX4 reverts to the last requested mode that allows arming (UserModeIntention::onDisarm)
        self.nav = self.user = self.after_disarm
        self.landed_state = (
            mavlink2.MAV_LANDED_STATE_ON_GROUND
            if self.fleet.on_ground[self.i]
            else mavlink2.MAV_LANDED_STATE_IN_AIR
        )
        self._apply()

    def _hold_here(self) -> None:
        f, i = self.fleet, self.i
        self._hold_pos = f.pos_ned_m[i].copy()
        self._hold_yaw = float(f.yaw_rad[i])

    def _enter(self, mode: Mode, t: float) -> None:
        f, i = self.fleet, self.i
        prev = self.nav
        self.nav = mode
        if mode != prev:
            self.mode_t = t
        if mode != prev or mode in (HOLD, LAND):
            self._hold_here()
        self._ob_phase = None
        if self.armed and mode == TAKEOFF:
            if f.on_ground[i]:
                self._ob_phase, self._ob_phase_t = "spool", t
            elif -f.pos_ned_m[i, 2] + self.home_ned_m[2] >= self._takeoff_alt_m:
                self.statustext(mavlink2.MAV_SEVERITY_INFO, "Already higher than takeoff altitude")
                self.user = HOLD
                self.nav = HOLD
        if mode == RTL:
            self._rtl_phase = "climb"
        self._apply()

    def _apply(self) -> None:
        """Write this vehicle's setpoints into the fleet arrays for the current mode."""
        f, i = self.fleet, self.i
        nan3 = np.full(3, np.nan)
        f.sp_speed_xy_m_s[i] = np.nan
        f.sp_speed_up_m_s[i] = np.nan
        f.sp_vel_ned_m_s[i] = 0.0
        f.sp_acc_ned_m_s2[i] = np.nan
        # PX4's auto modes and HOLD shape the velocity setpoint (trajectory generator); OFFBOARD does not
        f.sp_shaped_xy[i] = self.nav != OFFBOARD
        f.sp_yaw_rate_rad_s[i] = 0.0
        f.sp_yaw_rad[i] = self._hold_yaw
        # yaw-rate limit: MPC_YAWRAUTO_MAX in auto modes, MC_YAWRATE_MAX in OFFBOARD (measured: PX4 turns
        # a 90° offboard yaw step within 1 s, faster than 60 °/s)
        f.max_yaw_rate_rad_s[i] = math.radians(
            self.params["MC_YAWRATE_MAX"] if self.nav == OFFBOARD else self.params["MPC_YAWRAUTO_MAX"]
        )
        if not self.armed:
            f.motors_on[i] = False
            f.sp_pos_ned_m[i] = nan3
            return
        f.motors_on[i] = True
        on_ground = bool(f.on_ground[i])
        hp = self._hold_pos
        if self.nav == HOLD:
            f.sp_pos_ned_m[i] = hp
            if on_ground:
                f.sp_pos_ned_m[i, 2] = f.ground_down_m
        elif self.nav == TAKEOFF:
            alt_down = self.home_ned_m[2] - self._takeoff_alt_m
            f.sp_pos_ned_m[i] = (hp[0], hp[1], f.ground_down_m if self._ob_phase == "spool" else alt_down)
            f.sp_speed_up_m_s[i] = self.params["MPC_TKO_SPEED"]
        elif self.nav == LAND or (self.nav == RTL and self._rtl_phase == "land"):
            xy = hp[:2] if self.nav == LAND else self.home_ned_m[:2]
            f.sp_pos_ned_m[i] = (xy[0], xy[1], np.nan)
            f.sp_vel_ned_m_s[i, 2] = self.params["MPC_LAND_SPEED"]
        elif self.nav == RTL:
            alt_down = min(f.pos_ned_m[i, 2], self.home_ned_m[2] - self.params["RTL_RETURN_ALT"])
            if self._rtl_phase == "climb":
                f.sp_pos_ned_m[i] = (hp[0], hp[1], alt_down)
            else:
                f.sp_pos_ned_m[i] = (self.home_ned_m[0], self.home_ned_m[1], f.sp_pos_ned_m[i, 2])
                f.sp_speed_xy_m_s[i] = self.params["MPC_XY_CRUISE"]
        elif self.nav[0] in MANUAL_MODES:
            # Position/Altitude/Manual without RC: hold xy, descend at 0.65 m/s (measured)
            f.sp_pos_ned_m[i] = (hp[0], hp[1], np.nan)
            f.sp_vel_ned_m_s[i, 2] = self.timing.descend_no_rc_m_s
        elif self.nav == OFFBOARD:
            sp = self.setpoint
            if self._ob_phase == "spool" or (on_ground and self._ob_phase is None):
                # on the ground: stay there; a climb setpoint starts spool-up + ramp in tick()
                f.sp_pos_ned_m[i] = (hp[0], hp[1], np.nan)
                f.sp_vel_ned_m_s[i, 2] = 0.0
                return
            f.sp_pos_ned_m[i] = sp.pos_ned_m
            f.sp_vel_ned_m_s[i] = np.nan_to_num(sp.vel_ned_m_s)
            if self._ob_phase == "ramp":
                f.sp_speed_xy_m_s[i] = 0.2 * self.timing.offboard_ramp_speed_xy_m_s
            else:  # the take-off ramp's slow horizontal speed is not pushed by a feed-forward
                f.sp_acc_ned_m_s2[i] = sp.acc_ned_m_s2
            if math.isfinite(sp.yaw_rad):  # angle (+ rate feed-forward; PX4: an ignored rate = 0)
                f.sp_yaw_rad[i] = sp.yaw_rad
                f.sp_yaw_rate_rad_s[i] = sp.yaw_rate_rad_s if math.isfinite(sp.yaw_rate_rad_s) else 0.0
            elif math.isfinite(sp.yaw_rate_rad_s):
                f.sp_yaw_rad[i] = np.nan
                f.sp_yaw_rate_rad_s[i] = sp.yaw_rate_rad_s
        else:
            f.sp_pos_ned_m[i] = hp

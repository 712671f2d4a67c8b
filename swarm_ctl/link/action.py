"""Flight actions: mode changes, arm/disarm, takeoff, land, return to launch, hold.

:class:`Action` is the link's action part. Every mode change is MAV_CMD_DO_SET_MODE with PX4's
double ACK settled (the last ACK inside ``ack_settle_s`` counts) and is then confirmed by a
HEARTBEAT received *after* the ACK whose ``custom_mode`` shows the mode — never by the ACK alone;
a lost ACK is forgiven when the HEARTBEAT shows the mode anyway. PX4 quirks handled here: arming
from LAND/RTL after a landing or from an OFFBOARD left over (HOLD first), arming refused for ~4 s
after boot (TEMPORARILY_REJECTED retried), the auto-disarm on the ground (takeoff re-arms), and
NAV_TAKEOFF's AMSL altitude.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.errors import LinkError
from swarm_ctl.link import codec
from swarm_ctl.link.command import CommandTimeout
from swarm_ctl.link.core import LinkCore
from swarm_ctl.wire.px4_modes import FlightMode, do_set_mode_params

log = logging.getLogger(__name__)

_ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND

#: Modes from which PX4 arms on the ground without further ado (LAND/RTL after landing and an
#: OFFBOARD left over from the last flight are refused — switch to HOLD first).
ARMABLE_MODES = frozenset({FlightMode.HOLD, FlightMode.POSITION, FlightMode.ALTCTL, FlightMode.MANUAL,
                           FlightMode.STABILIZED, FlightMode.ACRO, FlightMode.MISSION, FlightMode.TAKEOFF})


class Action:
    """The action part of ``core``'s link; ``stream_ok()`` says an offboard setpoint stream is live
    (an OFFBOARD mode is then kept when arming)."""

    def __init__(self, core: LinkCore, stream_ok: Callable[[], bool]) -> None:
        self._core = core
        self._commands = core.commands
        self._telemetry = core.telemetry
        self._stream_ok = stream_ok
        self.config = core.config
        self.name = core.name

    def _heartbeat_shows(self, pred: Callable, since_s: float) -> bool:
        """A HEARTBEAT received since ``since_s`` shows ``pred(state)``: the vehicle did what a command
        asked although its ACK was lost."""
        st = self._telemetry.state
        return (st.heartbeat_s or -math.inf) >= since_s and bool(pred(st))

    async def set_mode(self, mode: FlightMode, *, timeout_s: float | None = None) -> None:
        """MAV_CMD_DO_SET_MODE to ``mode``, confirmed by a HEARTBEAT received after the ACK.

        Raises :class:`CommandError` when refused (the last of PX4's two ACKs counts) and
        :class:`LinkTimeout` when no HEARTBEAT shows ``mode`` within ``config.mode_confirm_s``.
        A lost ACK is forgiven when the HEARTBEAT shows the mode anyway.
        """
        if not isinstance(mode, FlightMode):
            raise TypeError(f"mode must be a FlightMode, got {mode!r}")
        loop = self._core._require_loop()
        t_sent = loop.time()
        try:
            await self._commands.command_long(mavlink.MAV_CMD_DO_SET_MODE, do_set_mode_params(mode),
                                              timeout_s=timeout_s, settle_s=self.config.ack_settle_s)
        except CommandTimeout:
            if not self._heartbeat_shows(lambda s: s.mode is mode, t_sent):
                raise
            log.warning("%s: no ACK for mode %s but HEARTBEAT shows it", self.name, mode.name)
            return
        t_ack = loop.time()
        await self._telemetry.wait_for(lambda s: s.mode is mode and (s.heartbeat_s or -math.inf) >= t_ack,
                                       self.config.mode_confirm_s, f"HEARTBEAT showing {mode.name}")
        log.info("%s: mode %s", self.name, mode.name)

    async def hold(self) -> None:
        """Switch to HOLD (PX4 AUTO.LOITER), confirmed by HEARTBEAT."""
        await self.set_mode(FlightMode.HOLD)

    async def arm(self, *, timeout_s: float | None = None) -> None:
        """Arm (MAV_CMD_COMPONENT_ARM_DISARM), confirmed by HEARTBEAT.

        On the ground in a mode PX4 will not arm from (LAND/RTL after a landing, an OFFBOARD left
        over from the last flight without setpoints streaming) it switches to HOLD first.
        TEMPORARILY_REJECTED (PX4 not ready yet, ~4 s after boot) is retried with backoff until
        ``timeout_s`` (default ``config.arm_timeout_s``). PX4 disarms again after ~10 s on the
        ground (COM_DISARM_PRFLT): take off promptly.
        """
        loop = self._core._require_loop()
        deadline = loop.time() + (self.config.arm_timeout_s if timeout_s is None else timeout_s)
        st = self._telemetry.state
        if st.armed:
            return
        streaming_offboard = st.mode is FlightMode.OFFBOARD and self._stream_ok()
        if st.mode not in ARMABLE_MODES and not streaming_offboard:
            log.info("%s: in %s on the ground: switching to HOLD before arming", self.name, st.mode_name)
            await self.set_mode(FlightMode.HOLD, timeout_s=max(deadline - loop.time(), 0.1))
        t_sent = loop.time()
        while True:
            try:
                await self._commands.retry_temporarily_rejected(
                    lambda remaining: self._commands.command_long(
                        mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0),
                        timeout_s=min(remaining, self.config.command_deadline_s)),
                    deadline, "arming")
                break
            except CommandTimeout:
                if self._heartbeat_shows(lambda s: bool(s.armed), t_sent):
                    log.warning("%s: no ACK for arming but HEARTBEAT shows armed", self.name)
                    break
                if loop.time() >= deadline - self.config.ack_timeout_s:
                    raise
                log.warning("%s: no ACK for arming (a lossy link?); sending it again", self.name)
        t_ack = loop.time()
        await self._telemetry.wait_for(lambda s: bool(s.armed) and (s.heartbeat_s or -math.inf) >= t_ack,
                                       max(deadline - loop.time(), self.config.mode_confirm_s),
                                       "HEARTBEAT showing armed")
        log.info("%s: armed (PX4 disarms after ~10 s on the ground without a takeoff)", self.name)

    async def disarm(self, force: bool = False) -> None:
        """Disarm (``force`` sends param2 = 21196: disarm even in the air), confirmed by HEARTBEAT.

        PX4 then reverts to the last requested mode (often OFFBOARD); :meth:`arm` handles that.
        """
        await self._commands.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                          (0.0, codec.FORCE_ARM_DISARM_MAGIC if force else 0.0))
        t_ack = self._core.now_s()
        await self._telemetry.wait_for(lambda s: s.armed is False and (s.heartbeat_s or -math.inf) >= t_ack,
                                       self.config.mode_confirm_s, "HEARTBEAT showing disarmed")
        log.info("%s: disarmed%s", self.name, " (forced)" if force else "")

    async def takeoff(self, alt_m: float | None = None, *, timeout_s: float | None = None) -> None:
        """MAV_CMD_NAV_TAKEOFF to ``alt_m`` above home (None = PX4's MIS_TAKEOFF_ALT).

        Arms first when needed (also after PX4's auto-disarm on the ground — NAV_TAKEOFF while
        disarmed is ACCEPTED but nothing flies). PX4 wants an AMSL altitude in param7:
        ``home.alt_amsl_m + alt_m`` (home is needed). Returns once HEARTBEAT shows TAKEOFF or the
        landed state leaves ON_GROUND; wait for the altitude with ``wait_for``.
        """
        if alt_m is not None:
            alt_m = float(codec.require_finite("alt_m", alt_m))
            if alt_m <= 0:
                raise ValueError(f"alt_m must be > 0 above home, got {alt_m!r}")
            home = self._telemetry.state.home
            if home is None:
                raise LinkError(f"{self.name}: takeoff to {alt_m} m needs the home position "
                                "(wait_ready first)")
            alt_amsl_m = home.alt_amsl_m + alt_m
        else:
            alt_amsl_m = math.nan
        if not self._telemetry.state.armed:
            await self.arm(timeout_s=timeout_s)
        t_sent = self._core.now_s()
        # param1 pitch 0, param4 yaw NaN (keep heading), param5/6 NaN (here), param7 AMSL altitude
        await self._commands.command_long(mavlink.MAV_CMD_NAV_TAKEOFF,
                                          (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, alt_amsl_m),
                                          timeout_s=timeout_s)
        await self._telemetry.wait_for(
            lambda s: (s.heartbeat_s or -math.inf) >= t_sent and bool(s.armed) and (
                s.mode is FlightMode.TAKEOFF or s.landed_state not in (None, _ON_GROUND)),
            self.config.mode_confirm_s, "HEARTBEAT showing TAKEOFF / landed state leaving the ground")
        log.info("%s: taking off to %s", self.name, "MIS_TAKEOFF_ALT" if alt_m is None else f"{alt_m:.1f} m")

    async def land(self) -> None:
        """MAV_CMD_NAV_LAND here, confirmed by HEARTBEAT showing LAND."""
        await self._mode_command(mavlink.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, 0.0),
                                 (FlightMode.LAND,), "LAND")

    async def return_to_launch(self) -> None:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH, confirmed by HEARTBEAT showing RTL (or LAND near home)."""
        await self._mode_command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, (), (FlightMode.RTL, FlightMode.LAND),
                                 "RTL")

    async def _mode_command(self, command: int, params: tuple, modes: tuple[FlightMode, ...],
                            what: str) -> None:
        """A command whose effect is a mode: on a lossy link the ACK may be lost although the vehicle
        obeyed, so a HEARTBEAT showing the mode after the first send counts as the answer."""
        t_sent = self._core.now_s()
        try:
            await self._commands.command_long(command, params)
        except CommandTimeout:
            if not self._heartbeat_shows(lambda s: s.mode in modes, t_sent):
                raise
            log.warning("%s: no ACK for %s but HEARTBEAT shows it", self.name, what)
            return
        await self._confirm_modes(modes, what)

    async def _confirm_modes(self, modes: tuple[FlightMode, ...], what: str) -> None:
        t_ack = self._core.now_s()
        await self._telemetry.wait_for(lambda s: s.mode in modes and (s.heartbeat_s or -math.inf) >= t_ack,
                                       self.config.mode_confirm_s, f"HEARTBEAT showing {what}")
        log.info("%s: mode %s", self.name, self._telemetry.state.mode_name)

"""Offboard control: the velocity setpoint stream and the checked switch to OFFBOARD.

:class:`Offboard` is the link's offboard part. :meth:`Offboard.send_velocity_ned` sends one
SET_POSITION_TARGET_LOCAL_NED (type_mask 0x05C7, NaN/inf refused before anything is sent — PX4
#7313) and keeps the stream's history; :meth:`Offboard.start` refuses (:class:`SetpointStreamError`)
unless that stream has run for ``offboard_min_stream_s`` at more than ``offboard_min_rate_hz`` —
PX4's offboard contract — and retries TEMPORARILY_REJECTED and a missing HEARTBEAT confirmation
until ``offboard_timeout_s``.
"""

from __future__ import annotations

import collections
import logging

from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.errors import CommandError, LinkError, LinkTimeout
from swarm_ctl.link import codec
from swarm_ctl.link.action import Action
from swarm_ctl.link.command import CommandTimeout
from swarm_ctl.link.core import LinkCore
from swarm_ctl.wire.px4_modes import FlightMode

log = logging.getLogger(__name__)

_TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED


class SetpointStreamError(LinkError):
    """OFFBOARD requested without a setpoint stream PX4 would accept (> 2 Hz for ≥ 1 s)."""


class Offboard:
    """The offboard part of ``core``'s link (``action`` switches the mode)."""

    def __init__(self, core: LinkCore, action: Action) -> None:
        self._core = core
        self._action = action
        self.config = core.config
        self.name = core.name
        self._sp_times: collections.deque[float] = collections.deque(maxlen=256)
        self._sp_run_start: float | None = None

    def send_velocity_ned(self, vel_ned_m_s, yaw_rate_rad_s: float, yaw_rad: float | None = None,
                          accel_ne_m_s2=None) -> None:
        """Send one SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED, type_mask 0x05C7; with
        ``yaw_rad`` 0x01C7: the yaw angle is the setpoint and the rate its feed-forward; with
        ``accel_ne_m_s2`` (north, east m/s²) the AX/AY bits cleared: PX4's acceleration feed-forward).

        ``vel_ned_m_s`` (north, east, down) m/s, ``yaw_rate_rad_s`` rad/s, ``yaw_rad`` rad from north.
        NaN/inf raise ``ValueError`` before anything is sent. Stream at > 2 Hz (10–20 Hz typical) while
        in OFFBOARD: PX4 fails safe ~1 s after the last setpoint.
        """
        core = self._core
        core._check_fault()
        msg = codec.velocity_ned_setpoint(vel_ned_m_s, yaw_rate_rad_s, target_system=core.target_system,
                                          target_component=core.autopilot_component_id,
                                          time_boot_ms=core._own_time_ms(), yaw_rad=yaw_rad,
                                          accel_ne_m_s2=accel_ne_m_s2)
        core._send(msg)
        now = core.now_s()
        if self._sp_times and now - self._sp_times[-1] > 1.0 / self.config.offboard_min_rate_hz:
            self._sp_run_start = now
        if self._sp_run_start is None:
            self._sp_run_start = now
        self._sp_times.append(now)

    def setpoint_stream_ok(self) -> bool:
        """Setpoints have been streaming for ≥ ``offboard_min_stream_s`` at > ``offboard_min_rate_hz``."""
        return self._stream_problem() is None

    async def start(self, *, timeout_s: float | None = None) -> None:
        """Switch to OFFBOARD; the caller must already stream setpoints (:meth:`send_velocity_ned`).

        Refuses (:class:`SetpointStreamError`) unless setpoints have been sent for at least
        ``config.offboard_min_stream_s`` at more than ``config.offboard_min_rate_hz``. Retries
        TEMPORARILY_REJECTED with backoff (re-checking the stream) until ``timeout_s``
        (default ``config.offboard_timeout_s``); success = HEARTBEAT shows OFFBOARD.
        """
        self._require_stream()
        loop = self._core._require_loop()
        deadline = loop.time() + (self.config.offboard_timeout_s if timeout_s is None else timeout_s)

        async def attempt(remaining: float) -> None:
            self._require_stream()
            try:
                await self._action.set_mode(FlightMode.OFFBOARD,
                                            timeout_s=min(remaining, self.config.command_deadline_s))
            except LinkTimeout as exc:
                # ACCEPTED but no HEARTBEAT in OFFBOARD (multi-vehicle races): try again if time remains
                if isinstance(exc, CommandTimeout) or deadline - loop.time() <= self.config.mode_confirm_s:
                    raise
                log.warning("%s: OFFBOARD not confirmed (%s), retrying", self.name, exc)
                raise CommandError(mavlink.MAV_CMD_DO_SET_MODE, _TEMP_REJECTED, str(exc)) from exc

        await self._core.commands.retry_temporarily_rejected(attempt, deadline, "OFFBOARD")

    def _stream_problem(self) -> str | None:
        cfg = self.config
        if not self._sp_times or self._sp_run_start is None:
            return "no setpoints sent yet"
        now = self._core.now_s()
        max_gap = 1.0 / cfg.offboard_min_rate_hz
        if now - self._sp_times[-1] > max_gap:
            return f"last setpoint {now - self._sp_times[-1]:.2f} s ago (stream stopped)"
        if now - self._sp_run_start < cfg.offboard_min_stream_s:
            return f"setpoints streamed for {now - self._sp_run_start:.2f} s only"
        window = cfg.offboard_min_stream_s
        n = sum(1 for t in self._sp_times if t >= now - window)
        if n / window <= cfg.offboard_min_rate_hz:
            return f"setpoint rate {n / window:.1f} Hz"
        return None

    def _require_stream(self) -> None:
        problem = self._stream_problem()
        if problem is not None:
            raise SetpointStreamError(
                f"{self.name}: OFFBOARD needs setpoints streaming for >= "
                f"{self.config.offboard_min_stream_s} s "
                f"at > {self.config.offboard_min_rate_hz} Hz before the switch: {problem}")

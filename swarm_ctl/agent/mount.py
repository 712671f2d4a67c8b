"""The camera mount of one vehicle (I/O side of :mod:`swarm_ctl.control.mount`).

* :meth:`CameraMount.detect` resolves ``camera.mount: auto``: it asks for GIMBAL_MANAGER_INFORMATION
  and waits up to ``camera.mount_detect_s`` (vehicle s) for it or for GIMBAL_DEVICE_ATTITUDE_STATUS;
  a gimbal heard → ``gimbal`` (then it takes primary control of PX4's gimbal manager with
  MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE — PX4 ignores GIMBAL_MANAGER_SET_PITCHYAW from a component not
  in control), else ``fixed``. One log line says which and why.
* :meth:`CameraMount.pose` is the camera's earth (yaw, pitch) from *measurements* only (fixed: the
  heading and the configured pitch; gimbal: the gimbal's attitude status, if fresh) or None — a
  commanded angle is never taken as the state.
* :meth:`CameraMount.command` sends the gimbal's pitch setpoint as GIMBAL_MANAGER_SET_ATTITUDE (gimbal
  mount only; yaw 0 relative to the heading; on change and at least every 0.5 s, since the gimbal
  manager holds its last setpoint). Real PX4 ignores GIMBAL_MANAGER_SET_PITCHYAW.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math

from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.config import CameraConfig, LimitsConfig
from swarm_ctl.control.mount import MountKind, MountModel, gimbal_pitch_target, resolve_auto
from swarm_ctl.control.yaw import IntegratedYaw, heading_follow_rate
from swarm_ctl.errors import CommandError, LinkTimeout

log = logging.getLogger(__name__)

#: Messages that announce a gimbal (device attitude, or the manager's description).
GIMBAL_MESSAGES = ("GIMBAL_DEVICE_ATTITUDE_STATUS", "GIMBAL_MANAGER_INFORMATION")
#: A measured gimbal attitude older than this (vehicle s) is not used (PX4 streams it at ≥ 10 Hz; the
#: margin covers a loaded machine's delivery gaps, as failsafe.link_lost_s does for the link).
GIMBAL_STALE_S = 1.5
#: A new gimbal pitch setpoint is sent when it moved by more than this (else every GIMBAL_RESEND_S).
GIMBAL_RESEND_RAD = math.radians(0.05)
GIMBAL_RESEND_S = 0.5
#: camera.gimbal_yaw_lock: the earth-frame yaw setpoint stays within this of the measured camera yaw.
GIMBAL_YAW_MAX_LEAD_RAD = math.radians(10.0)
#: GIMBAL_MANAGER_INFORMATION cap_flags that camera.gimbal_yaw_lock needs (PX4's manager passes its
#: device's on; it does not set SUPPORTS_YAW_IN_EARTH_FRAME, but converts an earth-frame yaw itself).
_YAW_LOCK_CAPS = (mavlink2.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_AXIS
                  | mavlink2.GIMBAL_MANAGER_CAP_FLAGS_HAS_YAW_LOCK)
#: camera.gimbal_yaw_lock: gain (1/s) with which the heading follows the locked camera yaw.
GIMBAL_YAW_FOLLOW_GAIN_1_S = 1.0


class CameraMount:
    """Mount of one vehicle's camera: resolution of ``auto``, measured pose, gimbal output."""

    def __init__(self, cfg: CameraConfig, limits: LimitsConfig, link, clock, name: str) -> None:
        self.cfg = cfg
        self.limits = limits
        self.link = link
        self.clock = clock
        self.name = name
        self.model: MountModel | None = None
        if cfg.mount != "auto":
            self.model = MountModel(cfg.mount, cfg.pitch_rad)
        self.reason = "configured" if self.model is not None else "waiting for the vehicle's gimbal"
        self._heard = asyncio.Event()
        self._remove: list = []
        self._warned_stale = False
        self._sent = (math.inf, -math.inf)  # (pitch sent, vehicle time)
        self.pitch_cmd_rad = cfg.pitch_rad  # last commanded gimbal pitch (output only, never the state)
        self._integrating = False  # pitch_cmd_rad holds a target to integrate from
        self._yaw_sp = IntegratedYaw(GIMBAL_YAW_MAX_LEAD_RAD)  # camera.gimbal_yaw_lock: earth-frame yaw
        #: the gimbal manager's cap_flags allow an earth-frame yaw lock (None: not announced yet)
        self.yaw_lock_capable: bool | None = None

    # ---- resolution ------------------------------------------------------------------------------
    @property
    def kind(self) -> MountKind | None:
        return None if self.model is None else self.model.kind

    @property
    def fixed_camera(self) -> bool:
        return self.model is not None and self.model.fixed_camera

    def attach(self) -> None:
        """Listen for the vehicle's gimbal messages (call once the link is up)."""
        for m in GIMBAL_MESSAGES:
            self._remove.append(self.link.add_message_callback(m, self._on_gimbal))

    def _on_gimbal(self, msg) -> None:
        if msg.get_type() == "GIMBAL_MANAGER_INFORMATION":
            caps = int(msg.cap_flags)
            yaw_lock = _YAW_LOCK_CAPS & caps == _YAW_LOCK_CAPS
            if self.cfg.gimbal_yaw_lock and self.yaw_lock_capable is not False and not yaw_lock:
                log.warning("%s: the gimbal has no earth-frame yaw lock (cap_flags 0x%x): "
                            "camera.gimbal_yaw_lock is not used, the camera turns with the heading",
                            self.name, caps)
            self.yaw_lock_capable = yaw_lock
        if not self._heard.is_set():
            self._heard.set()
            if self.kind == "fixed" and self.cfg.mount == "fixed":
                log.warning("%s: the vehicle reports a gimbal (%s) but camera.mount is fixed: its "
                            "attitude is ignored", self.name, msg.get_type())

    def close(self) -> None:
        for remove in self._remove:
            remove()
        self._remove.clear()

    async def detect(self) -> MountKind:
        """Resolve the mount (see the module doc) and, for a gimbal, take control of its manager."""
        if self.model is None:
            with contextlib.suppress(CommandError, LinkTimeout):
                await self.link.request_message("GIMBAL_MANAGER_INFORMATION")
            wait_s = self.cfg.mount_detect_s
            t0 = self.clock.now()
            with contextlib.suppress(TimeoutError):
                while resolve_auto(self._heard.is_set(), self.clock.now() - t0, wait_s) is None:
                    left = (wait_s - (self.clock.now() - t0)) / max(self.clock.speed, 1e-6)
                    async with asyncio.timeout(max(left, 0.01)):
                        await self._heard.wait()
            kind = resolve_auto(self._heard.is_set(), self.clock.now() - t0, wait_s) or "fixed"
            self.model = MountModel(kind, self.cfg.pitch_rad)
            self.reason = ("gimbal announced by the vehicle" if kind == "gimbal"
                           else f"no gimbal message within {wait_s:g} s")
        log.info("%s: camera mount %s (%s)%s", self.name, self.kind, self.reason,
                 f", pitch {self.cfg.pitch_deg:g}°" if self.fixed_camera else "")
        if self.kind == "gimbal":
            try:
                # param1/2: primary control sysid/compid = us; 3/4: secondary unchanged (-1); 7: all gimbals
                me = (float(self.link.own_system_id), float(self.link.own_component_id))
                await self.link.command_long(mavlink2.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
                                             (*me, -1.0, -1.0, math.nan, math.nan, 0.0), timeout_s=2.0)
            except (CommandError, LinkTimeout) as exc:
                log.warning("%s: gimbal manager configure not accepted: %s", self.name, exc)
        return self.kind  # type: ignore[return-value]

    # ---- state -----------------------------------------------------------------------------------
    def pose(self) -> tuple[float, float] | None:
        """Camera earth (yaw, pitch) from measurements now, or None (mount unresolved, attitude stale)."""
        if self.model is None:
            return None
        st = self.link.state
        if self.model.fixed_camera:
            return self.model.camera_pose(st.yaw_rad, None, None)
        age = st.age_s("gimbal_pitch_rad", self.link.now_s()) * max(self.clock.speed, 1e-6)
        if age > GIMBAL_STALE_S:
            if not self._warned_stale and math.isfinite(age):
                log.warning("%s: gimbal attitude %.1f s old: camera pose unknown (hovering)", self.name, age)
            self._warned_stale = True
            return None
        self._warned_stale = False
        return self.model.camera_pose(st.yaw_rad, st.gimbal_yaw_rad, st.gimbal_pitch_rad)

    @property
    def yaw_locked(self) -> bool:
        """A gimbal holding the camera's earth-frame yaw (``camera.gimbal_yaw_lock``)."""
        return self.kind == "gimbal" and self.cfg.gimbal_yaw_lock and self.yaw_lock_capable is not False

    def vehicle_yaw_rate(self, yaw_rate_rad_s: float, camera_yaw_rad: float, vehicle_yaw_rad: float) -> float:
        """Yaw-locked gimbal: the heading follows the camera
        (:func:`swarm_ctl.control.yaw.heading_follow_rate`, k = :data:`GIMBAL_YAW_FOLLOW_GAIN_1_S`),
        within the yaw-rate limit."""
        return float(heading_follow_rate(yaw_rate_rad_s, camera_yaw_rad, vehicle_yaw_rad,
                                         GIMBAL_YAW_FOLLOW_GAIN_1_S, self.limits.max_yaw_rate_rad_s))

    # ---- output ----------------------------------------------------------------------------------
    def command(self, t_s: float, pitch_rad: float, pitch_rate_rad_s: float, dt_s: float,
                yaw_rad: float | None = None, yaw_rate_rad_s: float = 0.0) -> None:
        """Gimbal mount: pitch target one step ahead (and the rate) to the gimbal manager; with
        ``camera.gimbal_yaw_lock`` also the earth-frame yaw, the camera's measured yaw ``yaw_rad``
        advanced by the commanded yaw rate (:func:`swarm_ctl.control.yaw.yaw_setpoint_step`)."""
        if self.kind != "gimbal":
            return
        lim = self.limits
        pmin, pmax = math.radians(lim.gimbal_pitch_min_deg), math.radians(lim.gimbal_pitch_max_deg)
        prev = self.pitch_cmd_rad if self.cfg.gimbal_pitch_integrate and self._integrating else None
        self.pitch_cmd_rad = gimbal_pitch_target(pitch_rad, pitch_rate_rad_s, dt_s, pmin, pmax, prev)
        self._integrating = True
        if self.yaw_locked and yaw_rad is not None and math.isfinite(yaw_rate_rad_s):
            yaw_sent = self._yaw_sp.step(t_s, yaw_rad, yaw_rate_rad_s, dt_s)
            with contextlib.suppress(ValueError):  # every tick: the yaw is the fast axis here
                self.link.send_gimbal_attitude(self.pitch_cmd_rad, yaw_sent, pitch_rate_rad_s,
                                               yaw_in_earth_frame=True)
                self._sent = (self.pitch_cmd_rad, t_s)
            return
        moved = abs(self.pitch_cmd_rad - self._sent[0]) > GIMBAL_RESEND_RAD
        if moved or t_s - self._sent[1] >= GIMBAL_RESEND_S:
            with contextlib.suppress(ValueError):
                # GIMBAL_MANAGER_SET_ATTITUDE: real PX4 ignores GIMBAL_MANAGER_SET_PITCHYAW (287)
                self.link.send_gimbal_attitude(self.pitch_cmd_rad, 0.0, pitch_rate_rad_s)
                self._sent = (self.pitch_cmd_rad, t_s)

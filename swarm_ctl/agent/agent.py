"""One vehicle's agent: lifecycle, detections → estimate → command → setpoints, swarm bus, failsafes.

Lifecycle (:meth:`VehicleAgent.run`, one ``asyncio.TaskGroup`` per vehicle — a failing task
cancels its siblings, and :meth:`run` raises the first error)::

    connect (link up, HEARTBEAT + local position + home; deadline deadlines.connect_s + position_s)
      → arm → take off to the mission altitude (or accept an already-airborne vehicle)
      → stream setpoints (hover) for deadlines.offboard_prestream_s → OFFBOARD (retried with backoff,
        confirmed from HEARTBEAT by the link) → track
      → on stop / failsafe END: stop streaming and leave OFFBOARD with the end action
        (land | rtl | hold) → wait for landed + disarmed (or HOLD) → done.

Control tick (1/Δt of *vehicle* time, :func:`~swarm_ctl.agent.clock.rate_loop`; a new detection
triggers the tick at once when at least ``0.8·Δt`` has passed since the last one, so the
detection → setpoint latency is a few ms instead of up to Δt; the loop re-anchors its deadlines on
that tick, keeping the rate at ≈ 1/Δt and never drifting):

1. predict the UKF to now; fuse fresh neighbour estimates by covariance intersection
   (``TargetUKF.fuse``) — CI is consistent for *unknown* cross-correlation, which is exactly the
   situation of estimates built partly from shared information, so repeated exchange never makes
   the filter over-confident (a plain Kalman fusion of the same estimates would double count);
2. the failsafe machine decides the mode (track / search / hold / orbit / link lost / end);
3. the core's ``compute_command`` (IBVS + swarm + saturation) from the freshest detection (or the
   estimate's projection) and the neighbours within γ; search = slow yaw sweep; target lost =
   hold or orbit the last estimate, camera pointed at it;
4. the safety layer (separation, geofence, saturation) → SET_POSITION_TARGET_LOCAL_NED
   (velocity + yaw rate, type_mask 0x05C7) and GIMBAL_MANAGER_SET_PITCHYAW (pitch, pitch rate);
5. one step-log line, one swarm-bus publication (at ``bus.rate_hz``).
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import math
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.agent.clock import LoopStats, VehicleClock
from swarm_ctl.agent.detector import (
    Detection,
    FrameHub,
    detection_from_boxes,
    detection_from_tracking_status,
    load_detector,
)
from swarm_ctl.agent.peers import BusHub, Home, LocalGeodetic, OwnState, SwarmBus
from swarm_ctl.agent.safety import (
    Decision,
    FailsafeMachine,
    Mode,
    SafetyInputs,
    orbit_velocity,
    safe_velocity,
)
from swarm_ctl.agent.steplog import StepLogger
from swarm_ctl.config import MissionConfig, VehicleEndpointConfig
from swarm_ctl.control.ibvs import acquisition_rates, altitude_hold_velocity, compute_command
from swarm_ctl.errors import CommandError, LinkError, LinkTimeout, SwarmCtlError
from swarm_ctl.estimation.target_ukf import CameraObservation, TargetEstimate, TargetUKF
from swarm_ctl.geometry.frames import rot_ned_from_camera
from swarm_ctl.link.mavsdk_link import open_vehicle_link
from swarm_ctl.link.vehicle_link import LinkConfig, SetpointStreamError

log = logging.getLogger(__name__)

#: Yaw rate of the search pattern (slow sweep) and the gimbal pitch while searching.
SEARCH_YAW_RATE_RAD_S = math.radians(15.0)
SEARCH_GIMBAL_PITCH_RAD = math.radians(-35.0)
#: Neighbour-estimate fusion budget: each neighbour at most every FUSE_PERIOD_S (vehicle s), and at
#: most FUSE_MAX_PER_TICK fusions per control tick (20 agents × 19 neighbours would otherwise cost
#: 19 covariance intersections per tick and agent).
#: While the own camera sees the target, only neighbours that see it too are fused, and slower.
FUSE_PERIOD_S = 0.5
FUSE_PERIOD_OWN_FRESH_S = 2.0
FUSE_MAX_PER_TICK = 1
#: While the own camera sees the target (10 Hz own updates), at most one fusion per this many vehicle
#: seconds in total, whatever the swarm size (a covariance intersection costs ≈ 0.4 ms: with 19
#: neighbours every 2 s it ran on ~90 % of the ticks). 3 vehicles (2 neighbours every 2 s) are not
#: affected.
FUSE_INTERVAL_OWN_FRESH_S = 1.0
#: A new gimbal pitch setpoint is sent when it moved by more than this (else every 0.5 s).
GIMBAL_RESEND_RAD = math.radians(0.05)
#: Where the renderer sends frames by default (sim_bridge.render; PX4 SITL's video port).
DEFAULT_FRAME_URL = "udp://127.0.0.1:5600"
#: A detection is used as the IBVS feature while younger than this many control periods.
DETECTION_FRESH_PERIODS = 1.5
#: Window (wall s) of the ``recent`` control-loop timing in ``mission status``.
RECENT_WINDOW_S = 10.0
#: Streams PX4 sends on the offboard link that nothing in the agent reads; stopped at start-up with
#: SET_MESSAGE_INTERVAL(-1) (PX4: interval < 0 = stop, mavlink_receiver.cpp set_message_interval),
#: pymavlink backend only (MAVSDK's own plugins may want them).
UNUSED_STREAMS = ("ATTITUDE_QUATERNION", "ALTITUDE", "GPS_RAW_INT", "GIMBAL_MANAGER_STATUS")


class AgentError(SwarmCtlError):
    """The agent could not fly its vehicle (names the vehicle, the phase and why)."""


class Phase(enum.Enum):
    INIT = "init"
    CONNECTING = "connecting"
    ARMING = "arming"
    TAKEOFF = "takeoff"
    PRESTREAM = "prestream"
    OFFBOARD = "offboard"
    TRACKING = "tracking"
    STOPPING = "stopping"
    LANDED = "landed"
    HOLDING = "holding"
    RTL = "rtl"
    FAILED = "failed"


#: HEARTBEAT.custom_mode on the swarm bus = index of the phase.
PHASE_CODES = {p: i for i, p in enumerate(Phase)}


@dataclass(slots=True)
class AgentStats:
    setpoints: int = 0
    detections: int = 0
    detection_triggered_ticks: int = 0
    fused: int = 0
    compute_s_total: float = 0.0
    latency_s: list[float] | None = None  # detection receipt → setpoint sent (wall s), if recording


class VehicleAgent:
    """The agent of one vehicle. ``await run()``; ``request_stop()`` from anywhere in the loop."""

    def __init__(self, cfg: MissionConfig, vehicle: VehicleEndpointConfig, *,
                 link_config: LinkConfig | None = None, record_latency: bool = False,
                 step_log: bool = True, frame_hub: FrameHub | None = None,
                 bus_hub: BusHub | None = None, tick_phase: float = 0.0) -> None:
        self.cfg = cfg
        self.vehicle = vehicle
        self.name = vehicle.label
        self.core = cfg.core()
        self.camera = self.core.camera.model()
        self.dt_s = cfg.control.dt_s
        self.clock = VehicleClock()
        link_cfg = link_config or LinkConfig(link_timeout_s=cfg.failsafe.link_lost_s)
        self.link = open_vehicle_link(vehicle.url, vehicle.system_id, backend=cfg.link, name=self.name,
                                      config=link_cfg)
        self.bus = SwarmBus(cfg.bus, vehicle.system_id, cfg.bus_stale_after_s, self.clock, hub=bus_hub)
        self.failsafe = FailsafeMachine(cfg.failsafe, cfg.end_action, self.name)
        self.phase = Phase.INIT
        self.error: str | None = None
        self.end_result: str | None = None
        self.decision = Decision(Mode.SEARCH)
        self.loop_stats = LoopStats()
        self.stats = AgentStats(latency_s=[] if record_latency else None)
        self._ukf: TargetUKF | None = None
        self._home: Home | None = None
        self._home_d_m = 0.0
        self._stop = asyncio.Event()
        self._stopped = asyncio.Event()
        self._trigger = asyncio.Event()
        self._last_detection: Detection | None = None
        self._last_detection_wall: float | None = None
        self._last_detection_mono: float | None = None
        self._last_detection_any_t: float | None = None  # own or shared (vehicle time)
        self._pending_obs: list[CameraObservation] = []
        self._fused_t: dict[int, float] = {}
        self._last_fuse_t = -math.inf
        self._prev_cmd = np.zeros(3)
        self._gimbal_pitch_cmd = SEARCH_GIMBAL_PITCH_RAD
        self._gimbal_sent = (math.inf, -math.inf)  # (pitch sent, vehicle time)
        self._last_tick_t: float | None = None
        self._last_e: dict[str, float | None] = {"e_x": None, "e_y": None, "e_z": None, "e_a": None}
        self._neighbour_ids: list[int] = []
        self._steplog: StepLogger | None = None
        self._step_log_enabled = step_log
        self._last_publish_t = -math.inf
        self._remove_cbs: list = []
        self._last_tick_error = ""
        self._last_tick_error_t = -math.inf
        self._late: deque[float] = deque(maxlen=2000)  # wall s a scheduled tick ran after its deadline
        # (monotonic s, kind, value) per tick for the recent-window summary: kind "late" = a scheduled
        # tick's lateness (wall s), "trig" = detection receipt -> triggered tick start (wall s),
        # "missed" = deadlines skipped
        self._recent: deque[tuple[float, str, float]] = deque(maxlen=4000)
        self.tick_phase = min(max(float(tick_phase), 0.0), 1.0)
        self.frame_hub = frame_hub
        self._own_hub: FrameHub | None = None

    # ---- public API --------------------------------------------------------------------------
    def request_stop(self, reason: str = "mission stop") -> None:
        if not self._stop.is_set():
            log.info("%s: stop requested (%s)", self.name, reason)
            self._stop_reason = reason
            self._stop.set()
            self._trigger.set()

    @property
    def finished(self) -> bool:
        return self._stopped.is_set()

    def status(self) -> dict[str, Any]:
        """A JSON-ready snapshot for ``mission status``."""
        st = self.link.state
        try:
            alive = self.link.link_alive
        except LinkError:
            alive = False
        link = "ok" if alive else ("never" if st.heartbeat_s is None else "lost")
        est = None
        if self._ukf is not None and self._ukf.initialised:
            est = {"pos_ned_m": _r(self._ukf.pos_ned_m), "vel_ned_m_s": _r(self._ukf.vel_ned_m_s),
                   "cov_trace": round(float(self._ukf.trace_P), 3)}
        return {
            "name": self.name, "system_id": self.vehicle.system_id, "url": self.vehicle.url,
            "phase": self.phase.value, "control_mode": self.decision.mode.value, "link": link,
            "flight_mode": st.mode_name, "armed": st.armed, "landed_state": st.landed_state,
            "pos_ned_m": None if st.pos_ned_m is None else _r(st.pos_ned_m),
            "altitude_m": None if st.altitude_above_home_m is None else round(st.altitude_above_home_m, 2),
            "battery_pct": st.battery_remaining_pct, "e_a": self._last_e["e_a"],
            "neighbours": list(self._neighbour_ids), "target": est,
            "failsafe_events": self.failsafe.history[-5:], "error": self.error, "end_result": self.end_result,
            "setpoints": self.stats.setpoints, "detections": self.stats.detections,
            "loop": self.loop_summary(),
        }

    def loop_summary(self, recent_s: float = RECENT_WINDOW_S) -> dict[str, Any]:
        """Control-loop timing: ticks, skipped deadlines, lateness of scheduled ticks (wall ms) since
        the start, and the same over the last ``recent_s`` wall seconds (``recent``: steady state,
        without the start-up), with the delay from a detection's receipt to the tick it triggered."""
        late = np.array(self._late) * 1e3 if self._late else np.zeros(1)
        since = time.monotonic() - recent_s
        rec = [(k, v) for t, k, v in self._recent if t >= since]
        r_late = [1e3 * v for k, v in rec if k == "late"]
        r_trig = [1e3 * v for k, v in rec if k == "trig"]

        def pct(xs: list[float], q: float) -> float | None:
            return round(float(np.percentile(xs, q)), 3) if xs else None

        return {"ticks": self.loop_stats.ticks, "missed": self.loop_stats.missed,
                "detection_triggered": self.stats.detection_triggered_ticks,
                "late_ms_p50": round(float(np.percentile(late, 50)), 3),
                "late_ms_p99": round(float(np.percentile(late, 99)), 3),
                "late_ms_max": round(float(late.max()), 3),
                "compute_ms_mean": round(1e3 * self.stats.compute_s_total / max(self.loop_stats.ticks, 1), 3),
                "recent": {"window_s": recent_s, "ticks": sum(1 for k, _ in rec if k != "missed"),
                           "scheduled": len(r_late), "triggered": len(r_trig),
                           "missed": int(sum(v for k, v in rec if k == "missed")),
                           "late_ms_p50": pct(r_late, 50), "late_ms_p99": pct(r_late, 99),
                           "late_ms_max": round(max(r_late), 3) if r_late else None,
                           "trigger_delay_ms_p50": pct(r_trig, 50), "trigger_delay_ms_p99": pct(r_trig, 99),
                           "trigger_delay_ms_max": round(max(r_trig), 3) if r_trig else None}}

    # ---- lifecycle ---------------------------------------------------------------------------
    async def run(self) -> None:
        """Fly the whole lifecycle; returns after the end action, raises :class:`AgentError`."""
        try:
            try:
                await self._run()
            except BaseExceptionGroup as group:
                raise _first_error(group) from None
        except Exception as exc:  # any failure: try to leave the vehicle safe, then report it
            flying = self.phase in (Phase.PRESTREAM, Phase.OFFBOARD, Phase.TRACKING, Phase.TAKEOFF)
            expected = isinstance(exc, (LinkError, AgentError, OSError))
            text = str(exc) if expected else f"internal error: {exc!r}"
            if not expected:
                log.exception("%s: unexpected failure", self.name)
            err = exc if isinstance(exc, AgentError) else AgentError(
                text if text.startswith(self.name) else f"{self.name}: {text}")
            self.error = str(err)
            if flying:
                await self._failure_end_action()
            self.phase = Phase.FAILED
            raise err from None
        finally:
            for remove in self._remove_cbs:
                remove()
            self.bus.close()
            if self._own_hub is not None:
                self._own_hub.close()
            if self._steplog is not None:
                self._steplog.close()
            with contextlib.suppress(Exception):
                await self.link.close()
            self._stopped.set()

    async def _failure_end_action(self) -> None:
        """After a failure in flight: best effort to leave OFFBOARD with the end action (bounded)."""
        try:
            if self.link.fault is None and self.link.link_alive and self.link.state.armed:
                log.warning("%s: failure in flight: trying the end action (%s)", self.name,
                            self.cfg.end_action)
                async with asyncio.timeout(min(self.cfg.deadlines.stop_s, 30.0)):
                    await self._end()
        except (SwarmCtlError, TimeoutError, OSError) as exc:
            log.error("%s: end action after the failure did not complete: %s", self.name, exc)

    async def _run(self) -> None:
        d = self.cfg.deadlines
        self.phase = Phase.CONNECTING
        try:
            await self.link.start()
        except (LinkError, OSError) as exc:
            raise AgentError(f"{self.name}: cannot open {self.vehicle.url}: {exc}") from None
        self._remove_cbs.append(self.link.add_message_callback("LOCAL_POSITION_NED", self._on_time))
        try:
            st = await self._until_stopped(self.link.wait_ready(d.connect_s + d.position_s))
        except LinkTimeout as exc:
            raise AgentError(f"{self.name}: no usable vehicle on {self.vehicle.url} (system id "
                             f"{self.vehicle.system_id}) within {d.connect_s + d.position_s:.0f} s: "
                             f"{exc}") from None
        if st is None:  # stopped while connecting
            if self.link.state.armed is False:
                self.phase, self.end_result = Phase.LANDED, "landed"
            else:
                self.error = f"{self.name}: stopped before the vehicle was ready (not connected)"
            return
        home = st.home
        # the bus needs the geodetic point of the *local-frame origin*; HOME_POSITION gives the home's
        # geodetic position and its position (x, y, z) in the local frame, which need not be 0
        # (a vehicle that booted elsewhere, an emulator sharing one world frame)
        lat0, lon0, alt0 = LocalGeodetic.about(Home(home.lat_deg, home.lon_deg, home.alt_amsl_m)).to_geodetic(
            -np.asarray(home.pos_ned_m, float))
        self._home = Home(lat0, lon0, alt0)
        self._home_d_m = float(home.pos_ned_m[2])
        self.bus.home = self._home
        self._setup_estimator()
        await self.bus.open()
        if self.cfg.detection.source == "tracking_status":
            self._remove_cbs.append(self.link.add_message_callback(
                "CAMERA_TRACKING_IMAGE_STATUS", self._on_tracking_status,
                component=self.cfg.detection.camera_component_id))
        if self.cfg.detection.source == "image":
            await self._setup_frames()
        if self._step_log_enabled:
            self._steplog = StepLogger(Path(self.cfg.log_dir) / f"{self.name}.jsonl")
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._request_streams(), name=f"{self.name}-streams")
            tg.create_task(self._flight(tg), name=f"{self.name}-flight")

    async def _until_stopped(self, coro):
        """Run ``coro`` unless a stop comes first (then None)."""
        task = asyncio.ensure_future(coro)
        stop = asyncio.ensure_future(self._stop.wait())
        try:
            done, _ = await asyncio.wait({task, stop}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            stop.cancel()
        if task in done:
            return task.result()
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError, SwarmCtlError):
            await task
        return None

    async def _request_streams(self) -> None:
        """Best effort: take primary control of the gimbal manager (PX4 ignores
        GIMBAL_MANAGER_SET_PITCHYAW from a component not in control) and ask for the telemetry rates
        the control loop wants (PX4 may refuse some)."""
        try:
            # param1/2: primary control sysid/compid = us; 3/4: secondary unchanged (-1); 7: all gimbals
            await self.link.command_long(mavlink2.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
                                         (float(self.link.own_system_id), float(self.link.own_component_id),
                                          -1.0, -1.0, math.nan, math.nan, 0.0), timeout_s=2.0)
        except (CommandError, LinkTimeout) as exc:
            log.debug("%s: gimbal manager configure not accepted: %s", self.name, exc)
        rate = self.cfg.telemetry_rate_hz
        # the control loop uses local position + attitude; nothing in the agent reads
        # GLOBAL_POSITION_INT (the bus converts the local position): 1 Hz keeps the mirror's lat/lon alive
        wanted = [("LOCAL_POSITION_NED", rate), ("ATTITUDE", rate), ("GLOBAL_POSITION_INT", 1.0)]
        if self.link.backend == "pymavlink":
            wanted += [(m, 0.0) for m in UNUSED_STREAMS]
        for msg, hz in wanted:
            try:
                await self.link.set_message_interval(msg, hz)
            except (CommandError, LinkTimeout) as exc:
                log.debug("%s: %s at %g Hz not set: %s", self.name, msg, hz, exc)

    async def _flight(self, tg: asyncio.TaskGroup) -> None:
        d = self.cfg.deadlines
        alt = self.cfg.mission_altitude_m
        st = self.link.state
        airborne = bool(st.armed) and st.on_ground is False and (st.altitude_above_home_m or 0.0) > 1.0
        if airborne and self.cfg.accept_airborne:
            log.info("%s: already airborne at %.1f m: skipping arm / take-off", self.name,
                     st.altitude_above_home_m)
        elif not self._stop.is_set():
            self.phase = Phase.ARMING
            try:
                await self._until_stopped(self.link.arm(timeout_s=d.arm_s))
                if self._stop.is_set():
                    return await self._end()
                self.phase = Phase.TAKEOFF
                await self._until_stopped(self.link.takeoff(alt, timeout_s=d.arm_s))
                if self._stop.is_set():
                    return await self._end()
                reached = await self._until_stopped(self.link.wait_for(
                    lambda s: (s.altitude_above_home_m or 0.0) >= 0.9 * alt, d.takeoff_s,
                    f"altitude {0.9 * alt:.1f} m"))
            except CommandError as exc:
                raise AgentError(f"{self.name}: {self.phase.value} failed: {exc}") from None
            except LinkTimeout as exc:
                raise AgentError(f"{self.name}: {self.phase.value} did not complete: {exc}") from None
            if reached is None:
                return await self._end()
        if self._stop.is_set():
            return await self._end()
        # stream setpoints before asking for OFFBOARD (PX4 refuses otherwise)
        self.phase = Phase.PRESTREAM
        control = tg.create_task(self._control_loop(), name=f"{self.name}-control")
        # vehicle time for PX4, but at least the link's own (wall-clock) stream check
        prestream_wall_s = max(d.offboard_prestream_s / max(self.clock.speed, 1e-3),
                               1.2 * self.link.config.offboard_min_stream_s)
        await self._until_stopped(asyncio.sleep(prestream_wall_s))
        if not self._stop.is_set():
            self.phase = Phase.OFFBOARD
            await self._enter_offboard()
        if not self._stop.is_set():
            self.phase = Phase.TRACKING
            log.info("%s: OFFBOARD, tracking", self.name)
            await self._stop.wait()
        await control
        await self._end()

    async def _enter_offboard(self) -> None:
        d = self.cfg.deadlines
        deadline = time.monotonic() + d.offboard_s
        delay = 0.25
        while True:
            try:
                await self._until_stopped(self.link.start_offboard(
                    timeout_s=max(0.5, deadline - time.monotonic())))
                return
            except (CommandError, LinkTimeout, SetpointStreamError) as exc:
                if time.monotonic() + delay >= deadline:
                    raise AgentError(f"{self.name}: OFFBOARD refused within {d.offboard_s:.0f} s: "
                                     f"{exc}") from None
                log.warning("%s: OFFBOARD attempt failed (%s); retrying in %.2f s", self.name, exc, delay)
                await asyncio.sleep(delay)
                delay = min(delay * 2, 2.0)

    async def _end(self) -> None:
        """Leave OFFBOARD with the end action and wait until landed + disarmed (or holding)."""
        decision = self.decision
        action = self.cfg.end_action
        if decision.mode is Mode.END and decision.end_action:
            action = decision.end_action
        self.phase = Phase.STOPPING
        st = self.link.state
        if not st.armed:
            self.phase = Phase.LANDED
            self.end_result = "landed"
            log.info("%s: not armed: nothing to do", self.name)
            return
        timeout = self.cfg.deadlines.stop_s
        log.info("%s: leaving OFFBOARD: %s", self.name, action)
        try:
            if action == "hold":
                await self.link.hold()
                self.phase = Phase.HOLDING
                self.end_result = "holding"
                return
            if action == "rtl":
                self.phase = Phase.RTL
                await self.link.return_to_launch()
            else:
                await self.link.land()
            await self.link.wait_for(lambda s: s.armed is False and s.on_ground is not False, timeout,
                                     "landed and disarmed")
        except (CommandError, LinkTimeout) as exc:
            raise AgentError(f"{self.name}: end action {action} did not complete: {exc}") from None
        self.phase = Phase.LANDED
        self.end_result = "landed"
        log.info("%s: landed and disarmed", self.name)

    # ---- inputs --------------------------------------------------------------------------------
    def _setup_estimator(self) -> None:
        est_cfg = self.core.estimator.model_copy(update={"ground_down_m": self._home_d_m})
        self._ukf = TargetUKF(est_cfg, self.core.camera.model())
        # the altitude task holds the mission altitude above *home*
        alt_origin_m = self.cfg.mission_altitude_m - self._home_d_m
        ctl = self.core.control.model_copy(update={"altitude_m": alt_origin_m})
        self.core = self.core.model_copy(update={"control": ctl, "estimator": est_cfg})

    def _on_time(self, msg) -> None:
        self.clock.observe(msg.time_boot_ms)

    def _camera_pose(self) -> tuple[np.ndarray, float, float] | None:
        st = self.link.state
        if st.pos_ned_m is None or st.yaw_rad is None:
            return None
        yaw = st.gimbal_yaw_rad if st.gimbal_yaw_rad is not None else st.yaw_rad
        pitch = st.gimbal_pitch_rad if st.gimbal_pitch_rad is not None else self._gimbal_pitch_cmd
        return np.asarray(st.pos_ned_m, float), float(yaw), float(pitch)

    def on_detection(self, det: Detection) -> None:
        """Feed one detection (either path); triggers a control tick."""
        pose = self._camera_pose()
        if pose is None:
            return
        pos, yaw, pitch = pose
        self.stats.detections += 1
        self._last_detection = det
        self._last_detection_wall = time.perf_counter()
        self._last_detection_mono = time.monotonic()
        self._last_detection_any_t = det.t_s
        self._pending_obs.append(CameraObservation(det.uv_px, pos, rot_ned_from_camera(yaw, pitch), det.t_s))
        self._trigger.set()

    async def _setup_frames(self) -> None:
        detector = load_detector(self.cfg.detection)
        hub = self.frame_hub
        if hub is None:
            try:
                hub = self._own_hub = await FrameHub(self.cfg.detection.frame_url or DEFAULT_FRAME_URL).open()
            except OSError as exc:
                raise AgentError(f"{self.name}: cannot receive frames on {self.cfg.detection.frame_url}: "
                                 f"{exc}") from None
        cam = self.core.camera.model()

        def on_frame(image, time_s: float) -> None:
            t_s = min(time_s, self.clock.now())
            det = detection_from_boxes(detector.detect(image), image.shape, cam, t_s)
            if det is not None:
                self.on_detection(det)

        hub.subscribe(self.vehicle.system_id, on_frame)

    def _on_tracking_status(self, msg) -> None:
        det = detection_from_tracking_status(msg, self.camera, self.clock.now())
        if det is not None:
            self.on_detection(det)

    # ---- control loop --------------------------------------------------------------------------
    async def _control_loop(self) -> None:
        period = self.dt_s
        clock = self.clock
        # agents of one process start their loops together: spread their scheduled deadlines over
        # the period (tick_phase = i/N) so that they do not all fall due at the same instant
        next_t = clock.now() + self.tick_phase * period
        last_tick = -math.inf
        last_triggered = False
        while not self._stop.is_set():
            now = clock.now()
            wait_wall = max(0.0, (next_t - now) / max(clock.speed, 1e-6))
            self._trigger.clear()
            if wait_wall > 0:
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(wait_wall):
                        while True:
                            await self._trigger.wait()
                            self._trigger.clear()
                            gap = clock.now() - last_tick
                            # a detection ticks at once if ≥ 0.8Δt passed, or if the last tick was a
                            # scheduled one (then the loop locks onto the camera's phase)
                            if self._stop.is_set() or gap >= 0.8 * period or not last_triggered:
                                break
            if self._stop.is_set():
                break
            now = clock.now()
            triggered = now < next_t - 1e-6
            mono = time.monotonic()
            if triggered:
                self.stats.detection_triggered_ticks += 1
                if self._last_detection_mono is not None:
                    self._recent.append((mono, "trig", mono - self._last_detection_mono))
                # re-anchor on the detection; the next deadline gets 10 % grace so that the next
                # detection (expected ≈ Δt later) wins the race against it and keeps the phase lock
                next_t = now + 0.1 * period
            else:
                late = now - next_t
                self.loop_stats.max_late_s = max(self.loop_stats.max_late_s, late)
                self._late.append(late / max(clock.speed, 1e-6))
                self._recent.append((mono, "late", late / max(clock.speed, 1e-6)))
                if late > period:
                    missed = int(late // period)
                    self.loop_stats.missed += missed
                    self._recent.append((mono, "missed", float(missed)))
                    next_t += missed * period
            self.loop_stats.ticks += 1
            last_tick = now
            last_triggered = triggered
            t0 = time.thread_time()  # CPU time of the tick (not wall: preemption is not our cost)
            try:
                self._tick(now)
            except SwarmCtlError as exc:  # a pure-function refusal: hover this tick, log once per kind
                if self.link.fault is not None:  # e.g. duplicate system id: refuse to fly on
                    raise AgentError(f"{self.name}: {self.link.fault}") from None
                text = str(exc)
                if text != self._last_tick_error or time.monotonic() - self._last_tick_error_t > 10.0:
                    log.warning("%s: control tick failed (%s); hovering", self.name, text)
                    self._last_tick_error, self._last_tick_error_t = text, time.monotonic()
                self._send_hover()
            self.stats.compute_s_total += time.thread_time() - t0
            next_t += period
        # the end action follows in _flight; stop streaming here

    def _send_hover(self) -> None:
        with contextlib.suppress(LinkError, ValueError):
            self.link.send_velocity_ned(np.zeros(3), 0.0)
            self.stats.setpoints += 1

    def _estimate_step(self, t: float) -> None:
        ukf = self._ukf
        if ukf is None:
            return
        obs, self._pending_obs = self._pending_obs, []
        if obs or ukf.initialised:
            t_upd = max([t] + [o.t_s for o in obs])
            if ukf.initialised:
                t_upd = max(t_upd, ukf.t_s)
            ukf.update(obs, t_upd)
        # neighbours' estimates: covariance intersection (consistent under unknown correlation).
        # Each neighbour at most every FUSE_PERIOD_S, at most FUSE_MAX_PER_TICK per tick, those
        # whose camera sees the target first, then the most certain (smallest trace).
        own_fresh = self._last_detection is not None and t - self._last_detection.t_s <= 1.0
        if own_fresh and t - self._last_fuse_t < FUSE_INTERVAL_OWN_FRESH_S:
            return
        period = FUSE_PERIOD_OWN_FRESH_S if own_fresh else FUSE_PERIOD_S
        shares = [(sid, sh) for sid, sh in self.bus.table.target_shares(t, self.cfg.failsafe.target_lost_s)
                  if sh.t_s - self._fused_t.get(sid, -math.inf) >= period
                  and (sh.sees_target or not own_fresh)]
        shares.sort(key=lambda x: (not x[1].sees_target, float(np.trace(x[1].cov))))
        for sid, share in shares[:FUSE_MAX_PER_TICK]:
            self._fused_t[sid] = share.t_s
            self._last_fuse_t = t
            if share.sees_target:
                self._last_detection_any_t = max(self._last_detection_any_t or -math.inf, share.t_s)
            est = TargetEstimate(min(share.t_s, t), share.mean, share.cov)
            if not ukf.initialised:
                ukf.set_state(share.mean, share.cov, max(t, share.t_s))
            else:
                if est.t_s < ukf.t_s - 5.0:
                    continue
                ukf.fuse(est)
            self.stats.fused += 1

    def _tick(self, t: float) -> None:
        st = self.link.state
        if st.pos_ned_m is None or st.yaw_rad is None:
            self._send_hover()
            return
        pos = np.asarray(st.pos_ned_m, float)
        vel = np.zeros(3) if st.vel_ned_m_s is None else np.asarray(st.vel_ned_m_s, float)
        yaw = float(st.yaw_rad)
        self._estimate_step(t)
        ukf = self._ukf
        have_est = ukf is not None and ukf.initialised
        # neighbours within γ
        lost = self.bus.prune()
        nbs = self.bus.table.neighbours(pos, self.cfg.swarm.range_m, now_s=t)
        self._neighbour_ids = [p.system_id for p in nbs]
        nb_pos = np.array([p.pos_ned_m for p in nbs]).reshape(-1, 3)
        nb_vel = np.array([p.vel_ned_m_s for p in nbs]).reshape(-1, 3)
        wall = self.link.now_s()
        link_age = st.age_s("pos_ned_m", wall) * max(self.clock.speed, 1e-6)
        det_age = None if self._last_detection_any_t is None else max(0.0, t - self._last_detection_any_t)
        decision = self.failsafe.step(SafetyInputs(t, link_age, det_age, have_est, st.battery_remaining_pct,
                                                   tuple(lost), len(nbs)))
        for line in decision.events:
            log.log(logging.INFO if decision.mode is Mode.TRACK else logging.WARNING, "%s", line)
        self.decision = decision
        if decision.mode is Mode.END:
            self.request_stop(decision.reason or "failsafe")
            return
        pitch = st.gimbal_pitch_rad if st.gimbal_pitch_rad is not None else self._gimbal_pitch_cmd
        ctl, lim = self.core.control, self.core.limits
        uv = None
        det = self._last_detection
        if det is not None and t - det.t_s <= DETECTION_FRESH_PERIODS * self.dt_s:
            uv = det.uv_px
        tq = ukf.pos_ned_m if have_est else None
        tv = ukf.vel_ned_m_s if have_est else None
        gimbal_yaw_rel = 0.0
        mode = decision.mode
        if mode is Mode.TRACK or (mode is Mode.SEARCH and have_est):
            cmd = compute_command(pos, yaw, pitch, uv, tq, tv, nb_pos, self.core,
                                  gimbal_yaw_rad=gimbal_yaw_rel, prev_vel_ned_m_s=self._prev_cmd)
            v, yr, pr = cmd.vel_ned_m_s, cmd.yaw_rate_rad_s, cmd.gimbal_pitch_rate_rad_s
        else:
            v = np.zeros(3)
            v[2] = altitude_hold_velocity(pos[2], ctl.altitude_m, max(ctl.altitude_gain, 0.3))
            if mode is Mode.SEARCH or tq is None:
                yr = SEARCH_YAW_RATE_RAD_S
                gmax = lim.max_gimbal_rate_rad_s
                pr = float(np.clip(ctl.acquire_gain * (SEARCH_GIMBAL_PITCH_RAD - pitch), -gmax, gmax))
            else:
                yr, pr = acquisition_rates(pos, yaw, pitch, tq, ctl.acquire_gain, lim)
                if mode is Mode.TARGET_LOST_ORBIT:
                    h = max(-(pos[2] - tq[2]), 0.0)
                    radius = math.sqrt(max(ctl.desired_distance_m ** 2 - h ** 2, 25.0))
                    v[:2] = orbit_velocity(pos, tq, radius, self.cfg.failsafe.orbit_speed_m_s)[:2]
        safe = safe_velocity(v, yr, pr, pos, nb_pos, self._prev_cmd, swarm=self.core.swarm,
                             fence=self.cfg.geofence, limits=lim, dt_s=self.dt_s, gimbal_pitch_rad=pitch,
                             own_vel_ned_m_s=vel, neighbours_vel_ned_m_s=nb_vel)
        self._prev_cmd = safe.vel_ned_m_s
        # setpoint + gimbal (pitch target one step ahead, and the rate): one datagram
        pmin, pmax = math.radians(lim.gimbal_pitch_min_deg), math.radians(lim.gimbal_pitch_max_deg)
        self._gimbal_pitch_cmd = float(min(max(pitch + safe.gimbal_pitch_rate_rad_s * self.dt_s, pmin), pmax))
        with self.link.batch():
            self.link.send_velocity_ned(safe.vel_ned_m_s, safe.yaw_rate_rad_s)
            self.stats.setpoints += 1
            # the gimbal manager holds its last setpoint: send on change, and at least every 0.5 s
            if (abs(self._gimbal_pitch_cmd - self._gimbal_sent[0]) > GIMBAL_RESEND_RAD
                    or t - self._gimbal_sent[1] >= 0.5):
                with contextlib.suppress(ValueError):
                    self.link.send_gimbal_pitch_yaw(self._gimbal_pitch_cmd, math.nan,
                                                    safe.gimbal_pitch_rate_rad_s, math.nan)
                    self._gimbal_sent = (self._gimbal_pitch_cmd, t)
        if self.stats.latency_s is not None and self._last_detection_wall is not None:
            self.stats.latency_s.append(time.perf_counter() - self._last_detection_wall)
            self._last_detection_wall = None
        self._log_step(t, st, pos, vel, yaw, pitch, uv, safe.vel_ned_m_s, safe.yaw_rate_rad_s, mode)
        self._publish(t, pos, vel, yaw, uv is not None)

    def _errors(self, pos, yaw, pitch, uv) -> dict[str, float | None]:
        """Paper metrics: e_x = |u − c_u|/c_u, e_y = |v − c_v|/c_v, e_z = ‖p_q/c‖/d_q, e_a = e_x·e_y."""
        cam = self.core.camera
        ukf = self._ukf
        if uv is None and ukf is not None and ukf.initialised:
            p_cam = rot_ned_from_camera(yaw, pitch).T @ (ukf.pos_ned_m - pos)
            uv_est, ok = self.camera.project_many(p_cam)
            uv = uv_est if bool(ok) and bool(self.camera.in_fov(uv_est)) else None
        out: dict[str, float | None] = {"e_x": None, "e_y": None, "e_z": None, "e_a": None}
        if uv is not None:
            ex = abs(float(uv[0]) - cam.cu_px) / cam.cu_px
            ey = abs(float(uv[1]) - cam.cv_px) / cam.cv_px
            out.update(e_x=ex, e_y=ey, e_a=ex * ey)
        if ukf is not None and ukf.initialised:
            out["e_z"] = float(np.linalg.norm(ukf.pos_ned_m - pos)) / self.core.control.desired_distance_m
        return out

    def _log_step(self, t, st, pos, vel, yaw, pitch, uv, cmd_v, cmd_yr, mode) -> None:
        self._last_e = self._errors(pos, yaw, pitch, uv)
        if self._steplog is None:
            return
        ukf = self._ukf
        have = ukf is not None and ukf.initialised
        self._steplog.write({
            "t_s": t, "mode": mode.value, "phase": self.phase.value, **self._last_e,
            "uv_px": uv, "detected": uv is not None,
            "cmd_vel_ned_m_s": cmd_v, "yaw_rate_cmd_rad_s": cmd_yr, "meas_vel_ned_m_s": vel,
            "pos_ned_m": pos, "yaw_rad": yaw, "gimbal_pitch_rad": pitch,
            "target_pos_ned_m": ukf.pos_ned_m if have else None,
            "target_vel_ned_m_s": ukf.vel_ned_m_s if have else None,
            "target_cov_trace": ukf.trace_P if have else None,
            "neighbours": self._neighbour_ids,
        })

    def _publish(self, t: float, pos, vel, yaw: float, sees: bool) -> None:
        if t - self._last_publish_t < 1.0 / self.cfg.bus.rate_hz - 1e-6:
            return
        self._last_publish_t = t
        ukf = self._ukf
        have = ukf is not None and ukf.initialised
        status = (mavlink2.MAV_STATE_CRITICAL if self.decision.mode in (Mode.LINK_LOST, Mode.END)
                  else mavlink2.MAV_STATE_ACTIVE)
        own = OwnState(pos, vel, yaw, ukf.pos_ned_m if have else None, ukf.vel_ned_m_s if have else None,
                       ukf.P if have else None, sees, PHASE_CODES[self.phase], status)
        self.bus.publish(own, int(t * 1000))


def _first_error(group: BaseExceptionGroup) -> BaseException:
    """The first leaf exception of a (nested) exception group."""
    exc: BaseException = group
    while isinstance(exc, BaseExceptionGroup):
        exc = exc.exceptions[0]
    return exc


def _r(a, nd: int = 2) -> list[float]:
    return [round(float(x), nd) for x in np.asarray(a, float)]


__all__ = ["AgentError", "Phase", "VehicleAgent"]

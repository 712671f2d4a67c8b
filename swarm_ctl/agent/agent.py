"""One vehicle's agent: lifecycle, detections → estimate → command → setpoints, swarm bus, failsafes.

Lifecycle (:meth:`VehicleAgent.run`, one ``asyncio.TaskGroup`` per vehicle — a failing task
cancels its siblings, and :meth:`run` raises the first error): connect here, then the flight
procedure of :mod:`swarm_ctl.agent.lifecycle` (arm → take off → OFFBOARD → track → end action),
which owns the phases.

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
   (velocity + yaw rate, type_mask 0x05C7; ``control.yaw_setpoint: angle`` adds the integrated
   heading as the yaw angle, 0x01C7) and, with a gimbal, GIMBAL_MANAGER_SET_ATTITUDE
   (:class:`~swarm_ctl.agent.mount.CameraMount`: the camera pose is always *measured*);
5. one step-log line, one swarm-bus publication (at ``bus.rate_hz``).

Step 1 is :class:`~swarm_ctl.agent.perception.Perception`, 3–4 (before the wire)
:class:`~swarm_ctl.agent.control_step.ControlStep`, the timing :mod:`~swarm_ctl.agent.stats`, the
phases :mod:`~swarm_ctl.agent.lifecycle`; this module keeps the connect step, the control loop and
the tick's orchestration, the wire output, the bus publication and the status snapshot.

The ground side (commands over the bus, the ground's presence, the 1 Hz status report) is
:mod:`~swarm_ctl.agent.ground`; the telemetry requests and the link budget :mod:`~swarm_ctl.agent.streams`.

Why ≈ 570 lines: :class:`VehicleAgent` wires one vehicle's parts together (link, bus, perception,
control step, failsafes, ground, status); each part is its own module, the flight procedure is
``lifecycle.py``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.agent.clock import VehicleClock
from swarm_ctl.agent.control_step import ControlStep, StepInputs
from swarm_ctl.agent.detector import FrameHub
from swarm_ctl.agent.ground import AgentGround, report_loop, send_report
from swarm_ctl.agent.lifecycle import PHASE_CODES, AgentError, Flight, Phase, cancel, until_stopped
from swarm_ctl.agent.mount import CameraMount
from swarm_ctl.agent.perception import Perception
from swarm_ctl.agent.safety import Decision, FailsafeMachine, Mode, SafeCommand, SafetyInputs
from swarm_ctl.agent.setpoint_stream import SetpointStream
from swarm_ctl.agent.stats import RECENT_WINDOW_S, AgentStats, LoopTiming
from swarm_ctl.agent.status import agent_status
from swarm_ctl.agent.steplog import StepLogger, paper_errors
from swarm_ctl.agent.streams import LinkStreams
from swarm_ctl.agent.vehicle_failsafe import check_vehicle_failsafe, restart_hint
from swarm_ctl.bus import BusHub, OwnState, SwarmBus
from swarm_ctl.config import MissionConfig, VehicleEndpointConfig
from swarm_ctl.errors import LinkError, LinkTimeout, SwarmCtlError
from swarm_ctl.geometry.frames import Home, origin_from_home
from swarm_ctl.link import LinkConfig, open_vehicle_link
from swarm_ctl.wire.signing import vehicle_link_key

log = logging.getLogger(__name__)


class VehicleAgent:
    """The agent of one vehicle. ``await run()``; ``request_stop()`` from anywhere in the loop."""

    def __init__(self, cfg: MissionConfig, vehicle: VehicleEndpointConfig, *,
                 link_config: LinkConfig | None = None, record_latency: bool = False,
                 step_log: bool = True, frame_hub: FrameHub | None = None,
                 bus_hub: BusHub | None = None, tick_phase: float = 0.0) -> None:
        self.cfg = cfg
        self.vehicle = vehicle
        self._budget_task: asyncio.Task | None = None
        self.name = vehicle.label
        self.core = cfg.core()
        self.camera = self.core.camera.model()
        self.dt_s = cfg.control.dt_s
        self.clock = VehicleClock()
        link_cfg = link_config or LinkConfig(link_timeout_s=cfg.failsafe.link_lost_s,
                                             signing_key=vehicle_link_key(cfg, vehicle.system_id))
        self.link = open_vehicle_link(vehicle.url, vehicle.system_id, backend=cfg.link, name=self.name,
                                      config=link_cfg)
        self.streams = LinkStreams(self.link, self.name, cfg.telemetry_rate_hz, vehicle.link_budget_bytes_s,
                                   signed=cfg.link_signing == "required")
        self.bus = SwarmBus(cfg.bus, vehicle.system_id, cfg.bus_stale_after_s, self.clock, hub=bus_hub)
        self.failsafe = FailsafeMachine(cfg.failsafe, cfg.end_action, self.name)
        self.error: str | None = None
        self.decision = Decision(Mode.SEARCH)
        self.timing = LoopTiming()
        self.loop_stats = self.timing.loop
        self.stats = AgentStats(latency_s=[] if record_latency else None)
        self.perception = Perception(cfg, self.camera, self.clock, self.bus, self.stats,
                                     self._camera_pose, self._trigger_tick, name=self.name)
        self.control = ControlStep(cfg, self.core, self.dt_s)
        self.mount = CameraMount(self.core.camera, self.core.limits, self.link, self.clock, self.name)
        self._home: Home | None = None
        self._home_d_m = 0.0
        self._home_ned_m = np.zeros(3)  # home in the local frame (the geofence is about home)
        self._stop = asyncio.Event()
        self.setpoints = SetpointStream(cfg.control, self.link, self.dt_s)
        self._stopped = asyncio.Event()
        self._trigger = asyncio.Event()
        self._last_tick_t: float | None = None
        self.last_errors: dict[str, float | None] = {"e_x": None, "e_y": None, "e_z": None, "e_a": None}
        self._neighbour_ids: list[int] = []
        self._steplog: StepLogger | None = None
        self._step_log_enabled = step_log
        self._last_publish_t = -math.inf
        self._last_target_pub_t = -math.inf  # FOLLOW_TARGET last published (bus.target_rate_hz)
        self._last_ray_pub_t = -math.inf  # own detection ray last published (bus.ray_rate_hz)
        self._remove_cbs: list = []
        self._last_tick_error = ""
        self._last_tick_error_t = -math.inf
        #: what PX4 does while no agent streams (vehicle_failsafe.check_vehicle_failsafe), once read
        self.vehicle_failsafe: dict[str, Any] | None = None
        self.tick_phase = min(max(float(tick_phase), 0.0), 1.0)
        self.frame_hub = frame_hub
        self.flight = Flight(cfg, self.link, self.clock, self.name, self._stop, self._control_loop,
                             lambda: self.decision)
        # the ground (swarm_ctl.bus.ground): commands over the bus, the start, the status report
        self.flight.start = asyncio.Event() if cfg.start == "ground" else None
        self.ground = AgentGround(self)
        self.sees_target = False
        self._report_task: asyncio.Task | None = None

    # ---- public API --------------------------------------------------------------------------
    def request_stop(self, reason: str = "mission stop") -> None:
        if not self._stop.is_set():
            log.info("%s: stop requested (%s)", self.name, reason)
            self._stop_reason = reason
            self._stop.set()
            self._trigger.set()
        elif not reason.startswith("ground"):
            self.flight.release()  # a stop requested again ends a ground hold's wait

    def _trigger_tick(self) -> None:
        self._trigger.set()

    @property
    def phase(self) -> Phase:
        """The lifecycle phase (:attr:`Flight.phase <swarm_ctl.agent.lifecycle.Flight.phase>`)."""
        return self.flight.phase

    @phase.setter
    def phase(self, phase: Phase) -> None:
        self.flight.phase = phase

    @property
    def end_result(self) -> str | None:
        """``landed`` / ``holding`` once the end action completed, else None."""
        return self.flight.end_result

    @end_result.setter
    def end_result(self, result: str | None) -> None:
        self.flight.end_result = result

    @property
    def finished(self) -> bool:
        return self._stopped.is_set()

    @property
    def neighbour_ids(self) -> list[int]:
        return list(self._neighbour_ids)

    def link_ok(self) -> bool:
        """The vehicle is heard ("lost" also while the failsafe acts on it: its vehicle-time position
        age can trip first)."""
        try:
            alive = self.link.link_alive
        except LinkError:
            alive = False
        return alive and self.decision.mode is not Mode.LINK_LOST

    @property
    def stopping(self) -> bool:
        """The stop was requested (the end action follows or runs)."""
        return self._stop.is_set()

    def status(self) -> dict[str, Any]:
        """A JSON-ready snapshot for ``mission status`` (:func:`swarm_ctl.agent.status.agent_status`)."""
        return agent_status(self)

    def loop_summary(self, recent_s: float = RECENT_WINDOW_S) -> dict[str, Any]:
        """Control-loop timing (:meth:`LoopTiming.summary`)."""
        return self.timing.summary(self.stats, recent_s)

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
                await self.flight.failure_end_action()
            self.phase = Phase.FAILED
            raise err from None
        finally:
            await cancel(self._budget_task)
            if self._report_task is not None:
                await cancel(self._report_task)
                send_report(self)  # the last word: landed / holding / failed
            for remove in self._remove_cbs:
                remove()
            self.bus.close()
            self.perception.close()
            self.mount.close()
            if self._steplog is not None:
                self._steplog.close()
            with contextlib.suppress(Exception):
                await self.link.close()
            self._stopped.set()

    async def _run(self) -> None:
        d = self.cfg.deadlines
        self.phase = Phase.CONNECTING
        if (hint := restart_hint(self.vehicle.url)) is not None:
            log.warning("%s: %s", self.name, hint)
        # on the bus from the start: the ground sees a connecting agent and can stop it
        await self.bus.open()
        self._report_task = asyncio.create_task(report_loop(self), name=f"{self.name}-report")
        try:
            await self.link.start()
        except (LinkError, OSError) as exc:
            raise AgentError(f"{self.name}: cannot open {self.vehicle.url}: {exc}") from None
        self._remove_cbs.append(self.link.add_message_callback("LOCAL_POSITION_NED", self._on_time))
        self.mount.attach()
        try:
            st = await until_stopped(self._stop, self.link.wait_ready(d.connect_s + d.position_s))
        except LinkTimeout as exc:
            hint = restart_hint(self.vehicle.url)
            raise AgentError(f"{self.name}: no usable vehicle on {self.vehicle.url} (system id "
                             f"{self.vehicle.system_id}) within {d.connect_s + d.position_s:.0f} s: {exc}"
                             + (f" (if an agent talked to it before: {hint})" if hint else "")) from None
        if st is None:  # stopped while connecting
            if self.link.state.armed is False:
                self.phase, self.end_result = Phase.LANDED, "landed"
            else:
                self.error = f"{self.name}: stopped before the vehicle was ready (not connected)"
            return
        home = st.home
        # every vehicle has its own local origin (PX4: its EKF origin): what is shared (bus, estimates,
        # logs for metrics) goes through the geodetic point of that origin, never a shared local frame
        self._home = origin_from_home(Home(home.lat_deg, home.lon_deg, home.alt_amsl_m), home.pos_ned_m)
        self._home_ned_m = np.asarray(home.pos_ned_m, float).copy()
        self._home_d_m = float(home.pos_ned_m[2])
        self.bus.home = self._home
        self._setup_estimator()
        if self.cfg.detection.source == "tracking_status":
            self._remove_cbs.append(self.link.add_message_callback(
                "CAMERA_TRACKING_IMAGE_STATUS", self.perception.on_tracking_status,
                component=self.cfg.detection.camera_component_id))
        if self.cfg.detection.source == "image":
            try:
                await self.perception.open_frames(self.vehicle.system_id, self.frame_hub,
                                                  self.vehicle.video_url)
            except OSError as exc:
                raise AgentError(f"{self.name}: {exc}") from None
        if self._step_log_enabled:
            self._steplog = StepLogger(Path(self.cfg.log_dir) / f"{self.name}.jsonl")
        # the budget keeper runs beside the lifecycle (cancelled when the agent ends, in run())
        self._budget_task = asyncio.create_task(self.streams.keep_budget(), name=f"{self.name}-budget")
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self.streams.request(), name=f"{self.name}-streams")
            tg.create_task(self._check_vehicle_failsafe(), name=f"{self.name}-failsafe-params")
            tg.create_task(self.mount.detect(), name=f"{self.name}-mount")
            tg.create_task(self.flight.fly(tg), name=f"{self.name}-flight")

    async def _check_vehicle_failsafe(self) -> None:
        """Best effort: read and judge PX4's offboard-loss parameters (warnings in the log and status)."""
        try:
            self.vehicle_failsafe = await check_vehicle_failsafe(
                self.link, self.name, max_speed_xy_m_s=self.core.limits.max_speed_xy_m_s)
        except LinkError as exc:
            log.warning("%s: vehicle failsafe parameters not read: %s", self.name, exc)

    # ---- inputs --------------------------------------------------------------------------------
    def _setup_estimator(self) -> None:
        est_cfg = self.core.estimator.model_copy(update={"ground_down_m": self._home_d_m})
        self.perception.start_estimator(est_cfg)
        # the altitude task holds the mission altitude above *home*
        alt_origin_m = self.cfg.mission_altitude_m - self._home_d_m
        ctl = self.core.control.model_copy(update={"altitude_m": alt_origin_m})
        self.core = self.core.model_copy(update={"control": ctl, "estimator": est_cfg})
        self.control = ControlStep(self.cfg, self.core, self.dt_s, home_ned_m=self._home_ned_m)

    def _on_time(self, msg) -> None:
        self.clock.observe(msg.time_boot_ms)

    def on_detection(self, det) -> None:
        """Feed one detection (either path); triggers a control tick."""
        self.perception.on_detection(det)

    def _camera_pose(self) -> tuple[np.ndarray, float, float] | None:
        """Camera position and earth (yaw, pitch), measured (:meth:`CameraMount.pose`), or None."""
        st = self.link.state
        pose = self.mount.pose()
        if st.pos_ned_m is None or pose is None:
            return None
        return np.asarray(st.pos_ned_m, float), pose[0], pose[1]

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
                if self.perception.last_detection_mono is not None:
                    self.timing.triggered(mono, mono - self.perception.last_detection_mono)
                # re-anchor on the detection; the next deadline gets 10 % grace so that the next
                # detection (expected ≈ Δt later) wins the race against it and keeps the phase lock
                next_t = now + 0.1 * period
            else:
                late = now - next_t
                self.loop_stats.max_late_s = max(self.loop_stats.max_late_s, late)
                self.timing.scheduled(mono, late / max(clock.speed, 1e-6))
                if late > period:
                    missed = int(late // period)
                    self.timing.missed(mono, missed)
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
        # the end action follows in Flight.fly; stop streaming here

    def _send_hover(self) -> None:
        with contextlib.suppress(LinkError, ValueError):
            self._send_setpoint(np.zeros(3), 0.0)
            self.stats.setpoints += 1

    def _send_setpoint(self, vel_ned_m_s, yaw_rate_rad_s: float) -> None:
        """Velocity + yaw rate on the wire, with what goes with them (:mod:`.setpoint_stream`)."""
        self.setpoints.send(self.clock.now(), vel_ned_m_s, yaw_rate_rad_s,
                            fixed_camera=self.control.fixed_camera)

    def _tick(self, t: float) -> None:
        """One control tick: perception → failsafe → control step → setpoints → log → bus."""
        st = self.link.state
        if st.pos_ned_m is None or st.yaw_rad is None:
            self._send_hover()
            return
        pos = np.asarray(st.pos_ned_m, float)
        vel = np.zeros(3) if st.vel_ned_m_s is None else np.asarray(st.vel_ned_m_s, float)
        yaw = float(st.yaw_rad)
        per = self.perception
        per.step(t)
        ukf = per.ukf
        have_est = per.have_estimate
        # neighbours within γ
        lost = self.bus.prune()
        nbs = self.bus.table.neighbours(pos, self.cfg.swarm.range_m, now_s=t)
        self._neighbour_ids = [p.system_id for p in nbs]
        nb_pos = np.array([p.pos_ned_m for p in nbs]).reshape(-1, 3)
        nb_vel = np.array([p.vel_ned_m_s for p in nbs]).reshape(-1, 3)
        wall = self.link.now_s()
        link_age = st.age_s("pos_ned_m", wall) * max(self.clock.speed, 1e-6)
        decision = self.failsafe.step(SafetyInputs(t, link_age, per.detection_age_s(t), have_est,
                                                   st.battery_remaining_pct, tuple(lost), len(nbs),
                                                   self.ground.age_s()))
        for line in decision.events:
            log.log(logging.INFO if decision.mode is Mode.TRACK else logging.WARNING, "%s", line)
        self.decision = decision
        if decision.mode is Mode.END:
            self.request_stop(decision.reason or "failsafe")
            return
        pose = self.mount.pose()
        if pose is None:  # mount not resolved yet, or the gimbal's attitude is not measured:
            # no camera geometry to act on — hover, but through the safety layer (separation, fence)
            safe = self._climbing_out(self.control.hover(pos, vel, nb_pos, nb_vel), pos)
            with contextlib.suppress(LinkError, ValueError):
                self._send_setpoint(safe.vel_ned_m_s, 0.0)
                self.stats.setpoints += 1
            return
        pitch = pose[1]
        uv = per.fresh_uv(t, self.dt_s)
        self.sees_target = uv is not None
        tq = ukf.pos_ned_m if have_est else None
        tv = ukf.vel_ned_m_s if have_est else None
        mode = decision.mode
        lock = self.mount.yaw_locked
        # a yaw-locked gimbal's camera yaw is its own (measured), not the heading's: the law acts on it
        safe = self.control.compute(mode, StepInputs(t, pos, vel, pose[0] if lock else yaw, pitch, uv, tq, tv,
                                                     nb_pos, nb_vel, self.mount.fixed_camera,
                                                     search_yaw=self.phase is Phase.TRACKING))
        safe = self._climbing_out(safe, pos)
        # setpoint + gimbal (gimbal mount: pitch target one step ahead, and the rate): one datagram
        yaw_rate = safe.yaw_rate_rad_s
        if lock:
            yaw_rate = self.mount.vehicle_yaw_rate(yaw_rate, pose[0], yaw)
        with self.link.batch():
            self._send_setpoint(safe.vel_ned_m_s, yaw_rate)
            self.stats.setpoints += 1
            self.mount.command(t, pitch, safe.gimbal_pitch_rate_rad_s, self.dt_s, pose[0],
                               safe.yaw_rate_rad_s)
        if self.stats.latency_s is not None and per.last_detection_wall is not None:
            self.stats.latency_s.append(time.perf_counter() - per.last_detection_wall)
            per.last_detection_wall = None
        self._log_step(t, pos, vel, yaw, pitch, uv, safe.vel_ned_m_s, safe.yaw_rate_rad_s, mode)
        self._publish(t, pos, vel, yaw, uv is not None)

    def _climbing_out(self, safe: SafeCommand, pos_ned_m: np.ndarray) -> SafeCommand:
        """An OFFBOARD take-off below its handover height climbs straight up (ControlStep.climb_out)."""
        climb_out_m = self.flight.climb_out_m
        if climb_out_m is None or -(pos_ned_m[2] - self._home_d_m) >= climb_out_m:
            return safe
        return self.control.climb_out(safe)

    def _log_step(self, t, pos, vel, yaw, pitch, uv, cmd_v, cmd_yr, mode) -> None:
        ukf = self.perception.ukf
        have = self.perception.have_estimate
        self.last_errors = paper_errors(self.core.camera, self.camera, pos, yaw, pitch, uv,
                                        ukf.pos_ned_m if have else None,
                                        self.core.control.desired_distance_m)
        if self._steplog is None:
            return
        self._steplog.write({
            "t_s": t, "mode": mode.value, "phase": self.phase.value, **self.last_errors,
            "uv_px": uv, "detected": uv is not None,
            "cmd_vel_ned_m_s": cmd_v, "yaw_rate_cmd_rad_s": cmd_yr, "meas_vel_ned_m_s": vel,
            "velocity_trim_ne_m_s": self.control.trim.trim_xy_m_s,  # part of cmd_vel (0 when off)
            "accel_ff_ne_m_s2": self.setpoints.last_accel_ff_ne_m_s2,  # sent with cmd_vel (None when off)
            "pos_ned_m": pos, "yaw_rad": yaw, "gimbal_pitch_rad": pitch,
            "target_pos_ned_m": ukf.pos_ned_m if have else None,
            "target_vel_ned_m_s": ukf.vel_ned_m_s if have else None,
            "target_cov_trace": ukf.trace_P if have else None,
            "target_frozen": self.perception.frozen,
            # geodetic [lat°, lon°, alt m AMSL] of this vehicle's local origin: metrics across vehicles
            # convert through it (each PX4 has its own EKF origin)
            "origin_lla": None if self._home is None else (self._home.lat_deg, self._home.lon_deg,
                                                           self._home.alt_m),
            "neighbours": self._neighbour_ids,
        })

    def _publish(self, t: float, pos, vel, yaw: float, sees: bool) -> None:
        """One bus publication: the position at ``bus.rate_hz``, a fresh own detection's ray with this
        tick's position (its origin; at most ``bus.ray_rate_hz``), the target estimate with a position
        (at most ``bus.target_rate_hz``) — the bus's budget per message kind."""
        bus = self.cfg.bus
        period = 1.0 / bus.rate_hz
        since = t - self._last_publish_t
        if since < 0.5 * period - 1e-6:
            return
        ray = self.perception.own_ray(t, self.dt_s)
        ray_due = bus.ray_rate_hz is None or t - self._last_ray_pub_t >= 1.0 / bus.ray_rate_hz - 1e-6
        if not ray_due:
            ray = None  # over the ray budget: this detection stays local (the next one goes)
        if ray is None and since < period - 1e-6:
            return
        self._last_publish_t = t
        if ray is not None:
            self._last_ray_pub_t = t
        ukf = self.perception.ukf
        have = self.perception.have_estimate
        if have and bus.target_rate_hz is not None:
            if t - self._last_target_pub_t < 1.0 / bus.target_rate_hz - 1e-6:
                have = False  # the estimate goes out at its own rate
            else:
                self._last_target_pub_t = t
        status = (mavlink2.MAV_STATE_CRITICAL if self.decision.mode in (Mode.LINK_LOST, Mode.END)
                  else mavlink2.MAV_STATE_ACTIVE)
        own = OwnState(pos, vel, yaw, ukf.pos_ned_m if have else None, ukf.vel_ned_m_s if have else None,
                       ukf.P_pv if have else None, sees, PHASE_CODES[self.phase], status, ray)
        self.bus.publish(own, int(t * 1000), status_period_s=math.inf)  # status: the report loop


def _first_error(group: BaseExceptionGroup) -> BaseException:
    """The first leaf exception of a (nested) exception group."""
    exc: BaseException = group
    while isinstance(exc, BaseExceptionGroup):
        exc = exc.exceptions[0]
    return exc


__all__ = ["VehicleAgent"]

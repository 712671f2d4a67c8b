"""Bridge mode (``sim-bridge camera``): the synthetic camera and target for *external* autopilots.

The bridge attaches :mod:`sim_bridge.sensors.camera` and :mod:`sim_bridge.world.target` to autopilots it
does not simulate — PX4 SITL instances, or another ``sim-bridge run`` whose scenario has ``camera.enabled:
false`` — by reading their poses from MAVLink telemetry, so agents fly real PX4 firmware with
emulated vision.  It uses the project's one MAVLink/UDP layer (:mod:`swarm_ctl.wire.udp`).

Inputs (``--telemetry URL``, repeatable, or ``--telemetry-base-port P`` = ``udpin://127.0.0.1:P+i``
for i < ``--vehicles``): every autopilot (component 1) that sends on them is tracked by system id:

* position: GLOBAL_POSITION_INT converted to NED about the scenario's home (PX4's LOCAL_POSITION_NED
  origin is each instance's own EKF origin, not a shared one); LOCAL_POSITION_NED only until a
  GLOBAL_POSITION_INT has been seen (``--pose local`` forces it);
* vehicle yaw: ATTITUDE;
* gimbal: GIMBAL_DEVICE_ATTITUDE_STATUS (any component; quaternion w, x, y, z; earth-frame yaw when
  GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME (64) is set, else relative to the vehicle heading); without
  one the camera is a fixed mount: yaw = vehicle yaw, pitch = ``vehicles.gimbal_pitch_deg``;
* HEARTBEAT: the first vehicle seen in OFFBOARD starts a target whose ``start`` is ``on_first_offboard``.

Outputs, at ``camera.rate_hz`` for every vehicle whose pose is fresh (< ``STALE_S``):

* CAMERA_TRACKING_IMAGE_STATUS from (vehicle system id, component 100) while the target is detected —
  ``--camera-out agent`` (default) sends it to ``127.0.0.1:(agent_base_port + sysid − 1)`` (the
  PX4 SITL offboard-API port of that vehicle; agents must accept component 100 from a second
  source address); ``--camera-out autopilot`` sends it back to the autopilot's telemetry address so
  PX4 forwards it (PX4 SITL's onboard payload link 14280+i <-> 14030+i has forwarding on);
* a camera HEARTBEAT (MAV_TYPE_CAMERA) at 1 Hz on the same path; COMMAND_LONG for component 100
  that reaches the bridge (REQUEST_MESSAGE CAMERA_INFORMATION, CAMERA_TRACK_*) is answered;
* with ``camera.render: true``, rendered frames (:mod:`sim_bridge.sensors.render`) at ``render_rate_hz`` to
  ``127.0.0.1:camera.render_port`` (rendered in a worker thread; a frame is skipped while the
  previous one is still rendering);
* the target as its own system (``target.system_id``, MAV_TYPE_GROUND_ROVER): HEARTBEAT 1 Hz,
  LOCAL_POSITION_NED and GLOBAL_POSITION_INT at ``TARGET_RATE_HZ`` to ``--target-out`` (default
  ``udpout://127.0.0.1:14550``, the GCS port).

``camera.enabled`` of the scenario is ignored (the bridge is the camera), so the same scenario file
with ``enabled: false`` can drive both ``sim-bridge run`` and ``sim-bridge camera``.

Clock: the bridge's time is the event loop's clock since start, times ``--speed`` (use the same
factor as the autopilots' simulation).  PX4 SITL: telemetry from the onboard payload link, e.g.
``sim-bridge camera --vehicles 3 --telemetry-base-port 14030``.

Why ≈ 510 lines: :class:`CameraBridge` is one loop over external autopilots (their poses in, the
camera's messages and the target out); its message builders and vehicle tracking are their own modules.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections import Counter
from collections.abc import Callable

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.bridge.external_vehicle import STALE_S, ExternalVehicle
from sim_bridge.bridge.gimbal_device import MAV_COMP_ID_GIMBAL, GimbalDevice
from sim_bridge.bridge.messages import camera_heartbeat, gimbal_heartbeat, target_messages
from sim_bridge.scenario import Scenario
from sim_bridge.sensors.camera import MAV_COMP_ID_CAMERA, camera_information_message, tracking_message
from sim_bridge.world.target import Target, TargetState
from sim_bridge.world.world import World
from swarm_ctl.geometry.frames import global_position_int_to_ned
from swarm_ctl.wire.px4_modes import decode_custom_mode
from swarm_ctl.wire.udp import Address, MavlinkEndpoint, parse_url

__all__ = ["CameraBridge"]

log = logging.getLogger(__name__)

TARGET_RATE_HZ = 10.0
#: Streams the bridge asks for on a link it opens towards the autopilot (udpout).  PX4 SITL's payload
#: link (14280+i) has a 4 kB/s budget: by default GLOBAL_POSITION_INT arrives at ≈ 5 Hz; with the
#: streams below silenced and these two at 50 Hz both arrive at ≈ 38 Hz (measured).
REQUESTED_STREAMS_HZ = {mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
                        mavlink.MAVLINK_MSG_ID_ATTITUDE: 50.0}
SILENCED_STREAMS = tuple(
    getattr(mavlink, f"MAVLINK_MSG_ID_{n}")
    for n in ("HIGHRES_IMU", "LOCAL_POSITION_NED", "ODOMETRY", "TIMESYNC", "ALTITUDE", "DISTANCE_SENSOR",
              "ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED", "SERVO_OUTPUT_RAW", "VFR_HUD", "GPS_RAW_INT",
              "ATTITUDE_QUATERNION", "PING", "ESTIMATOR_STATUS", "OPEN_DRONE_ID_LOCATION",
              "OPEN_DRONE_ID_SYSTEM", "SCALED_PRESSURE", "SYSTEM_TIME")
)
GIMBAL_STATUS_RATE_HZ = 30.0
#: What a gimbal manager sends its device (COMMAND_LONG: REQUEST_MESSAGE(GIMBAL_DEVICE_INFORMATION)).
_GIMBAL_MANAGER_TO_DEVICE = ("GIMBAL_DEVICE_SET_ATTITUDE", "AUTOPILOT_STATE_FOR_GIMBAL_DEVICE",
                             "COMMAND_LONG")
_AUTOPILOT = mavlink.MAV_COMP_ID_AUTOPILOT1
_OFFBOARD = mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD





class CameraBridge:
    """Synthetic camera + target for external autopilots (see the module docstring).

    Create, then ``await bridge.run(duration_s)`` inside a running loop (or ``start()`` /
    ``close()`` and drive :meth:`step` yourself).  ``clock`` returns seconds (default: the loop's
    clock); ``speed`` scales it.  ``agent_ports`` maps system id -> agent UDP port and overrides
    ``agent_base_port + sysid − 1``.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        telemetry_urls: list[str],
        agent_host: str = "127.0.0.1",
        agent_base_port: int = 14540,
        camera_out: str = "agent",
        target_url: str | None = "udpout://127.0.0.1:14550",
        pose: str = "auto",
        speed: float = 1.0,
        clock: Callable[[], float] | None = None,
        agent_ports: dict[int, int] | None = None,
        gimbal_device: bool = False,
        greet_system_ids: list[int] | None = None,
        gimbal_urls: dict[int, str] | None = None,
    ) -> None:
        if camera_out not in ("agent", "autopilot"):
            raise ValueError(f"camera_out must be 'agent' or 'autopilot', got {camera_out!r}")
        if pose not in ("auto", "local"):
            raise ValueError(f"pose must be 'auto' or 'local', got {pose!r}")
        if not telemetry_urls:
            raise ValueError("at least one telemetry URL is needed")
        self.scenario = scenario
        self.telemetry_urls = list(telemetry_urls)
        self.gimbal_device = bool(gimbal_device) or bool(gimbal_urls)
        # links on which the autopilot's gimbal manager talks to us as its gimbal device (udpout:
        # PX4 SITL's gimbal link 13030+i; greeted like the telemetry links); without them the
        # gimbal messages are expected on the telemetry links
        self.gimbal_urls = dict(gimbal_urls or {})  # system id -> URL
        # udpout telemetry links are opened by us: greet them (PX4 latches its first sender) as
        # (greet id, camera); default: the i-th URL belongs to system i + 1 (PX4 SITL's numbering)
        self.greet_system_ids = list(greet_system_ids or range(1, len(self.telemetry_urls) + 1))
        if len(self.greet_system_ids) != len(self.telemetry_urls):
            raise ValueError("greet_system_ids needs one system id per telemetry URL")
        self.agent_host = agent_host
        self.agent_base_port = agent_base_port
        self.agent_ports = dict(agent_ports or {})
        self.camera_out = camera_out
        self.target_url = target_url
        self.pose = pose
        self.speed = float(speed)
        self._clock = clock
        self.world = World(scenario)
        self.world.enabled = True  # the bridge *is* the camera: camera.enabled is ignored here
        self.camera = self.world.camera
        self.cam_model = self.world.cam_model
        self.target: Target = self.world.target
        self._render_busy = False
        self.vehicles: dict[int, ExternalVehicle] = {}
        self._endpoints: list[MavlinkEndpoint] = []
        self._greet: list[tuple[MavlinkEndpoint, int]] = []
        self._greet_gimbal: list[tuple[MavlinkEndpoint, int]] = []
        self.received: Counter[str] = Counter()  # message types heard on the telemetry links
        self._camera_ep: MavlinkEndpoint | None = None
        self._target_ep: MavlinkEndpoint | None = None
        self._t0 = 0.0
        self._home_e7 = (
            int(round(scenario.home.lat_deg * 1e7)),
            int(round(scenario.home.lon_deg * 1e7)),
            int(round(scenario.home.alt_m * 1000)),
        )
        self._default_pitch = math.radians(scenario.vehicles.gimbal_pitch_deg)
        self.last_target: TargetState | None = None

    @property
    def telemetry_addresses(self) -> list[Address]:
        """Bound (host, port) of each telemetry endpoint (after :meth:`start`)."""
        return [ep.local_address for ep in self._endpoints]

    # ---- clock ---------------------------------------------------------------------------------
    def now(self) -> float:
        """Bridge time (s since start, scaled by ``speed``)."""
        raw = self._clock() if self._clock is not None else asyncio.get_running_loop().time()
        return (raw - self._t0) * self.speed

    def _boot_ms(self, now_s: float) -> int:
        return int(now_s * 1000) & 0xFFFFFFFF

    # ---- lifecycle -----------------------------------------------------------------------------
    async def start(self) -> CameraBridge:
        self._t0 = self._clock() if self._clock is not None else asyncio.get_running_loop().time()
        self._greet: list[tuple[MavlinkEndpoint, int]] = []
        for url, sid in zip(self.telemetry_urls, self.greet_system_ids, strict=True):
            holder: list[MavlinkEndpoint] = []
            ep = await MavlinkEndpoint.from_url(
                url, on_message=lambda m, a, h=holder: self._on_message(m, a, h[0]), name=f"bridge-tm {url}"
            )
            holder.append(ep)
            self._endpoints.append(ep)
            if parse_url(url).mode == "udpout":
                self._greet.append((ep, sid))
        for gsid, url in self.gimbal_urls.items():
            holder = []
            ep = await MavlinkEndpoint.from_url(
                url, on_message=lambda m, a, h=holder: self._on_gimbal_link(m, a, h[0]),
                name=f"bridge-gimbal {url}",
            )
            holder.append(ep)
            self._endpoints.append(ep)
            if parse_url(url).mode == "udpout":
                self._greet_gimbal.append((ep, gsid))
        self._camera_ep = await MavlinkEndpoint.open(
            ("127.0.0.1", 0),
            remote=None,
            learn_remote="never",
            on_message=lambda m, a: self._on_camera_port(m, a),
            name="bridge-camera",
        )
        if self.target_url:
            self._target_ep = await MavlinkEndpoint.from_url(
                self.target_url, on_message=lambda m, a: None, name="bridge-target"
            )
        log.info(
            "camera bridge: telemetry %s, camera -> %s, target -> %s",
            self.telemetry_urls,
            self.camera_out,
            self.target_url,
        )
        return self

    def _greet_links(self) -> None:
        """A HEARTBEAT on every udpout link whose autopilot has not been heard on it yet."""
        heard = {v.endpoint for v in self.vehicles.values()}
        heard_g = {v.gimbal_endpoint for v in self.vehicles.values()}
        for ep, sid in self._greet:
            if ep not in heard:
                ep.send(camera_heartbeat(), sid, MAV_COMP_ID_CAMERA)
        for ep, sid in self._greet_gimbal:
            if ep not in heard_g:
                ep.send(gimbal_heartbeat(), sid, MAV_COMP_ID_GIMBAL)

    def _request_streams(self, now_s: float) -> None:
        """SET_MESSAGE_INTERVAL (REQUESTED_STREAMS_HZ on, SILENCED_STREAMS off) on the links we opened.

        PX4's ACK does not name the message, so the whole set is re-sent every 2 s until as many
        ACCEPTED ACKs as requests came back.
        """
        greeted = {ep for ep, _ in self._greet}
        wanted = [*((m, 1e6 / r) for m, r in REQUESTED_STREAMS_HZ.items()),
                  *((m, -1.0) for m in SILENCED_STREAMS)]
        for v in self.vehicles.values():
            if v.endpoint not in greeted or now_s < v.next_stream_request_s or v.stream_acks >= len(wanted):
                continue
            v.next_stream_request_s = now_s + 2.0
            v.stream_acks = 0
            for msg_id, interval_us in wanted:
                v.endpoint.send(mavlink.MAVLink_command_long_message(
                    v.system_id, _AUTOPILOT, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id,
                    interval_us, 0, 0, 0, 0, 0), v.system_id, MAV_COMP_ID_CAMERA, v.address)

    def close(self) -> None:
        for ep in [*self._endpoints, self._camera_ep, self._target_ep]:
            if ep is not None:
                ep.close()

    async def __aenter__(self) -> CameraBridge:
        return await self.start()

    async def __aexit__(self, *exc) -> None:
        self.close()

    async def run(self, duration_s: float | None = None, stop: asyncio.Event | None = None) -> None:
        """Camera ticks at ``camera.rate_hz``, target telemetry at TARGET_RATE_HZ (bridge time)."""
        if not self._endpoints:
            await self.start()
        stop = stop or asyncio.Event()
        cam_dt = 1.0 / self.scenario.camera.rate_hz
        tgt_dt = 1.0 / TARGET_RATE_HZ
        gim_dt = 1.0 / GIMBAL_STATUS_RATE_HZ
        next_cam = next_tgt = next_hb = next_gim = 0.0
        try:
            while not stop.is_set():
                now = self.now()
                if duration_s is not None and now >= duration_s:
                    break
                if now >= next_tgt:
                    self.publish_target(now, heartbeat=now >= next_hb)
                    if now >= next_hb:
                        self._camera_heartbeats()
                        self._greet_links()
                        next_hb += 1.0
                    self._request_streams(now)
                    next_tgt += tgt_dt
                if self.gimbal_device and now >= next_gim:
                    boot_ms = self._boot_ms(now)
                    for v in self.vehicles.values():
                        if v.gimbal is not None:
                            v.gimbal.tick(now, boot_ms)
                    next_gim = max(next_gim + gim_dt, now)
                if now >= next_cam:
                    self.step(now)
                    next_cam += cam_dt
                if self.world.render_due(now):
                    self._render(now)
                wake = min(next_cam, next_tgt, next_gim if self.gimbal_device else math.inf)
                delay = max(0.0, (wake - self.now()) / self.speed)
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), timeout=delay)
        finally:
            self.close()
            self.world.close()

    # ---- telemetry in --------------------------------------------------------------------------
    def _vehicle(self, msg, addr: Address, ep: MavlinkEndpoint) -> ExternalVehicle | None:
        sid = msg.get_srcSystem()
        if sid == self.scenario.target.system_id:
            return None
        v = self.vehicles.get(sid)
        if v is None:
            v = self.vehicles[sid] = ExternalVehicle(sid, ep, addr)
            log.info("camera bridge: autopilot %d at %s:%d", sid, *addr)
            if self.gimbal_device:
                v.gimbal = GimbalDevice(sid, lambda m, v=v: self._send_gimbal(v, m),
                                        pitch_rad=self._default_pitch, status_rate_hz=GIMBAL_STATUS_RATE_HZ)
        if not self.gimbal_urls or ep not in [e for e, _ in self._greet_gimbal]:
            v.endpoint, v.address = ep, addr
        return v

    def _send_gimbal(self, v: ExternalVehicle, msg) -> None:
        """Device messages go back where the manager talks to us (a gimbal link, else telemetry)."""
        if v.gimbal_endpoint is not None:
            v.gimbal_endpoint.send(msg, v.system_id, MAV_COMP_ID_GIMBAL, v.gimbal_address)
        elif not self.gimbal_urls:
            v.endpoint.send(msg, v.system_id, MAV_COMP_ID_GIMBAL, v.address)

    def _on_gimbal_link(self, msg, addr: Address, ep: MavlinkEndpoint) -> None:
        """Gimbal-link traffic: only the gimbal manager's messages to the device are used."""
        if msg.get_srcComponent() != _AUTOPILOT or msg.get_type() not in _GIMBAL_MANAGER_TO_DEVICE:
            return
        sid = msg.get_srcSystem()
        v = self.vehicles.get(sid)
        if v is None:  # gimbal link heard before telemetry: known once its telemetry arrives
            return
        v.gimbal_endpoint, v.gimbal_address = ep, addr
        if v.gimbal is not None:
            now = self.now()
            v.gimbal.on_message(msg, now, self._boot_ms(now))

    def _on_message(self, msg, addr: Address, ep: MavlinkEndpoint) -> None:
        t = msg.get_type()
        comp = msg.get_srcComponent()
        self.received[t] += 1
        if t == "COMMAND_LONG" and msg.target_component == MAV_COMP_ID_CAMERA:
            self._answer_command(msg, lambda m, s, c: ep.send(m, s, c, addr))
            return
        if (t in _GIMBAL_MANAGER_TO_DEVICE and comp == _AUTOPILOT and self.gimbal_device
                and not self.gimbal_urls):  # the device shares the telemetry link
            v = self._vehicle(msg, addr, ep)
            if v is not None and v.gimbal is not None:
                v.gimbal.on_message(msg, self.now(), self._boot_ms(self.now()))
            return
        if t == "COMMAND_ACK" and msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            v = self.vehicles.get(msg.get_srcSystem())
            if v is not None and msg.result == mavlink.MAV_RESULT_ACCEPTED:
                v.stream_acks += 1
            return
        if t == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            if self.gimbal_device:
                return  # our own device's state is the camera pose
            v = self._vehicle(msg, addr, ep)
            if v is not None and all(math.isfinite(x) for x in msg.q) and any(msg.q):
                v.gimbal_q_wxyz = np.array(msg.q, float)
                v.gimbal_earth_yaw = bool(msg.flags & mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME)
                v.gimbal_time_s = self.now()
            return
        if comp != _AUTOPILOT:
            return
        if t == "GLOBAL_POSITION_INT" and self.pose == "auto":
            v = self._vehicle(msg, addr, ep)
            if v is not None:
                v.pos_ned_m = global_position_int_to_ned(msg.lat, msg.lon, msg.alt, *self._home_e7)
                v.pos_from_global = True
                v.pos_time_s = self.now()
        elif t == "LOCAL_POSITION_NED":
            v = self._vehicle(msg, addr, ep)
            if v is not None and not v.pos_from_global:
                p = np.array([msg.x, msg.y, msg.z], float)
                if np.all(np.isfinite(p)):
                    v.pos_ned_m, v.pos_time_s = p, self.now()
        elif t == "ATTITUDE":
            v = self._vehicle(msg, addr, ep)
            if v is not None and math.isfinite(msg.yaw):
                v.yaw_rad, v.att_time_s = float(msg.yaw), self.now()
                if v.gimbal is not None:
                    v.gimbal.set_vehicle_yaw(v.yaw_rad, v.att_time_s)
        elif t == "HEARTBEAT" and msg.type != mavlink.MAV_TYPE_GCS:
            v = self._vehicle(msg, addr, ep)
            if v is None:
                return
            custom = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
            v.offboard = custom and decode_custom_mode(msg.custom_mode)[0] == _OFFBOARD
            if v.offboard and not self.target.started:
                now = self.now()
                self.target.start(now)
                log.info("camera bridge: vehicle %d in OFFBOARD at %.2f s: target started", v.system_id, now)

    def _on_camera_port(self, msg, addr: Address) -> None:
        """Agents may answer to the camera's source port: serve commands addressed to component 100."""
        if msg.get_type() == "COMMAND_LONG" and msg.target_component == MAV_COMP_ID_CAMERA:
            assert self._camera_ep is not None
            ep = self._camera_ep
            self._answer_command(msg, lambda m, s, c: ep.send(m, s, c, addr))

    def _answer_command(self, msg, send: Callable) -> None:
        sid = msg.target_system
        if sid not in self.vehicles:
            return
        cmd = msg.command
        result = mavlink.MAV_RESULT_UNSUPPORTED
        if (
            cmd == mavlink.MAV_CMD_REQUEST_MESSAGE
            and int(msg.param1) == mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION
        ):
            result = mavlink.MAV_RESULT_ACCEPTED
        elif cmd in (
            mavlink.MAV_CMD_CAMERA_TRACK_POINT,
            mavlink.MAV_CMD_CAMERA_TRACK_RECTANGLE,
            mavlink.MAV_CMD_CAMERA_STOP_TRACKING,
        ):
            result = mavlink.MAV_RESULT_ACCEPTED
        send(
            mavlink.MAVLink_command_ack_message(
                cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            ),
            sid,
            MAV_COMP_ID_CAMERA,
        )
        if result == mavlink.MAV_RESULT_ACCEPTED and cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            send(
                camera_information_message(
                    self.cam_model, self.scenario.camera.sensor_width_mm, self._boot_ms(self.now())
                ),
                sid,
                MAV_COMP_ID_CAMERA,
            )

    # ---- outputs -------------------------------------------------------------------------------
    def _send_camera(self, v: ExternalVehicle, msg) -> None:
        if self.camera_out == "autopilot":
            v.endpoint.send(msg, v.system_id, MAV_COMP_ID_CAMERA, v.address)
        else:
            assert self._camera_ep is not None
            port = self.agent_ports.get(v.system_id, self.agent_base_port + v.system_id - 1)
            self._camera_ep.send(msg, v.system_id, MAV_COMP_ID_CAMERA, (self.agent_host, port))

    def _camera_heartbeats(self) -> None:
        for v in self.vehicles.values():
            self._send_camera(v, camera_heartbeat())

    def publish_target(self, now_s: float, heartbeat: bool) -> TargetState:
        state = self.world.update_target(now_s)
        self.last_target = state
        if self._target_ep is not None:
            for m in target_messages(state, self.scenario, self._boot_ms(now_s), heartbeat):
                self._target_ep.send(m, self.scenario.target.system_id, _AUTOPILOT)
        return state

    def _fresh(self, now_s: float) -> list[ExternalVehicle]:
        return [
            v for v in self.vehicles.values() if v.pos_ned_m is not None and now_s - v.pos_time_s < STALE_S
        ]

    def _render(self, now_s: float) -> None:
        """Frames for every fresh vehicle, rendered off the event loop (skipped while one is running)."""
        fresh = self._fresh(now_s)
        if self._render_busy or not fresh or self.last_target is None:
            return
        att = [v.camera_attitude(now_s, self._default_pitch) for v in fresh]
        args = (
            [v.system_id for v in fresh],
            np.array([v.pos_ned_m for v in fresh]),
            np.array([a[0] for a in att]),
            np.array([a[1] for a in att]),
            int(now_s * 1e6),
        )
        self._render_busy = True

        def work() -> None:
            try:
                self.world.render_and_send(*args)
            finally:
                self._render_busy = False

        asyncio.get_running_loop().run_in_executor(None, work)

    def step(self, now_s: float) -> int:
        """One camera frame for every vehicle with a fresh pose; returns the number of detections sent."""
        if self.last_target is None:
            self.last_target = self.world.update_target(now_s)
        fresh = self._fresh(now_s)
        if not fresh:
            return 0
        att = [v.camera_attitude(now_s, self._default_pitch) for v in fresh]
        dets = self.world.detections(
            now_s,
            [v.system_id for v in fresh],
            np.array([v.pos_ned_m for v in fresh]),
            np.array([a[0] for a in att]),
            np.array([a[1] for a in att]),
        )
        n = 0
        for v, det in zip(fresh, dets, strict=True):
            if det is not None:
                self._send_camera(v, tracking_message(det))
                v.sent += 1
                n += 1
        return n

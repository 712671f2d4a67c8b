"""Bridge mode (``sim-bridge camera``): the synthetic camera and target for *external* autopilots.

The bridge attaches :mod:`sim_bridge.camera` and :mod:`sim_bridge.target` to autopilots it does not
simulate — PX4 SITL instances, or another ``sim-bridge run`` whose scenario has ``camera.enabled:
false`` — by reading their poses from MAVLink telemetry, so agents fly real PX4 firmware with
emulated vision.  It uses the project's one MAVLink/UDP layer (:mod:`swarm_ctl.link.transport`).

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
* with ``camera.render: true``, rendered frames (:mod:`sim_bridge.render`) at ``render_rate_hz`` to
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
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.camera import MAV_COMP_ID_CAMERA, camera_information_message, tracking_message
from sim_bridge.scenario import Scenario, resolve_scenario
from sim_bridge.target import Target, TargetState
from sim_bridge.world import World
from swarm_ctl.config import validate
from swarm_ctl.geometry.frames import (
    euler_zyx_from_rot,
    global_position_int_to_ned,
    ned_to_global_position_int,
    rot_from_quat_wxyz,
)
from swarm_ctl.link.px4_modes import decode_custom_mode
from swarm_ctl.link.transport import Address, MavlinkEndpoint

__all__ = ["CameraBridge", "ExternalVehicle", "target_messages", "add_camera_subcommand", "run_bridge"]

log = logging.getLogger(__name__)

STALE_S = 0.5
TARGET_RATE_HZ = 10.0
_AUTOPILOT = mavlink.MAV_COMP_ID_AUTOPILOT1
_OFFBOARD = mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD


@dataclass
class ExternalVehicle:
    """What the bridge knows of one external autopilot (times on the bridge clock, seconds)."""

    system_id: int
    endpoint: MavlinkEndpoint
    address: Address
    pos_ned_m: np.ndarray | None = None
    pos_time_s: float = -math.inf
    pos_from_global: bool = False
    yaw_rad: float = 0.0
    att_time_s: float = -math.inf
    gimbal_q_wxyz: np.ndarray | None = None
    gimbal_earth_yaw: bool = True
    gimbal_time_s: float = -math.inf
    offboard: bool = False
    sent: int = 0
    stats: dict[str, int] = field(default_factory=dict)

    def camera_attitude(self, now_s: float, default_pitch_rad: float) -> tuple[float, float]:
        """Earth-frame (yaw, pitch) of the camera: gimbal status if fresh, else the fixed mount."""
        if self.gimbal_q_wxyz is not None and now_s - self.gimbal_time_s < STALE_S:
            yaw, pitch, _ = euler_zyx_from_rot(rot_from_quat_wxyz(self.gimbal_q_wxyz))
            if not self.gimbal_earth_yaw:
                yaw = yaw + self.yaw_rad
            return float(yaw), float(pitch)
        return self.yaw_rad, default_pitch_rad


def target_messages(
    state: TargetState, scenario: Scenario, time_boot_ms: int, heartbeat: bool
) -> list[mavlink.MAVLink_message]:
    """The target's own telemetry: [HEARTBEAT], LOCAL_POSITION_NED, GLOBAL_POSITION_INT (NED about home).

    Send them as (``scenario.target.system_id``, component 1).  GLOBAL_POSITION_INT ``hdg`` is the
    heading in cdeg (0..35999), ``relative_alt`` mm above home.
    """
    h = scenario.home
    home_e7 = (int(round(h.lat_deg * 1e7)), int(round(h.lon_deg * 1e7)), int(round(h.alt_m * 1000)))
    p, v = state.pos_ned_m, state.vel_ned_m_s
    lat, lon, alt_mm = ned_to_global_position_int(p, *home_e7)
    hdg = int(round(math.degrees(state.heading_rad) * 100)) % 36000
    out: list[mavlink.MAVLink_message] = []
    if heartbeat:
        out.append(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_GROUND_ROVER,
                mavlink.MAV_AUTOPILOT_GENERIC,
                0,
                0,
                mavlink.MAV_STATE_ACTIVE,
                3,
            )
        )
    out.append(
        mavlink.MAVLink_local_position_ned_message(
            time_boot_ms, float(p[0]), float(p[1]), float(p[2]), float(v[0]), float(v[1]), float(v[2])
        )
    )
    out.append(
        mavlink.MAVLink_global_position_int_message(
            time_boot_ms,
            lat,
            lon,
            alt_mm,
            int(round(-p[2] * 1000)),
            int(round(v[0] * 100)),
            int(round(v[1] * 100)),
            int(round(v[2] * 100)),
            hdg,
        )
    )
    return out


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
    ) -> None:
        if camera_out not in ("agent", "autopilot"):
            raise ValueError(f"camera_out must be 'agent' or 'autopilot', got {camera_out!r}")
        if pose not in ("auto", "local"):
            raise ValueError(f"pose must be 'auto' or 'local', got {pose!r}")
        if not telemetry_urls:
            raise ValueError("at least one telemetry URL is needed")
        self.scenario = scenario
        self.telemetry_urls = list(telemetry_urls)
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
        for url in self.telemetry_urls:
            holder: list[MavlinkEndpoint] = []
            ep = await MavlinkEndpoint.from_url(
                url, on_message=lambda m, a, h=holder: self._on_message(m, a, h[0]), name=f"bridge-tm {url}"
            )
            holder.append(ep)
            self._endpoints.append(ep)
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
        next_cam = next_tgt = next_hb = 0.0
        try:
            while not stop.is_set():
                now = self.now()
                if duration_s is not None and now >= duration_s:
                    break
                if now >= next_tgt:
                    self.publish_target(now, heartbeat=now >= next_hb)
                    if now >= next_hb:
                        self._camera_heartbeats()
                        next_hb += 1.0
                    next_tgt += tgt_dt
                if now >= next_cam:
                    self.step(now)
                    next_cam += cam_dt
                if self.world.render_due(now):
                    self._render(now)
                wake = min(next_cam, next_tgt)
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
        v.endpoint, v.address = ep, addr
        return v

    def _on_message(self, msg, addr: Address, ep: MavlinkEndpoint) -> None:
        t = msg.get_type()
        comp = msg.get_srcComponent()
        if t == "COMMAND_LONG" and msg.target_component == MAV_COMP_ID_CAMERA:
            self._answer_command(msg, lambda m, s, c: ep.send(m, s, c, addr))
            return
        if t == "GIMBAL_DEVICE_ATTITUDE_STATUS":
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
            self._send_camera(
                v,
                mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
                ),
            )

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


# ---- command line (wired by sim_bridge/cli.py) ---------------------------------------------------
def add_camera_subcommand(subparsers) -> argparse.ArgumentParser:
    """Add ``camera`` to an argparse sub-parser set; ``run_bridge(args)`` runs it."""
    p = subparsers.add_parser(
        "camera", help="synthetic camera + target for external autopilots (bridge mode)"
    )
    p.add_argument(
        "--scenario", default=None, help="scenario name in configs/ or a YAML path (default: paper)"
    )
    p.add_argument(
        "--telemetry",
        action="append",
        default=[],
        metavar="URL",
        help="MAVLink telemetry source, e.g. udpin://127.0.0.1:14550 (repeatable)",
    )
    p.add_argument(
        "--telemetry-base-port",
        type=int,
        default=None,
        help="listen on udpin://127.0.0.1:PORT+i for i < --vehicles (PX4 SITL onboard link: 14030)",
    )
    p.add_argument("--vehicles", type=int, default=None, help="number of vehicles (default: the scenario's)")
    p.add_argument("--agent-host", default="127.0.0.1")
    p.add_argument(
        "--agent-base-port",
        type=int,
        default=14540,
        help="camera messages of system id s go to agent-base-port + s - 1 (with --camera-out agent)",
    )
    p.add_argument("--camera-out", choices=("agent", "autopilot"), default="agent")
    p.add_argument("--target-out", default="udpout://127.0.0.1:14550", help="where the target system is sent")
    p.add_argument("--pose", choices=("auto", "local"), default="auto")
    p.add_argument("--speed", type=float, default=1.0, help="bridge clock factor (match the autopilots')")
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds of bridge time")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("-v", "--verbose", action="count", default=0)
    p.set_defaults(func=run_bridge)
    return p


def _bridge_from_args(args) -> CameraBridge:
    sc = resolve_scenario(args.scenario)
    if args.seed is not None:
        sc = validate(Scenario, {**sc.model_dump(), "seed": args.seed}, source="--seed")
    urls = list(args.telemetry)
    n = args.vehicles if args.vehicles is not None else sc.vehicles.n
    if args.telemetry_base_port is not None:
        urls += [f"udpin://127.0.0.1:{args.telemetry_base_port + i}" for i in range(n)]
    if not urls:
        urls = ["udpin://127.0.0.1:14030"]
    return CameraBridge(
        sc,
        telemetry_urls=urls,
        agent_host=args.agent_host,
        agent_base_port=args.agent_base_port,
        camera_out=args.camera_out,
        target_url=args.target_out or None,
        pose=args.pose,
        speed=args.speed,
    )


def run_bridge(args) -> int:
    """Entry point of ``sim-bridge camera`` (owns the event loop; SIGINT/SIGTERM stop cleanly)."""
    bridge = _bridge_from_args(args)

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, stop.set)
        await bridge.start()
        t0 = time.monotonic()
        await bridge.run(args.duration, stop)
        log.info(
            "camera bridge: %.1f s, detections sent %s",
            time.monotonic() - t0,
            {s: v.sent for s, v in bridge.vehicles.items()},
        )

    asyncio.run(main())
    return 0

"""One emulated vehicle's MAVLink-facing state: links, message dispatch, gimbal, camera component.

A :class:`SimVehicle` is index ``i`` of the shared :class:`~sim_bridge.world.dynamics.Fleet`; it owns its
PX4 mode machine (:class:`~sim_bridge.autopilot.commander.Px4Autopilot`), its parameters, and one
:class:`Link` per UDP endpoint (offboard-API and GCS), each with its own stream scheduler.
Replies go out on the link the request came in on; STATUSTEXT and telemetry on every link.

Components: autopilot ``compid 1`` (also the gimbal manager and, as PX4 with a non-MAVLink gimbal,
the gimbal device reporting GIMBAL_DEVICE_ATTITUDE_STATUS with ``gimbal_device_id = 1``), camera
``compid 100`` (HEARTBEAT MAV_TYPE_CAMERA, CAMERA_INFORMATION, CAMERA_TRACKING_IMAGE_STATUS).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.autopilot.commander import Px4Autopilot
from sim_bridge.autopilot.mission import MissionStore
from sim_bridge.autopilot.modes import Px4Timing, base_mode_flags, custom_mode
from sim_bridge.autopilot.params import ParamStore
from sim_bridge.mavlink import builders, commands
from sim_bridge.mavlink.fleet_payloads import VECTORISED_CRC_EXTRA, FleetStreams
from sim_bridge.mavlink.framing import frame_v2, payload
from sim_bridge.mavlink.link import Link
from sim_bridge.mavlink.msgids import HEARTBEAT, HOME_POSITION
from sim_bridge.mavlink.snapshot import GeoCache, Snapshot
from sim_bridge.world.battery import BatteryBank
from sim_bridge.world.dynamics import Fleet
from swarm_ctl.wire.ratelog import RateLimitedLog

M = mavlink2
COMP_AUTOPILOT = M.MAV_COMP_ID_AUTOPILOT1
COMP_CAMERA = M.MAV_COMP_ID_CAMERA

#: PX4 v1.15.0 release: major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_OFFICIAL
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL
#: PX4 SITL's AUTOPILOT_VERSION capabilities (measured) minus FTP and SET_ATTITUDE_TARGET, which the
#: emulator does not serve (claiming them would make QGroundControl/MAVSDK use them)
CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | M.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
)

_CAMERA_HEARTBEAT_ARGS = (M.MAV_TYPE_CAMERA, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3)
#: the camera component's HEARTBEAT never changes: serialised once
_CAMERA_HEARTBEAT = payload(M.MAVLink_heartbeat_message, _CAMERA_HEARTBEAT_ARGS)
_UNCACHED = object()


class SimVehicle:
    """MAVLink face of vehicle ``i`` (system id ``sysid``)."""

    def __init__(
        self,
        i: int,
        sysid: int,
        fleet: Fleet,
        *,
        battery: BatteryBank,
        geo: GeoCache,
        snapshot: Snapshot | None = None,
        airborne: bool,
        boot_t: float = 0.0,
        timing: Px4Timing | None = None,
        param_overrides: dict[str, float] | None = None,
        defer: Callable[[float, Callable[[], None]], None] | None = None,
        camera_enabled: bool = True,
        camera_info: Callable[[int], object] | None = None,
        video_info: Callable[[], object] | None = None,
        log_interval_s: float = 10.0,
        own_origin: bool = True,
    ) -> None:
        self.i = i
        self.sysid = sysid
        self.fleet = fleet
        self.battery = battery
        self.geo = geo
        self.snap = snapshot if snapshot is not None else Snapshot()
        if snapshot is None:
            self.snap.update(0, fleet)
        self.boot_t = boot_t
        self.links: list[Link] = []
        self.faults = RateLimitedLog(
            __import__("logging").getLogger(f"{__name__}.sys{sysid}"), log_interval_s
        )
        self.params = ParamStore(param_overrides, on_change=self._param_changed)
        self.missions = MissionStore(sysid)
        self.params.force("MAV_SYS_ID", sysid)
        home_lat, home_lon, home_alt = geo.home
        self.home_alt_m = float(home_alt)  # AMSL of the scenario home (NED origin)
        self.home_down_m = fleet.ground_down_m
        # EKF origin of this vehicle in the fleet frame: its spawn point on the ground, as every PX4
        # instance has its own (LOCAL_POSITION_NED, HOME_POSITION x/y/z and setpoints are about it);
        # own_origin=False: the scenario home for all (one shared local frame, not PX4's behaviour)
        self.origin_ned_m = self._ground_below() if own_origin else np.array([0.0, 0.0, fleet.ground_down_m])
        self._origin = self.origin_ned_m.tolist()
        from swarm_ctl.geometry.frames import ned_to_geodetic

        olat, olon, oalt = ned_to_geodetic(self.origin_ned_m, *geo.home)
        #: GPS_GLOBAL_ORIGIN (degE7, degE7, mm AMSL)
        self.origin_geo = (
            int(round(float(olat) * 1e7)),
            int(round(float(olon) * 1e7)),
            int(round(float(oalt) * 1e3)),
        )
        self.autopilot = Px4Autopilot(
            i,
            fleet,
            self.params,
            home_ned_m=self._ground_below(),
            airborne=airborne,
            timing=timing,
            statustext=self.statustext,
            boot_t=boot_t,
        )
        self._home_geo_for(self.autopilot.home_ned_m)
        self.defer = defer or (lambda delay, fn: fn())
        self.camera_enabled = camera_enabled
        self.camera_tracking = True
        self._camera_info = camera_info
        self._video_info = video_info
        self.gimbal_device_id = 1
        #: false (scenario vehicles.gimbal): no gimbal — no GIMBAL_* messages, gimbal input ignored
        self.has_gimbal = not bool(fleet.camera_fixed[i])
        #: wall seconds between sampling and sending telemetry/camera output (physics.latency_s / speed)
        self.output_delay_s = 0.0
        self._cmd_window_t = -math.inf
        self._cmd_count = 0
        for name in self.params.names():
            self._param_changed(name, self.params[name])

    # ---- helpers used by telemetry / commands --------------------------------------------------
    def _ground_below(self) -> np.ndarray:
        p = self.fleet.pos_ned_m[self.i].copy()
        p[2] = self.fleet.ground_down_m
        return p

    def _home_geo_for(self, home_ned: np.ndarray) -> None:
        from swarm_ctl.geometry.frames import ned_to_geodetic

        lat, lon, alt = ned_to_geodetic(home_ned, *self.geo.home)
        self.home_geo = (
            int(round(float(lat) * 1e7)),
            int(round(float(lon) * 1e7)),
            int(round(float(alt) * 1e3)),
        )
        self._home_geo_src = home_ned.copy()

    def to_local(self, p_fleet) -> list[float]:
        """Fleet-frame NED -> this vehicle's local frame (about its EKF origin)."""
        o = self._origin
        return [p_fleet[0] - o[0], p_fleet[1] - o[1], p_fleet[2] - o[2]]

    def reported_pos(self) -> np.ndarray:
        f = self.fleet
        return f.pos_ned_m[self.i] + f.gps_err_ned_m[self.i] if f.gps_noise_m > 0 else f.pos_ned_m[self.i]

    def base_mode(self) -> int:
        return base_mode_flags(self.autopilot.nav, self.autopilot.armed)

    def custom_mode(self) -> int:
        return custom_mode(self.autopilot.nav)

    def build(self, msgid: int, t: float):
        self._refresh_home()
        return builders.build(msgid, self, t)

    def _refresh_home(self) -> None:
        if not np.array_equal(self._home_geo_src, self.autopilot.home_ned_m):
            self._home_geo_for(self.autopilot.home_ned_m)

    def autopilot_version(self):
        uid = 0x5157_0000_0000 + self.sysid
        return M.MAVLink_autopilot_version_message(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid
        )

    def camera_heartbeat(self):
        return M.MAVLink_heartbeat_message(*_CAMERA_HEARTBEAT_ARGS)

    def camera_information(self, t: float):
        if self._camera_info is None:
            return None
        return self._camera_info(int((t - self.boot_t) * 1000))

    def video_stream_information(self):
        """VIDEO_STREAM_INFORMATION of the camera's standard stream, or None (camera protocol)."""
        return None if self._video_info is None else self._video_info()

    def command_budget(self, t: float) -> bool:
        if t - self._cmd_window_t >= 1.0:
            self._cmd_window_t = t
            self._cmd_count = 0
        self._cmd_count += 1
        return self._cmd_count <= commands.COMMAND_BUDGET_PER_S

    def set_gimbal(
        self, pitch_rad: float, yaw_rad: float, pitch_rate: float, yaw_rate: float, flags: int
    ) -> None:
        """Gimbal manager input (NaN = ignore that value; YAW_LOCK flag = earth-frame yaw)."""
        if not self.has_gimbal:
            return
        f, i = self.fleet, self.i
        lock = bool(flags & M.GIMBAL_MANAGER_FLAGS_YAW_LOCK)
        if math.isfinite(pitch_rad):
            f.gimbal_sp_pitch_rad[i] = pitch_rad
        elif math.isfinite(pitch_rate):
            f.gimbal_sp_pitch_rad[i] = np.nan
            f.gimbal_sp_pitch_rate_rad_s[i] = pitch_rate
        if math.isfinite(yaw_rad):
            f.gimbal_yaw_lock[i] = lock
            f.gimbal_sp_yaw_rad[i] = yaw_rad
        elif math.isfinite(yaw_rate):
            f.gimbal_yaw_lock[i] = True
            f.gimbal_sp_yaw_rad[i] = np.nan
            f.gimbal_sp_yaw_rate_rad_s[i] = yaw_rate

    def _param_changed(self, name: str, value: float) -> None:
        f, i = self.fleet, self.i
        if name == "MPC_XY_VEL_MAX":
            f.max_speed_xy_m_s[i] = value
        elif name == "MPC_Z_VEL_MAX_UP":
            f.max_speed_up_m_s[i] = value
        elif name == "MPC_Z_VEL_MAX_DN":
            f.max_speed_down_m_s[i] = value
        elif name == "MPC_ACC_HOR_MAX":
            f.max_acc_xy_m_s2[i] = value
        elif name == "MPC_TILTMAX_AIR":
            f.max_tilt_rad[i] = math.radians(value)
        elif name == "MPC_YAWRAUTO_MAX":
            f.max_yaw_rate_rad_s[i] = math.radians(value)
        elif name == "MNT_RATE_PITCH":
            f.gimbal_rate_rad_s[i] = math.radians(value)
        elif name == "BAT1_CAPACITY":
            self.battery.capacity_mah[i] = value

    # ---- output --------------------------------------------------------------------------------
    def send(
        self, link: Link, msg, compid: int = COMP_AUTOPILOT, addr: tuple[str, int] | None = None
    ) -> None:
        """Send on ``link`` to ``addr``, else to the sender of the message being handled, else the remote."""
        link.endpoint.send(msg, self.sysid, compid, addr or link.reply_to)

    def send_many(self, link: Link, msgs, compid: int = COMP_AUTOPILOT) -> None:
        """Send a burst (e.g. ~900 PARAM_VALUEs) to the requester packed several per datagram, as PX4
        does, so it fits a client's socket buffer."""
        ep, dest = link.endpoint, link.reply_to
        buf = bytearray()
        for m in msgs:
            frame = ep.pack(m, self.sysid, compid)
            if buf and len(buf) + len(frame) > ep.max_datagram_bytes:
                ep.send_bytes(bytes(buf), dest)
                buf.clear()
            buf += frame
        if buf:
            ep.send_bytes(bytes(buf), dest)

    def broadcast(self, msg, compid: int = COMP_AUTOPILOT) -> None:
        for link in self.links:
            link.endpoint.queue(msg, self.sysid, compid)
            link.endpoint.flush(link.peers(link.peer_t))  # rare (STATUSTEXT): the last peer, if any

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT; longer than 50 bytes -> chunks with one ``id`` and ``chunk_seq`` (as PX4 sends)."""
        raw = text.encode()
        if len(raw) <= 50:
            self.broadcast(M.MAVLink_statustext_message(severity, raw, 0, 0))
            return
        self._text_id = getattr(self, "_text_id", 0) % 65535 + 1
        for k in range(0, len(raw), 50):
            self.broadcast(M.MAVLink_statustext_message(severity, raw[k : k + 50], self._text_id, k // 50))

    def stream_payload(self, msgid: int, t: float):
        """Stream ``msgid``'s payload now, built for this vehicle alone (a
        :class:`~sim_bridge.mavlink.framing.Payload`; the
        :data:`~sim_bridge.mavlink.fleet_payloads.VECTORISED` ones come from
        :class:`~sim_bridge.mavlink.fleet_payloads.FleetStreams`), or None (GIMBAL_* without a gimbal)."""
        if msgid == HOME_POSITION:
            self._refresh_home()
        return builders.build_payload(msgid, self, t)

    # ---- input ---------------------------------------------------------------------------------
    def handle(self, msg, link: Link, t: float) -> None:
        """Dispatch one parsed message received on ``link`` (:data:`MESSAGE_HANDLERS` by message type;
        HEARTBEAT from GCS / companions and anything else: ignored)."""
        mtype = msg.get_type()
        target = getattr(msg, "target_system", None)
        if target is not None and target not in (0, self.sysid):
            return  # for another system (normal on a shared GCS port)
        handler = MESSAGE_HANDLERS.get(mtype)
        if handler is None and mtype.startswith("MISSION_"):
            handler = _on_mission
        if handler is not None:
            handler(self, msg, link, t)


# ---- message-type -> handler table ------------------------------------------------------------
def _on_setpoint(v: SimVehicle, msg, link: Link, t: float) -> None:
    if getattr(msg, "target_system", None) != v.sysid:
        return
    sp = commands.parse_setpoint(v, msg)
    if sp is not None:
        v.autopilot.on_setpoint(t, sp)


def _on_command(v: SimVehicle, msg, link: Link, t: float) -> None:
    commands.handle_command(v, msg, link, t)


def _on_param(v: SimVehicle, msg, link: Link, t: float) -> None:
    if getattr(msg, "target_component", 0) not in (0, COMP_AUTOPILOT):
        return
    v.send_many(link, v.params.handle(msg))


def _on_mission(v: SimVehicle, msg, link: Link, t: float) -> None:
    if getattr(msg, "target_system", None) != v.sysid or getattr(msg, "target_component", 1) not in (
        0,
        COMP_AUTOPILOT,
    ):
        return
    v.missions.handle(msg, lambda out: v.send(link, out))


def _on_timesync(v: SimVehicle, msg, link: Link, t: float) -> None:
    reply = builders.timesync_reply(msg, int((t - v.boot_t) * 1e9))
    if reply is not None:
        v.send(link, reply)


def _on_gimbal_pitchyaw(v: SimVehicle, msg, link: Link, t: float) -> None:
    commands.handle_gimbal_set_pitchyaw(v, msg)


def _on_gimbal_attitude(v: SimVehicle, msg, link: Link, t: float) -> None:
    commands.handle_gimbal_set_attitude(v, msg)


def _on_unsupported_setpoint(v: SimVehicle, msg, link: Link, t: float) -> None:
    v.faults.fault("unsupported setpoint message", msg.get_type())


#: message type -> ``handler(vehicle, msg, link, t)`` (MISSION_* all go to the mission protocol)
MESSAGE_HANDLERS: dict[str, Callable[[SimVehicle, object, Link, float], None]] = {
    "SET_POSITION_TARGET_LOCAL_NED": _on_setpoint,
    "COMMAND_LONG": _on_command,
    "COMMAND_INT": _on_command,
    "PARAM_REQUEST_LIST": _on_param,
    "PARAM_REQUEST_READ": _on_param,
    "PARAM_SET": _on_param,
    "TIMESYNC": _on_timesync,
    "GIMBAL_MANAGER_SET_PITCHYAW": _on_gimbal_pitchyaw,
    "GIMBAL_MANAGER_SET_ATTITUDE": _on_gimbal_attitude,
    "SET_POSITION_TARGET_GLOBAL_INT": _on_unsupported_setpoint,
    "SET_ATTITUDE_TARGET": _on_unsupported_setpoint,
}


def emit_fleet_telemetry(
    vehicles: Sequence[SimVehicle], fleet_streams: FleetStreams, t: float
) -> None:
    """Send every stream due at ``t`` on every link of every vehicle: one datagram per link and tick
    (more when it would exceed the endpoint's limit), as PX4 batches its UDP output.

    Each payload is serialised once per tick and vehicle (the
    :data:`~sim_bridge.mavlink.fleet_payloads.VECTORISED` high-rate streams fleet-wide,
    :meth:`~sim_bridge.mavlink.fleet_payloads.FleetStreams.payload_data`) and framed per link
    (:func:`frame_v2`) with the link's autopilot sequence numbers, in the order PX4's would be: the
    link's due streams in order, the camera's HEARTBEAT right after the autopilot's. Unsigned, as PX4
    SITL's links (PX4 ignores SETUP_SIGNING; so does the emulator).
    """
    extras = VECTORISED_CRC_EXTRA
    for v in vehicles:
        cache: dict[int, tuple[int, bytes] | None] = {}
        sysid, i = v.sysid, v.i
        for link in v.links:
            due = link.scheduler.due(t)
            if not due:
                continue
            ep = link.endpoint
            if not ep.can_queue():
                ep.stats.dropped_no_remote += len(due)
                continue
            mav = ep.codec(sysid, COMP_AUTOPILOT)
            seq = mav.seq
            frames = []
            for msgid in due:
                item = cache.get(msgid, _UNCACHED)
                if item is _UNCACHED:
                    extra = extras.get(msgid)
                    if extra is not None:
                        item = (extra, fleet_streams.payload_data(msgid, i))
                    else:
                        p = v.stream_payload(msgid, t)
                        item = None if p is None else (p.crc_extra, p.data)
                    cache[msgid] = item
                if item is None:  # not built for this vehicle (GIMBAL_* without a gimbal)
                    continue
                frames.append(frame_v2(seq & 0xFF, sysid, COMP_AUTOPILOT, msgid, item[0], item[1]))
                seq += 1
                if msgid == HEARTBEAT and v.camera_enabled:
                    frames.append(ep.pack(_CAMERA_HEARTBEAT, sysid, COMP_CAMERA))
            mav.seq = seq & 0xFF
            ep.send_frames(frames, link.peers(t), v.output_delay_s)


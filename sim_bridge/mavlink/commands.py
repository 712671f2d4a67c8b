"""COMMAND_LONG / COMMAND_INT -> COMMAND_ACK, setpoints and gimbal input, as PX4 answers them.

Sources: PX4 ``src/modules/mavlink/mavlink_receiver.cpp`` (command routing, REQUEST_MESSAGE:
message first, then ACK; SET_POSITION_TARGET_LOCAL_NED type_mask/frame handling),
``Commander.cpp`` (arm, mode, takeoff/land/RTL results), ``gimbal`` module (gimbal manager v2),
mavlink ``common.xml`` (MAV_CMD_* parameters).  MAV_RESULT choices:

* ACCEPTED / TEMPORARILY_REJECTED / DENIED from the mode machine (:mod:`sim_bridge.autopilot.commander`);
* SET_MESSAGE_INTERVAL on HEARTBEAT (or a message this link cannot stream) -> FAILED (as PX4);
* REQUEST_MESSAGE of a message we cannot produce -> DENIED (PX4 ``handle_request_message_command``);
* anything unknown -> UNSUPPORTED.

Bad input never raises: NaN/inf in used setpoint fields, unsupported frames or type masks, and
command floods are refused and logged once per kind (:class:`swarm_ctl.wire.udp.RateLimitedLog`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.autopilot.commander import Px4Autopilot
from sim_bridge.autopilot.modes import (
    ACCEPTED,
    DENIED,
    FAILED,
    FORCE_MAGIC,
    LAND,
    RTL,
    UNSUPPORTED,
    OffboardSetpoint,
)
from sim_bridge.mavlink.build_system import available_modes
from sim_bridge.mavlink.builders import BUILDABLE
from sim_bridge.mavlink.link import Link
from sim_bridge.mavlink.msgids import AVAILABLE_MODES
from sim_bridge.mavlink.snapshot import GeoCache
from sim_bridge.world.dynamics import Fleet
from swarm_ctl.geometry.frames import geodetic_to_ned
from swarm_ctl.wire.ratelog import RateLimitedLog

M = mavlink2
COMP_AUTOPILOT = M.MAV_COMP_ID_AUTOPILOT1
COMP_CAMERA = M.MAV_COMP_ID_CAMERA
COMP_GIMBAL = M.MAV_COMP_ID_GIMBAL

#: commands accepted per vehicle per simulated second before a flood is refused
COMMAND_BUDGET_PER_S = 200

# type_mask bits (POSITION_TARGET_TYPEMASK)
_POS = 0x7
_VEL = 0x38
_ACC_AXES = (M.POSITION_TARGET_TYPEMASK_AX_IGNORE, M.POSITION_TARGET_TYPEMASK_AY_IGNORE,
             M.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
_FORCE = 0x200
_YAW = 0x400
_YAW_RATE = 0x800
_FRAMES = {
    M.MAV_FRAME_LOCAL_NED,
    M.MAV_FRAME_LOCAL_OFFSET_NED,
    M.MAV_FRAME_BODY_NED,
    M.MAV_FRAME_BODY_OFFSET_NED,
}
_MAX_ABS_POS_M = 1e6
_MAX_ABS_VEL_M_S = 1e3
_MAX_ABS_ACC_M_S2 = 1e3

_CAMERA_COMMANDS = {
    M.MAV_CMD_CAMERA_TRACK_POINT,
    M.MAV_CMD_CAMERA_TRACK_RECTANGLE,
    M.MAV_CMD_CAMERA_STOP_TRACKING,
    M.MAV_CMD_REQUEST_CAMERA_INFORMATION,
}


class CommandTarget(Protocol):
    """What the handlers need of a vehicle (:class:`sim_bridge.mavlink.vehicle.CommandTarget` is one):
    its state, its autopilot and its outputs. The handlers depend on this, not on the vehicle module."""

    sysid: int
    i: int
    fleet: Fleet
    geo: GeoCache
    autopilot: Px4Autopilot
    faults: RateLimitedLog
    home_alt_m: float
    origin_ned_m: np.ndarray
    has_gimbal: bool
    camera_enabled: bool
    camera_tracking: bool
    defer: Callable[[float, Callable[[], None]], None]

    def send(self, link: Link, msg, compid: int = ..., addr: tuple[str, int] | None = None) -> None: ...
    def send_many(self, link: Link, msgs: Sequence, compid: int = ...) -> None: ...
    def statustext(self, severity: int, text: str) -> None: ...
    def command_budget(self, t: float) -> bool: ...
    def build(self, msgid: int, t: float): ...
    def autopilot_version(self): ...
    def camera_information(self, t: float): ...

    def video_stream_information(self): ...
    def camera_heartbeat(self): ...
    def set_gimbal(
        self, pitch_rad: float, yaw_rad: float, pitch_rate: float, yaw_rate: float, flags: int
    ) -> None: ...


def command_params(msg) -> tuple[int, list[float]]:
    """(command, [p1..p7]) of a COMMAND_LONG or COMMAND_INT (x, y as int, z as float)."""
    if msg.get_type() == "COMMAND_INT":
        return msg.command, [
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            float(msg.x),
            float(msg.y),
            msg.z,
        ]
    return msg.command, [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]


def ack(msg, command: int, result: int) -> mavlink2.MAVLink_command_ack_message:
    return M.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())


def handle_command(v: CommandTarget, msg, link: Link, t: float) -> None:
    """Answer one COMMAND_LONG / COMMAND_INT addressed to vehicle ``v`` (any component of it)."""
    comp = msg.target_component
    command, p = command_params(msg)
    if msg.target_system != v.sysid:
        return  # PX4 (measured): a command to target_system 0 (broadcast) is not answered
    if comp == COMP_GIMBAL and not getattr(v, "has_gimbal", True):
        return
    if not v.command_budget(t):
        v.faults.fault("command flood", f"more than {COMMAND_BUDGET_PER_S}/s; dropping (last {command})")
        return
    if comp == COMP_CAMERA or (comp == 0 and command in _CAMERA_COMMANDS):
        if v.camera_enabled:
            _camera_command(v, msg, link, command, p, t)
        if comp == COMP_CAMERA:
            return
    if comp not in (0, COMP_AUTOPILOT, COMP_GIMBAL):
        return  # another component of this system (none exists here): PX4 stays silent too
    if comp == 0 and command in _CAMERA_COMMANDS:
        return
    _autopilot_command(v, msg, link, command, p, t)


def _autopilot_command(v: CommandTarget, msg, link: Link, command: int, p: list[float], t: float) -> None:
    if not all(math.isfinite(x) or math.isnan(x) for x in p):
        v.send(link, ack(msg, command, DENIED))
        v.faults.fault("non-finite command parameter", f"command {command}: {p}")
        return
    handler = AUTOPILOT_COMMANDS.get(command)
    if handler is None:
        v.faults.fault("unsupported command", str(command))
        v.send(link, ack(msg, command, UNSUPPORTED))
        return
    handler(v, msg, link, command, p, t)


def _arm_disarm(v: CommandTarget, msg, link: Link, command: int, p: list[float], t: float) -> None:
    arm = p[0] > 0.5
    force = int(round(p[1])) == FORCE_MAGIC if math.isfinite(p[1]) else False
    v.send(link, ack(msg, command, v.autopilot.arm(t, arm, force)))


def _set_mode(v: CommandTarget, msg, link: Link, command: int, p: list[float], t: float) -> None:
    ap, send = v.autopilot, v.send
    if not all(math.isfinite(x) for x in p[:3]):
        send(link, ack(msg, command, DENIED))
        return
    first, final = ap.set_mode(t, p[0], p[1], p[2])
    # PX4 quirk: MAVLink layer ACCEPTED at once, the commander's result a few ms later
    send(link, ack(msg, command, first))
    to = link.reply_to
    v.defer(ap.timing.mode_ack_delay_s, lambda: send(link, ack(msg, command, final), addr=to))


def _takeoff(v: CommandTarget, msg, link: Link, command: int, p: list[float], t: float) -> None:
    v.send(link, ack(msg, command, v.autopilot.takeoff(t, p[6], v.home_alt_m)))


def _land(v: CommandTarget, msg, link: Link, command: int, p: list[float], t: float) -> None:
    ap = v.autopilot
    result = ap.request_mode(t, LAND)
    v.send(link, ack(msg, command, result))
    if result == ACCEPTED and ap.armed and not v.fleet.on_ground[v.i]:
        v.statustext(M.MAV_SEVERITY_INFO, "Landing at current position")


def _return_to_launch(v: CommandTarget, msg, link: Link, command: int, p: list[float], t: float) -> None:
    v.send(link, ack(msg, command, v.autopilot.request_mode(t, RTL)))


def _reposition(v: CommandTarget, msg, link: Link, command: int, p: list[float], t: float) -> None:
    # p5/p6 latitude/longitude (COMMAND_INT: degE7 integers; COMMAND_LONG: degrees), p7 AMSL, p4 yaw deg
    scale = 1e-7 if msg.get_type() == "COMMAND_INT" else 1.0
    lat, lon, alt = p[4] * scale, p[5] * scale, p[6]
    if not (math.isfinite(lat) and math.isfinite(lon)) or (lat == 0.0 and lon == 0.0):
        v.send(link, ack(msg, command, DENIED))
        return
    home = v.geo.home
    ned = geodetic_to_ned(lat, lon, alt if math.isfinite(alt) else home[2], *home)
    if not math.isfinite(alt):
        ned[2] = math.nan
    v.send(link, ack(msg, command, v.autopilot.reposition(t, ned, _rad(p[3]))))


def _flight_termination(v: CommandTarget, msg, link: Link, command: int, p: list[float], t: float) -> None:
    v.send(link, ack(msg, command, v.autopilot.terminate(t) if p[0] > 0.5 else ACCEPTED))


def _set_message_interval(v: CommandTarget, msg, link: Link, command: int, p: list[float], t: float) -> None:
    ok = math.isfinite(p[0]) and link.scheduler.set_interval(int(p[0]), p[1], t)
    v.send(link, ack(msg, command, ACCEPTED if ok else FAILED))


def _get_message_interval(v: CommandTarget, msg, link: Link, command: int, p: list[float], t: float) -> None:
    if not math.isfinite(p[0]):
        v.send(link, ack(msg, command, DENIED))
        return
    v.send(link, M.MAVLink_message_interval_message(int(p[0]), link.scheduler.interval_us(int(p[0]))))
    v.send(link, ack(msg, command, ACCEPTED))


def _autopilot_capabilities(
    v: CommandTarget, msg, link: Link, command: int, p: list[float], t: float
) -> None:
    v.send(link, v.autopilot_version())
    v.send(link, ack(msg, command, ACCEPTED))


def _gimbal_pitchyaw(v: CommandTarget, msg, link: Link, command: int, p: list[float], t: float) -> None:
    if not v.has_gimbal:
        return  # real PX4 without a gimbal (MNT_MODE_IN -1) answers neither (measured, no COMMAND_ACK)
    # params in degrees and deg/s (NaN = ignore); p5 flags, p7 gimbal device id
    flags = int(p[4]) if math.isfinite(p[4]) else 0
    v.set_gimbal(_rad(p[0]), _rad(p[1]), _rad(p[2]), _rad(p[3]), flags)
    v.send(link, ack(msg, command, ACCEPTED))


def _gimbal_configure(v: CommandTarget, msg, link: Link, command: int, p: list[float], t: float) -> None:
    if not v.has_gimbal:
        return  # as _gimbal_pitchyaw: no gimbal, no COMMAND_ACK
    v.send(link, ack(msg, command, ACCEPTED))


def _request_message(v: CommandTarget, msg, link: Link, command: int, p: list[float], t: float) -> None:
    send = v.send
    if not math.isfinite(p[0]):
        send(link, ack(msg, command, DENIED))
        return
    msgid = int(p[0])
    out = None
    if msgid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        out = v.autopilot_version()
    elif msgid == AVAILABLE_MODES:
        modes = available_modes()
        want = int(p[1]) if math.isfinite(p[1]) else 0
        if want == 0:
            v.send_many(link, modes)
        elif 1 <= want <= len(modes):
            send(link, modes[want - 1])
        else:
            send(link, ack(msg, command, DENIED))
            return
        send(link, ack(msg, command, ACCEPTED))
        return
    elif msgid in BUILDABLE and msgid not in _NOT_REQUESTABLE:
        out = v.build(msgid, t)
    if out is None:
        send(link, ack(msg, command, DENIED))
        return
    send(link, out)  # PX4: the message first, then the ACK
    send(link, ack(msg, command, ACCEPTED))


#: REQUEST_MESSAGE that PX4 SITL answers DENIED although it could build them (measured)
_NOT_REQUESTABLE = frozenset({M.MAVLINK_MSG_ID_GPS_RAW_INT})

CommandHandler = Callable[[CommandTarget, object, Link, int, list[float], float], None]

#: MAV_CMD id -> ``handler(vehicle, msg, link, command, params, t)`` of the autopilot component;
#: a command not in the table is answered UNSUPPORTED
AUTOPILOT_COMMANDS: dict[int, CommandHandler] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    M.MAV_CMD_DO_SET_MODE: _set_mode,
    M.MAV_CMD_NAV_TAKEOFF: _takeoff,
    M.MAV_CMD_NAV_LAND: _land,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: _return_to_launch,
    M.MAV_CMD_DO_REPOSITION: _reposition,
    M.MAV_CMD_DO_FLIGHTTERMINATION: _flight_termination,
    M.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    M.MAV_CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
    M.MAV_CMD_REQUEST_MESSAGE: _request_message,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _autopilot_capabilities,
    M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW: _gimbal_pitchyaw,
    M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE: _gimbal_configure,
}


def _camera_command(v: CommandTarget, msg, link: Link, command: int, p: list[float], t: float) -> None:
    send = lambda m: v.send(link, m, COMP_CAMERA)  # noqa: E731
    if command in (M.MAV_CMD_CAMERA_TRACK_POINT, M.MAV_CMD_CAMERA_TRACK_RECTANGLE):
        v.camera_tracking = True
        send(ack(msg, command, ACCEPTED))
    elif command == M.MAV_CMD_CAMERA_STOP_TRACKING:
        v.camera_tracking = False
        send(ack(msg, command, ACCEPTED))
    elif command == M.MAV_CMD_REQUEST_CAMERA_INFORMATION:
        _camera_reply(send, msg, command, v.camera_information(t))
    elif command == M.MAV_CMD_REQUEST_MESSAGE:
        # what the camera answers (a NaN or unknown message id, or a message it has not: DENIED)
        wanted = int(p[0]) if math.isfinite(p[0]) else None
        build = {
            M.MAVLINK_MSG_ID_CAMERA_INFORMATION: lambda: v.camera_information(t),
            M.MAVLINK_MSG_ID_VIDEO_STREAM_INFORMATION: v.video_stream_information,  # None: no stream
            M.MAVLINK_MSG_ID_HEARTBEAT: v.camera_heartbeat,
        }.get(wanted)
        _camera_reply(send, msg, command, None if build is None else build())
    else:
        send(ack(msg, command, UNSUPPORTED))


def _camera_reply(send, msg, command: int, out) -> None:
    """The requested message then ACCEPTED, or DENIED when there is none."""
    if out is None:
        send(ack(msg, command, DENIED))
        return
    send(out)
    send(ack(msg, command, ACCEPTED))


def _rad(deg: float) -> float:
    return math.radians(deg) if math.isfinite(deg) else math.nan


# ----------------------------------------------------------------------------------------------
def parse_setpoint(v: CommandTarget, msg) -> OffboardSetpoint | None:
    """SET_POSITION_TARGET_LOCAL_NED -> setpoint in LOCAL_NED, or None (refused, logged once per kind).

    Accepted (PX4 ``handle_message_set_position_target_local_ned``): frames LOCAL_NED (1),
    LOCAL_OFFSET_NED (7), BODY_NED (8), BODY_OFFSET_NED (9); position and/or velocity, each all three
    axes or none, any yaw / yaw-rate choice — i.e. velocity + yaw rate (0x05C7), velocity + yaw
    (0x09C7), position (+ yaw), position + velocity (+ yaw) — each with or without an acceleration
    feed-forward on any axes (e.g. 0x0507: velocity + horizontal acceleration + yaw rate; PX4 adds it
    to its velocity loop's output). Refused: force (bit 9), and acceleration alone (PX4 would fly an
    acceleration-only setpoint; the emulator does not model it).
    BODY_NED rotates velocities by the current heading; positions in 7/8/9 are offsets from the
    current position (rotated by the heading in the body frames).
    """
    mask, frame = msg.type_mask, msg.coordinate_frame
    if frame not in _FRAMES:
        v.faults.fault("unsupported setpoint frame", f"frame {frame}")
        return None
    pos_bits, vel_bits = mask & _POS, mask & _VEL
    if pos_bits not in (0, _POS) or vel_bits not in (0, _VEL) or mask & _FORCE:
        v.faults.fault("unsupported setpoint type_mask", f"0x{mask:04X}")
        return None
    use_pos, use_vel = pos_bits == 0, vel_bits == 0
    if not (use_pos or use_vel):
        v.faults.fault("unsupported setpoint type_mask", f"0x{mask:04X} (neither position nor velocity)")
        return None
    acc_axes = [not mask & bit for bit in _ACC_AXES]
    acc = [a if use else math.nan for a, use in zip((msg.afx, msg.afy, msg.afz), acc_axes, strict=True)]
    use_yaw, use_rate = not mask & _YAW, not mask & _YAW_RATE
    used = (
        ([msg.x, msg.y, msg.z] if use_pos else [])
        + ([msg.vx, msg.vy, msg.vz] if use_vel else [])
        + [a for a in acc if not math.isnan(a)]
        + ([msg.yaw] if use_yaw else [])
        + ([msg.yaw_rate] if use_rate else [])
    )
    # PX4 (measured): NaN in one used axis is accepted (that axis is not controlled) and keeps
    # OFFBOARD; inf, or nothing finite to fly, is refused
    pv = ([msg.x, msg.y, msg.z] if use_pos else []) + ([msg.vx, msg.vy, msg.vz] if use_vel else [])
    if any(math.isinf(x) for x in used) or not any(math.isfinite(x) for x in pv):
        v.faults.fault("non-finite setpoint", f"type_mask 0x{mask:04X}: {used}")
        return None
    if (
        use_pos
        and _max_abs(msg.x, msg.y, msg.z) > _MAX_ABS_POS_M
        or use_vel
        and _max_abs(msg.vx, msg.vy, msg.vz) > _MAX_ABS_VEL_M_S
        or _max_abs(*acc) > _MAX_ABS_ACC_M_S2
    ):
        v.faults.fault("out-of-range setpoint", f"type_mask 0x{mask:04X}: {used}")
        return None
    f, i = v.fleet, v.i
    yaw = float(f.yaw_rad[i])
    c, s = math.cos(yaw), math.sin(yaw)
    body = frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
    sp = OffboardSetpoint()
    if use_pos:
        x, y = (c * msg.x - s * msg.y, s * msg.x + c * msg.y) if body else (msg.x, msg.y)
        p = np.array([x, y, msg.z], float)
        # LOCAL_NED is about the vehicle's own EKF origin; the offset frames about where it is now
        p = p + (v.origin_ned_m if frame == M.MAV_FRAME_LOCAL_NED else f.pos_ned_m[i])
        sp.pos_ned_m = p
    if use_vel:
        vx, vy = (c * msg.vx - s * msg.vy, s * msg.vx + c * msg.vy) if body else (msg.vx, msg.vy)
        sp.vel_ned_m_s = np.array([vx, vy, msg.vz], float)
    # PX4: yaw and yaw rate may come together — the angle is the setpoint, the rate its feed-forward
    if any(acc_axes):
        ax, ay = (c * acc[0] - s * acc[1], s * acc[0] + c * acc[1]) if body else (acc[0], acc[1])
        sp.acc_ned_m_s2 = np.array([ax, ay, acc[2]], float)
    if use_yaw and math.isfinite(msg.yaw):
        sp.yaw_rad = float(msg.yaw)
    if use_rate and math.isfinite(msg.yaw_rate):
        sp.yaw_rate_rad_s = float(msg.yaw_rate)
    return sp


def handle_gimbal_set_attitude(v: CommandTarget, msg) -> None:
    """GIMBAL_MANAGER_SET_ATTITUDE (282): q (w, x, y, z) -> pitch, yaw (ZYX); angular velocity y/z as rates
    (NaN = ignore); flag YAW_LOCK = earth-frame yaw. A non-finite quaternion = no angle setpoint."""
    w, x, y, z = (float(c) for c in msg.q)
    n2 = w * w + x * x + y * y + z * z
    if not math.isfinite(n2) or n2 < 1e-12:
        pitch = yaw = math.nan
    else:
        w, x, y, z = (c / math.sqrt(n2) for c in (w, x, y, z))
        pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - x * z))))
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    rates = (float(msg.angular_velocity_y), float(msg.angular_velocity_z))
    if any(math.isinf(r) for r in rates):
        v.faults.fault("non-finite gimbal setpoint", str(rates))
        return
    v.set_gimbal(pitch, yaw, rates[0], rates[1], msg.flags)


def _max_abs(*xs: float) -> float:
    return max((abs(x) for x in xs if math.isfinite(x)), default=0.0)


def handle_gimbal_set_pitchyaw(v: CommandTarget, msg) -> None:
    """GIMBAL_MANAGER_SET_PITCHYAW (rad, rad/s, NaN = ignore; flag YAW_LOCK = earth-frame yaw)."""
    vals = (msg.pitch, msg.yaw, msg.pitch_rate, msg.yaw_rate)
    if any(math.isinf(x) for x in vals):
        v.faults.fault("non-finite gimbal setpoint", str(vals))
        return
    v.set_gimbal(msg.pitch, msg.yaw, msg.pitch_rate, msg.yaw_rate, msg.flags)

"""Probe groups ``streams``, ``identity`` and ``commands``: default streams, identity messages and
REQUEST_MESSAGE answers, command ACKs and mode changes."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.conformance.session import Obs, Session, rate_band

M = mavlink2

#: answers and events, not streams
_REPLIES = frozenset({"PARAM_VALUE", "COMMAND_ACK", "STATUSTEXT", "MISSION_COUNT", "MISSION_ACK"})


async def probe_streams(s: Session) -> Obs:
    """Default streams and rates per link and component, disarmed on the ground, after boot."""
    obs: Obs = {}
    await s.wait_ready()
    window = 4.0
    t0 = s.api.now()
    await s.sleep(window)
    for name, client in (("api", s.api), ("gcs", s.gcs)):
        if client is None:
            continue
        times: dict[tuple[str, int], list[float]] = {}
        for r in client.since(t0):
            if r.t <= t0 + s.wall(window) and r.msg.get_type() not in _REPLIES:
                times.setdefault((r.msg.get_type(), r.msg.get_srcComponent()), []).append(r.t * s.speed)
        for (mtype, comp), ts in times.items():
            key = f"stream.{name}.{mtype}" + ("" if comp == 1 else f"@{comp}")
            obs[key] = rate_band(ts, window)
    return obs


#: REQUEST_MESSAGE (512) probes: message id -> name (ids pymavlink cannot decode included)
_REQUESTS = {
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION",
    300: "PROTOCOL_VERSION",
    M.MAVLINK_MSG_ID_FLIGHT_INFORMATION: "FLIGHT_INFORMATION",
    M.MAVLINK_MSG_ID_HOME_POSITION: "HOME_POSITION",
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: "GPS_GLOBAL_ORIGIN",
    M.MAVLINK_MSG_ID_HEARTBEAT: "HEARTBEAT",
    M.MAVLINK_MSG_ID_SYS_STATUS: "SYS_STATUS",
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE",
    M.MAVLINK_MSG_ID_BATTERY_STATUS: "BATTERY_STATUS",
    M.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
    M.MAVLINK_MSG_ID_GPS_RAW_INT: "GPS_RAW_INT",
    M.MAVLINK_MSG_ID_CAMERA_INFORMATION: "CAMERA_INFORMATION",
    M.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION: "GIMBAL_MANAGER_INFORMATION",
    M.MAVLINK_MSG_ID_STORAGE_INFORMATION: "STORAGE_INFORMATION",
    395: "COMPONENT_INFORMATION",
    397: "COMPONENT_METADATA",
    435: "AVAILABLE_MODES",
    436: "CURRENT_MODE",
    M.MAVLINK_MSG_ID_MESSAGE_INTERVAL: "MESSAGE_INTERVAL",
    M.MAVLINK_MSG_ID_ODOMETRY: "ODOMETRY",
    M.MAVLINK_MSG_ID_VFR_HUD: "VFR_HUD",
    M.MAVLINK_MSG_ID_ESTIMATOR_STATUS: "ESTIMATOR_STATUS",
    12345: "INVALID_12345",
}


def _bits(prefix: str, value: int, enum: str) -> Obs:
    """One item per named bit of a MAVLink bitmask enum: set or not."""
    out: Obs = {}
    for bit, entry in M.enums[enum].items():
        if bit and bit & (bit - 1) == 0 and not entry.name.endswith("ENUM_END"):
            out[f"{prefix}.{entry.name}"] = bool(value & bit)
    return out


async def _reply(s: Session, mtype: str, after: float, window_s: float = 0.6):
    await s.sleep(window_s)
    got = s.api.since(after, mtype)
    return got[0].msg if got else None


async def probe_identity(s: Session) -> Obs:
    """HEARTBEAT, SYS_STATUS bits, AUTOPILOT_VERSION, REQUEST_MESSAGE answers, intervals, TIMESYNC."""
    obs: Obs = {}
    await s.wait_ready()
    hb = s.api.last("HEARTBEAT")
    for f in ("type", "autopilot", "base_mode", "custom_mode", "system_status", "mavlink_version"):
        obs[f"heartbeat.{f}"] = getattr(hb, f)
    st = s.api.last("SYS_STATUS")
    for f in ("present", "enabled", "health"):
        obs.update(
            _bits(f"sys_status.{f}", getattr(st, f"onboard_control_sensors_{f}"), "MAV_SYS_STATUS_SENSOR")
        )
    for msgid, name in _REQUESTS.items():
        t0 = s.api.now()
        acks = await s.command(M.MAV_CMD_REQUEST_MESSAGE, [msgid, 0, 0, 0, 0, 0, 0])
        got = [r for r in s.api.since(t0) if r.msg.get_type() in (name, f"UNKNOWN_{msgid}")]
        obs[f"request.{name}.ack"] = acks
        obs[f"request.{name}.reply_components"] = sorted({r.msg.get_srcComponent() for r in got})
        if name == "AUTOPILOT_VERSION" and got:
            av = got[0].msg
            obs.update(_bits("autopilot_version.capabilities", av.capabilities, "MAV_PROTOCOL_CAPABILITY"))
            obs["autopilot_version.uid_nonzero"] = av.uid != 0
            obs["autopilot_version.has_flight_sw_version"] = av.flight_sw_version != 0
        if name == "HOME_POSITION" and got:
            hp = got[0].msg
            obs["home_position.local_xyz_m"] = [round(hp.x, 1), round(hp.y, 1), round(hp.z, 1)]
        if name == "GPS_GLOBAL_ORIGIN" and got and (hp := s.api.last("HOME_POSITION")) is not None:
            o = got[0].msg
            obs["gps_global_origin.equals_home_latlon"] = (o.latitude, o.longitude) == (
                hp.latitude,
                hp.longitude,
            )
    t0 = s.api.now()
    acks = await s.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, [1])
    obs["request_autopilot_capabilities.ack"] = acks
    obs["request_autopilot_capabilities.reply"] = bool(s.api.since(t0, "AUTOPILOT_VERSION"))
    for msgid, name in (
        (30, "ATTITUDE"),
        (32, "LOCAL_POSITION_NED"),
        (0, "HEARTBEAT"),
        (331, "ODOMETRY"),
        (85, "POSITION_TARGET_LOCAL_NED"),
        (12345, "INVALID_12345"),
    ):
        t0 = s.api.now()
        acks = await s.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, [msgid])
        mi = [r.msg for r in s.api.since(t0, "MESSAGE_INTERVAL") if r.msg.message_id == msgid]
        obs[f"get_message_interval.{name}.ack"] = acks
        obs[f"get_message_interval.{name}.interval_us"] = mi[0].interval_us if mi else None
    obs["set_message_interval.HEARTBEAT.ack"] = await s.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, [0, 200000])
    obs["set_message_interval.INVALID_12345.ack"] = await s.command(
        M.MAV_CMD_SET_MESSAGE_INTERVAL, [12345, 200000]
    )
    obs["set_message_interval.ATTITUDE_5Hz.ack"] = await s.command(
        M.MAV_CMD_SET_MESSAGE_INTERVAL, [30, 200000]
    )
    t0 = s.api.now()
    await s.sleep(2.0)
    obs["set_message_interval.ATTITUDE_5Hz.rate"] = rate_band(
        [r.t * s.speed for r in s.api.since(t0, "ATTITUDE")], 2.0
    )
    # TIMESYNC request: answered with tc1 = its clock, ts1 echoed
    t0 = s.api.now()
    s.api.send(M.MAVLink_timesync_message(0, 123456789))
    await s.sleep(0.5)
    ts = [r.msg for r in s.api.since(t0, "TIMESYNC") if r.msg.ts1 == 123456789]
    obs["timesync.reply"] = bool(ts) and ts[0].tc1 > 0
    return obs


_MODES = {  # name -> (main, sub) as DO_SET_MODE param2/param3
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "ACRO": (5, 0),
    "STABILIZED": (7, 0),
    "HOLD": (4, 3),
    "TAKEOFF": (4, 2),
    "MISSION": (4, 4),
    "RTL": (4, 5),
    "LAND": (4, 6),
    "AUTO_0": (4, 0),
    "AUTO_99": (4, 99),
    "OFFBOARD": (6, 0),
    "OFFBOARD_5": (6, 5),
    "MAIN_99": (99, 0),
    "POSCTL_ORBIT": (3, 1),
    "ALTCTL_3": (2, 3),
}


async def probe_commands(s: Session) -> Obs:
    """Disarmed on the ground: mode switches (COMMAND_LONG and COMMAND_INT), routing, odd commands."""
    obs: Obs = {}
    await s.wait_ready()
    for use_int in (False, True):
        kind = "int" if use_int else "long"
        for name, (main, sub) in _MODES.items():
            t0 = s.api.now()
            acks = await s.set_mode(main, sub, use_int=use_int)
            obs[f"set_mode.{kind}.{name}.ack"] = acks
            obs[f"set_mode.{kind}.{name}.mode"] = await s.mode_next()
            obs[f"set_mode.{kind}.{name}.texts"] = await s.texts_during(t0)
            await s.set_mode(4, 3)
    obs["set_mode.no_custom_flag.ack"] = await s.command(M.MAV_CMD_DO_SET_MODE, [0, 4, 3])
    # routing: broadcast system, broadcast component, another component, another system
    arm_req = (M.MAV_CMD_REQUEST_MESSAGE, [M.MAVLINK_MSG_ID_AUTOPILOT_VERSION])
    for label, kw in (
        ("target_sys0", {"target_system": 0}),
        ("target_comp0", {"target_component": 0}),
        ("target_comp100", {"target_component": 100}),
        ("target_comp154", {"target_component": 154}),
        ("target_comp250", {"target_component": 250}),
        ("target_sys42", {"target_system": 42}),
    ):
        t0 = s.api.now()
        obs[f"routing.{label}.ack"] = await s.command(*arm_req, **kw)
        obs[f"routing.{label}.reply"] = bool(s.api.since(t0, "AUTOPILOT_VERSION"))
    obs["unknown_command.ack"] = await s.command(31999, [1, 2, 3])
    obs["nan_param1_arm.ack"] = await s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, [math.nan])
    # take-off while disarmed; arming in LAND; disarm while disarmed
    t0 = s.api.now()
    obs["takeoff_disarmed.ack"] = await s.command(
        M.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, math.nan, math.nan, math.nan, math.nan]
    )
    obs["takeoff_disarmed.mode"] = await s.mode_next()
    obs["takeoff_disarmed.texts"] = await s.texts_during(t0)
    await s.set_mode(4, 3)
    await s.set_mode(4, 6)
    t0 = s.api.now()
    obs["arm_in_land.ack"] = await s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    obs["arm_in_land.texts"] = await s.texts_during(t0)
    await s.set_mode(4, 3)
    obs["disarm_disarmed.ack"] = await s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, [0])
    obs["land_disarmed.ack"] = await s.command(
        M.MAV_CMD_NAV_LAND, [0, 0, 0, math.nan, math.nan, math.nan, math.nan]
    )
    obs["land_disarmed.mode"] = await s.mode_next()
    obs["rtl_disarmed.ack"] = await s.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    obs["rtl_disarmed.mode"] = await s.mode_next()
    await s.set_mode(4, 3)
    # arm, then disarm by command on the ground
    t0 = s.api.now()
    obs["arm.ack"] = await s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    obs["arm.mode"] = await s.mode_next()
    obs["arm.texts"] = await s.texts_during(t0)
    t0 = s.api.now()
    obs["disarm.ack"] = await s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, [0])
    obs["disarm.mode"] = await s.mode_next()
    obs["disarm.texts"] = await s.texts_during(t0)
    return obs

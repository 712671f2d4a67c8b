"""Probe groups ``params`` and ``mission``: the parameter and mission protocols."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.conformance.session import Obs, Session

M = mavlink2

#: parameters whose presence, type and default are compared (PX4 names)
PARAM_NAMES = (
    "COM_OF_LOSS_T",
    "COM_OBL_RC_ACT",
    "COM_DISARM_PRFLT",
    "COM_DISARM_LAND",
    "COM_RC_IN_MODE",
    "COM_ARM_WO_GPS",
    "COM_RCL_EXCEPT",
    "COM_POS_FS_DELAY",
    "COM_LOW_BAT_ACT",
    "NAV_DLL_ACT",
    "NAV_RCL_ACT",
    "MPC_XY_VEL_MAX",
    "MPC_XY_CRUISE",
    "MPC_Z_VEL_MAX_UP",
    "MPC_Z_VEL_MAX_DN",
    "MPC_ACC_HOR",
    "MPC_ACC_HOR_MAX",
    "MPC_ACC_UP_MAX",
    "MPC_ACC_DOWN_MAX",
    "MPC_JERK_AUTO",
    "MPC_JERK_MAX",
    "MPC_TKO_SPEED",
    "MPC_TKO_RAMP_T",
    "MPC_LAND_SPEED",
    "MPC_LAND_ALT1",
    "MPC_LAND_ALT2",
    "MPC_Z_V_AUTO_UP",
    "MPC_Z_V_AUTO_DN",
    "MPC_YAWRAUTO_MAX",
    "MPC_XY_P",
    "MPC_Z_P",
    "MPC_XY_VEL_P_ACC",
    "MPC_TILTMAX_AIR",
    "MPC_POS_MODE",
    "MC_YAWRATE_MAX",
    "MIS_TAKEOFF_ALT",
    "RTL_RETURN_ALT",
    "RTL_DESCEND_ALT",
    "RTL_LAND_DELAY",
    "GF_ACTION",
    "GF_MAX_HOR_DIST",
    "GF_MAX_VER_DIST",
    "MNT_MODE_IN",
    "MNT_MODE_OUT",
    "MNT_RATE_PITCH",
    "BAT1_CAPACITY",
    "BAT1_N_CELLS",
    "SYS_HITL",
    "SYS_AUTOSTART",
    "MAV_SYS_ID",
    "MAV_COMP_ID",
    "MAV_TYPE",
    "LNDMC_Z_VEL_MAX",
    "EKF2_HGT_REF",
    "SDLOG_MODE",
    "CBRK_SUPPLY_CHK",
    "COM_FLTMODE1",
    "SIH_VEHICLE_TYPE",
)


def _param_value(msg) -> float:
    from sim_bridge.autopilot import params as P

    if msg.param_type == M.MAV_PARAM_TYPE_REAL32:
        return round(float(msg.param_value), 3)
    return P.decode_bytewise(msg.param_value, msg.param_type)


async def _param_read(s: Session, name: str, window_s: float = 0.25) -> list:
    t0 = s.api.now()
    s.api.send(M.MAVLink_param_request_read_message(s.target.sysid, 1, name.encode(), -1))
    await s.api.wait_type("PARAM_VALUE", s.wall(0.6), lambda m: m.param_id == name)
    await s.sleep(window_s)
    return [r.msg for r in s.api.since(t0, "PARAM_VALUE") if r.msg.param_id == name]


async def _param_set(s: Session, name: str, value: float, ptype: int) -> list:
    from sim_bridge.autopilot import params as P

    t0 = s.api.now()
    s.api.send(
        M.MAVLink_param_set_message(s.target.sysid, 1, name.encode(), P.encode_bytewise(value, ptype), ptype)
    )
    await s.api.wait_type("PARAM_VALUE", s.wall(0.6), lambda m: m.param_id == name)
    await s.sleep(0.3)
    return [r.msg for r in s.api.since(t0, "PARAM_VALUE") if r.msg.param_id == name]


async def probe_params(s: Session) -> Obs:
    """The parameter protocol: list, read by name/index, set (valid, wrong type, out of range, unknown)."""
    obs: Obs = {}
    await s.wait_ready()
    t0 = s.api.now()
    s.api.send(M.MAVLink_param_request_list_message(s.target.sysid, 1))
    first = await s.api.wait_type("PARAM_VALUE", s.wall(2.0))
    count = first.param_count if first is not None else 0
    await s.sleep(min(6.0, 1.0 + count / 200))
    got = {r.msg.param_index for r in s.api.since(t0, "PARAM_VALUE")}
    obs["list.count_band"] = (
        "none" if not count else ">=500" if count >= 500 else ">=100" if count >= 100 else "<100"
    )
    obs["list.all_indices_received"] = bool(count) and len(got & set(range(count))) == count
    for name in PARAM_NAMES:
        vals = await _param_read(s, name)
        obs[f"param.{name}.exists"] = bool(vals)
        if name == "MAV_SYS_ID" and vals:  # its value is the instance's system id
            obs["param.MAV_SYS_ID.equals_sysid"] = _param_value(vals[0]) == s.target.sysid
            continue
        if vals:
            obs[f"param.{name}.type"] = vals[0].param_type
            obs[f"param.{name}.default"] = _param_value(vals[0])
    obs["read_unknown.replies"] = len(await _param_read(s, "NO_SUCH_PARAM", 0.5))
    t0 = s.api.now()
    s.api.send(M.MAVLink_param_request_read_message(s.target.sysid, 1, b"", 0))
    await s.sleep(0.5)
    idx0 = [r.msg for r in s.api.since(t0, "PARAM_VALUE") if r.msg.param_index == 0]
    obs["read_index0.replies"] = len(idx0)
    sets = {
        "valid_float": ("COM_OF_LOSS_T", 2.0, M.MAV_PARAM_TYPE_REAL32),
        "valid_int": ("COM_OBL_RC_ACT", 5, M.MAV_PARAM_TYPE_INT32),
        "float_as_int": ("MPC_XY_CRUISE", 7, M.MAV_PARAM_TYPE_INT32),
        "int_as_float": ("GF_ACTION", 1.0, M.MAV_PARAM_TYPE_REAL32),
        "out_of_range": ("COM_OF_LOSS_T", 100.0, M.MAV_PARAM_TYPE_REAL32),
        "unknown": ("NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32),
    }
    for label, (name, value, ptype) in sets.items():
        replies = await _param_set(s, name, value, ptype)
        obs[f"set.{label}.replies"] = len(replies)
        obs[f"set.{label}.echo"] = _param_value(replies[-1]) if replies else None
        after = await _param_read(s, name)
        obs[f"set.{label}.value_after"] = _param_value(after[-1]) if after else None
    return obs


def _mission_item(sysid: int, seq: int, command: int, mission_type: int, lat=473977420, lon=85455940, z=10.0):
    return M.MAVLink_mission_item_int_message(
        sysid,
        1,
        seq,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        command,
        0,
        1,
        0,
        0,
        0,
        math.nan,
        lat,
        lon,
        z,
        mission_type,
    )


async def _mission_download(s: Session, mission_type: int) -> dict:
    t0 = s.api.now()
    s.api.send(M.MAVLink_mission_request_list_message(s.target.sysid, 1, mission_type))
    reply = await s.api.wait(lambda m: m.get_type() in ("MISSION_COUNT", "MISSION_ACK"), s.wall(1.5))
    out: dict = {"reply": None if reply is None else reply.get_type()}
    if reply is not None and reply.get_type() == "MISSION_COUNT":
        out["count"] = reply.count
        out["mission_type"] = reply.mission_type
        items = []
        for seq in range(reply.count):
            s.api.send(M.MAVLink_mission_request_int_message(s.target.sysid, 1, seq, mission_type))
            it = await s.api.wait_type("MISSION_ITEM_INT", s.wall(1.0), lambda m, q=seq: m.seq == q)
            items.append(None if it is None else [it.command, it.frame])
        out["items"] = items
        s.api.send(M.MAVLink_mission_ack_message(s.target.sysid, 1, M.MAV_MISSION_ACCEPTED, mission_type))
    elif reply is not None:
        out["ack_type"] = reply.type
    await s.sleep(0.2)
    out["texts"] = await s.texts_during(t0)
    return out


async def _mission_upload(s: Session, items: list, mission_type: int) -> dict:
    s.api.send(M.MAVLink_mission_count_message(s.target.sysid, 1, len(items), mission_type))
    out: dict = {"requests": []}
    while True:
        m = await s.api.wait(
            lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), s.wall(1.5)
        )
        if m is None:
            out["result"] = "timeout"
            return out
        if m.get_type() == "MISSION_ACK":
            out["result"] = m.type
            return out
        out["requests"].append(m.get_type())
        if m.seq < len(items) and len(out["requests"]) < 20:
            s.api.send(items[m.seq])


async def probe_mission(s: Session) -> Obs:
    """Mission protocol (QGroundControl's start-up download; upload/download/clear of a small mission)."""
    obs: Obs = {}
    await s.wait_ready()
    sid = s.target.sysid
    for t, tname in ((0, "mission"), (1, "fence"), (2, "rally")):
        for k, v in (await _mission_download(s, t)).items():
            obs[f"download0.{tname}.{k}"] = v
    items = [
        _mission_item(sid, 0, M.MAV_CMD_NAV_TAKEOFF, 0),
        _mission_item(sid, 1, M.MAV_CMD_NAV_WAYPOINT, 0, z=15.0),
        _mission_item(sid, 2, M.MAV_CMD_NAV_LAND, 0, z=0.0),
    ]
    for k, v in (await _mission_upload(s, items, 0)).items():
        obs[f"upload3.{k}"] = v
    for k, v in (await _mission_download(s, 0)).items():
        obs[f"download3.{k}"] = v
    s.api.send(M.MAVLink_mission_clear_all_message(sid, 1, 0))
    ack = await s.api.wait_type("MISSION_ACK", s.wall(1.5))
    obs["clear_all.ack"] = None if ack is None else ack.type
    for k, v in (await _mission_download(s, 0)).items():
        obs[f"download_cleared.{k}"] = v
    for k, v in (await _mission_upload(s, [], 0)).items():
        obs[f"upload_empty.{k}"] = v
    obs["mission_current_stream"] = s.api.last("MISSION_CURRENT") is not None
    return obs

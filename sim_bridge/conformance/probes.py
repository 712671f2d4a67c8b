"""Differential behaviour probe: the same scripted MAVLink probes against real PX4 SITL and the emulator.

Each probe *group* runs on a freshly booted vehicle (PX4 latches its first client per link for
the rest of a boot, so groups never share an instance) through :class:`~sim_bridge.conformance.probe_client.ProbeClient`
sockets on the vehicle's API link (14580+i) and GCS link (18570+i), and returns an observation
record ``{item: value}`` of JSON values: ACK result lists, modes, status texts, parameter facts,
stream-rate bands, timing bands. Values are normalised (:func:`rate_band`, :func:`time_band`, rounded
numbers) so that two runs of the same autopilot agree; items that two PX4 runs disagree on are
recorded as unstable and left out of the comparison.

``tools/px4_reference.py`` runs every group on PX4 (twice) and writes ``tests/data/px4_reference.json``;
``tools/px4_diff.py`` runs them on the emulator and prints the item-by-item comparison;
``tests/integration/test_px4_conformance.py`` asserts the agreement.
"""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.conformance.probe_client import ProbeClient

M = mavlink2
Obs = dict[str, object]
REFERENCE_PATH = Path(__file__).resolve().parent.parent / "tests" / "data" / "px4_reference.json"

#: rate bands (Hz): a measured rate falls in [edge_k, edge_k+1) -> label_k; wide enough that load on
#: a 2-core machine (PX4's 50 Hz measured as 40, 30 as 25) does not move a stream between bands
_BANDS = (
    (0.7, "1Hz"),
    (1.5, "2Hz"),
    (3.5, "5Hz"),
    (7.0, "10Hz"),
    (14.0, "20-30Hz"),
    (36.0, "50Hz"),
    (70.0, "100Hz"),
    (140.0, "200Hz"),
)


def rate_band(times: list[float], window_s: float) -> str:
    """Arrival times over a window -> a rate band ('0' not seen, 'rare' once or twice).

    The rate is (n − 1) / (t_last − t_first): independent of where the window cuts the stream.
    """
    n = len(times)
    if n == 0:
        return "0"
    if n <= 2 or times[-1] - times[0] <= 0:
        return "rare"  # once or twice in the window: an event or a < 0.5 Hz stream
    hz = max((n - 1) / (times[-1] - times[0]), (n - 1) / window_s)
    label = "rare"
    for edge, name in _BANDS:
        if hz >= edge:
            label = name
    return label


def time_band(t_s: float | None, edges: tuple[float, ...]) -> str:
    """A duration -> its band between ``edges`` ('none' when it never happened)."""
    if t_s is None:
        return "none"
    lo = 0.0
    for e in edges:
        if t_s < e:
            return f"{lo:g}-{e:g}s"
        lo = e
    return f">{lo:g}s"


def clean_text(text) -> str:
    """STATUSTEXT text without padding (PX4 ends event texts with a tab)."""
    if isinstance(text, bytes):
        text = text.decode(errors="replace")
    return text.rstrip("\x00").strip()


# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Target:
    """Where one freshly booted vehicle listens: its API and GCS link addresses, system id, speed."""

    api: tuple[str, int]
    gcs: tuple[str, int] | None
    sysid: int = 1
    speed: float = 1.0  # simulated seconds per wall second (PX4: 1)


class Session:
    """The clients of one probe group and the time scale (durations are vehicle seconds)."""

    def __init__(self, target: Target, api: ProbeClient, gcs: ProbeClient | None) -> None:
        self.target, self.api, self.gcs = target, api, gcs
        self.speed = target.speed

    def wall(self, sim_s: float) -> float:
        return sim_s / self.speed

    async def sleep(self, sim_s: float) -> None:
        await asyncio.sleep(self.wall(sim_s))  # measurement windows and PX4 timing gaps, by design

    def elapsed(self, t0_wall: float) -> float:
        return (self.api.now() - t0_wall) * self.speed

    async def command(self, command: int, params=(), **kw) -> list[int]:
        kw.setdefault("window_s", self.wall(0.3))
        return await self.api.command(command, params, **kw)

    async def set_mode(self, main: int, sub: int = 0, **kw) -> list[int]:
        return await self.command(
            M.MAV_CMD_DO_SET_MODE, [M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub], **kw
        )

    def mode_name(self) -> str:
        m = self.api.mode()
        if m is None:
            return "none"
        return f"{m[0]}/{m[1]}{'/armed' if m[2] else ''}"

    async def mode_next(self) -> str:
        """The mode of the next autopilot HEARTBEAT (they come at 1 Hz; the last one may be stale)."""
        await self.api.wait(
            lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, self.wall(1.6)
        )
        return self.mode_name()

    async def wait_ready(self) -> bool:
        """Until the autopilot reports pre-arm checks passed (SYS_STATUS health bit)."""

        def ok(m) -> bool:
            return m.get_type() == "SYS_STATUS" and bool(
                m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
            )

        return await self.api.wait(ok, self.wall(40.0)) is not None

    async def take_off_to_hold(self) -> None:
        """Ready, arm, take off, wait until PX4 holds above 2.3 m, then 2 s more to settle."""
        await self.wait_ready()
        await self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, [1])
        await self.command(M.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, math.nan, math.nan, math.nan, math.nan])
        await self.api.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -2.3, self.wall(20.0))
        await self.api.wait_mode(4, 3, self.wall(15.0))
        await self.sleep(2.0)

    async def texts_during(self, t0: float) -> list[str]:
        """STATUSTEXTs since ``t0``, chunked ones (same ``id`` ≠ 0) joined in ``chunk_seq`` order."""
        out: list[str] = []
        chunks: dict[int, list] = {}
        for r in self.api.since(t0, "STATUSTEXT"):
            m = r.msg
            if getattr(m, "id", 0):
                if m.id not in chunks:
                    chunks[m.id] = []
                    out.append(f"\0{m.id}")
                chunks[m.id].append(m)
            else:
                out.append(clean_text(m.text))
        for cid, parts in chunks.items():
            text = "".join(
                (p.text.decode(errors="replace") if isinstance(p.text, bytes) else p.text).rstrip("\x00")
                for p in sorted(parts, key=lambda p: p.chunk_seq)
            )
            out[out.index(f"\0{cid}")] = clean_text(text)
        return out


async def _open_session(target: Target) -> Session:
    api = await ProbeClient.open(target.api, target.sysid)
    gcs = await ProbeClient.open(target.gcs, target.sysid) if target.gcs else None
    s = Session(target, api, gcs)
    if await api.wait_type("HEARTBEAT", s.wall(30.0)) is None:
        raise TimeoutError(f"no HEARTBEAT from {target.api}")
    return s


# ----------------------------------------------------------------------------------------------
# probe groups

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


async def probe_flight(s: Session) -> Obs:
    """Arm, take off, offboard entry with one setpoint, velocity steps, setpoint validation, offboard
    loss, land, auto-disarm, mode after disarm."""
    obs: Obs = {}
    api = s.api
    await s.wait_ready()
    obs["ready"] = True
    t0 = api.now()
    obs["arm.ack"] = await s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    obs["takeoff.ack"] = await s.command(
        M.MAV_CMD_NAV_TAKEOFF, [0, 0, 0, math.nan, math.nan, math.nan, math.nan]
    )
    t_cmd = api.now()
    mode_takeoff = await api.wait_mode(4, 2, s.wall(3.0))
    obs["takeoff.mode_seen"] = mode_takeoff is not None
    air = await api.wait_type(
        "EXTENDED_SYS_STATE", s.wall(5.0), lambda m: m.landed_state != M.MAV_LANDED_STATE_ON_GROUND
    )
    obs["takeoff.leave_ground_s"] = time_band(
        None if air is None else s.elapsed(t_cmd), (0.5, 1.0, 2.0, 3.0, 5.0)
    )
    hold = await api.wait(
        lambda m: (
            m.get_type() == "HEARTBEAT"
            and m.get_srcComponent() == 1
            and (m.custom_mode >> 16) & 0xFF == 4
            and (m.custom_mode >> 24) & 0xFF == 3
        ),
        s.wall(15.0),
    )
    obs["takeoff.to_hold_s"] = time_band(None if hold is None else s.elapsed(t_cmd), (2, 3, 4, 5, 6, 8, 10))
    lp = api.last("LOCAL_POSITION_NED")
    obs["takeoff.alt_at_hold_m"] = round(-lp.z * 2) / 2 if lp else None
    await s.sleep(2.0)
    lp = api.last("LOCAL_POSITION_NED")
    obs["takeoff.alt_2s_later_m"] = round(-lp.z * 2) / 2 if lp else None
    obs["takeoff.texts"] = await s.texts_during(t0)
    ext = api.last("EXTENDED_SYS_STATE")
    obs["hold.landed_state"] = ext.landed_state if ext else None
    # OFFBOARD with one setpoint only, at once (MAVSDK's flow); then a 20 Hz stream
    hdg = api.last("ATTITUDE").yaw
    api.setpoint_velocity(0, 0, 0, hdg)
    t1 = api.now()
    obs["offboard_one_setpoint.ack"] = await s.set_mode(6, 0, window_s=s.wall(0.1))
    stream = {"v": (0.0, 0.0, 0.0), "yaw": hdg, "nan": False}

    async def streamer():
        while True:
            vn, ve, vd = stream["v"]
            api.setpoint_velocity(math.nan if stream["nan"] else vn, ve, vd, stream["yaw"])
            await s.sleep(0.05)

    task = asyncio.get_running_loop().create_task(streamer())
    try:
        ob = await api.wait_mode(6, 0, s.wall(2.0))
        obs["offboard_one_setpoint.entered_s"] = time_band(None if ob is None else s.elapsed(t1), (1.6,))
        lp0 = api.last("LOCAL_POSITION_NED")
        stream["v"] = (2.0, 0.0, 0.0)
        await s.sleep(3.0)
        lp1 = api.last("LOCAL_POSITION_NED")
        obs["step_north_2m_s.dist_3s_m"] = round(lp1.x - lp0.x)
        obs["step_north_2m_s.speed_3s_m_s"] = round(lp1.vx * 2) / 2
        obs["step_north_2m_s.east_drift_small"] = abs(lp1.y - lp0.y) < 0.5
        stream["v"] = (0.0, 0.0, 0.0)
        await s.sleep(2.0)
        lp2 = api.last("LOCAL_POSITION_NED")
        obs["stop.speed_2s_m_s"] = round(math.hypot(lp2.vx, lp2.vy) * 2) / 2
        stream["yaw"] = hdg + math.pi / 2
        await s.sleep(2.0)
        att = api.last("ATTITUDE")
        obs["yaw_step_90.err_2s_deg"] = (
            round(abs(math.degrees((att.yaw - hdg - math.pi / 2 + math.pi) % (2 * math.pi) - math.pi)) / 10)
            * 10
        )
        # a NaN in one axis: refused; the stream of NaN setpoints does not keep OFFBOARD
        t2 = api.now()
        stream["nan"] = True
        await s.sleep(2.0)
        obs["nan_axis.mode_2_5s"] = await s.mode_next()
        obs["nan_axis.texts"] = await s.texts_during(t2)
        stream["nan"] = False
        await s.sleep(0.5)
        obs["nan_axis.mode_after_resume"] = await s.mode_next()
        # offboard loss: stop the stream
        t3 = api.now()
    finally:
        task.cancel()
    fs = await api.wait_type("STATUSTEXT", s.wall(3.0), lambda m: "ailsafe" in clean_text(m.text))
    obs["loss.failsafe_text_s"] = time_band(None if fs is None else s.elapsed(t3), (0.5, 1.0, 1.3, 2.0))
    left = await api.wait(
        lambda m: (
            m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and (m.custom_mode >> 16) & 0xFF != 6
        ),
        s.wall(3.0),
    )
    obs["loss.left_offboard_s"] = time_band(None if left is None else s.elapsed(t3), (1.0, 3.5))
    await s.sleep(0.5)
    obs["loss.mode"] = await s.mode_next()
    obs["loss.texts"] = await s.texts_during(t3)
    obs["hold_again.ack"] = await s.set_mode(4, 3)
    # land, auto-disarm, mode after
    t4 = api.now()
    obs["land.ack"] = await s.command(M.MAV_CMD_NAV_LAND, [0, 0, 0, math.nan, math.nan, math.nan, math.nan])
    landed = await api.wait_type(
        "EXTENDED_SYS_STATE", s.wall(20.0), lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    )
    obs["land.landed_s"] = time_band(None if landed is None else s.elapsed(t4), (2, 4, 6, 8, 12, 16))
    t5 = api.now()
    disarmed = await api.wait(
        lambda m: (
            m.get_type() == "HEARTBEAT"
            and m.get_srcComponent() == 1
            and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        ),
        s.wall(6.0),
    )
    obs["land.disarm_after_landed_s"] = time_band(None if disarmed is None else s.elapsed(t5), (1, 2, 3, 4))
    await s.mode_next()
    obs["land.mode_after_disarm"] = await s.mode_next()
    obs["land.texts"] = await s.texts_during(t4)
    obs["rearm.ack"] = await s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    obs["rearm.disarm.ack"] = await s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, [0])
    return obs


GROUPS: dict[str, Callable[[Session], Awaitable[Obs]]] = {
    "streams": probe_streams,
    "identity": probe_identity,
    "commands": probe_commands,
    "params": probe_params,
    "mission": probe_mission,
    "flight": probe_flight,
}


async def run_group(name: str, target: Target) -> Obs:
    s = await _open_session(target)
    try:
        obs = await GROUPS[name](s)
    finally:
        s.api.close()
        if s.gcs is not None:
            s.gcs.close()
    return {f"{name}.{k}": v for k, v in obs.items()}


# ----------------------------------------------------------------------------------------------
# comparison


def compare(reference: Obs, observed: Obs, unstable: set[str] | frozenset[str] = frozenset()) -> list[dict]:
    """Item-by-item rows {item, px4, emulator, agree} over the union of items (minus ``unstable``).

    A stream item missing on one side counts as rate '0' there; any other missing item as 'absent'.
    """
    rows = []
    for item in sorted(set(reference) | set(observed)):
        if item in unstable:
            continue
        default = "0" if ".stream." in f".{item}" else "absent"
        a, b = reference.get(item, default), observed.get(item, default)
        rows.append({"item": item, "px4": a, "emulator": b, "agree": a == b})
    return rows


def report(rows: list[dict]) -> str:
    n = len(rows)
    ok = sum(r["agree"] for r in rows)
    lines = [f"agreement: {ok} / {n} items ({100 * ok / max(n, 1):.1f} %)", ""]
    for r in rows:
        if not r["agree"]:
            lines.append(f"DIFF {r['item']}: px4={json.dumps(r['px4'])} emulator={json.dumps(r['emulator'])}")
    return "\n".join(lines)


def load_reference(path: Path = REFERENCE_PATH) -> dict:
    return json.loads(Path(path).read_text())


# ----------------------------------------------------------------------------------------------
# running on either autopilot


async def observe_emulator(
    groups: list[str] | None = None, speed: float = 1.0, extra_args: tuple[str, ...] = ()
) -> Obs:
    """Every group on its own vehicle of one ``sim-bridge run`` process (its defaults: a PX4 SITL
    stand-in), each on private ports, concurrently — what a client of ``sim-bridge run`` sees."""
    import subprocess
    import sys

    from sim_bridge.ports import consecutive_free_udp_ports

    names = list(groups or GROUPS)
    n = len(names)
    api0, gcs0, remote0 = (consecutive_free_udp_ports(n) for _ in range(3))
    gcs_remote = consecutive_free_udp_ports(1)
    cmd = [
        sys.executable,
        "-m",
        "sim_bridge.cli",
        "run",
        "--vehicles",
        str(n),
        "--speed",
        repr(speed),
        "--local-port-base",
        str(api0),
        "--gcs-local-port-base",
        str(gcs0),
        "--base-port",
        str(remote0),
        "--gcs-port",
        str(gcs_remote),
        "--no-status",
        *extra_args,
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        targets = [Target(("127.0.0.1", api0 + i), ("127.0.0.1", gcs0 + i), i + 1, speed) for i in range(n)]
        results = await asyncio.gather(*(run_group(g, t) for g, t in zip(names, targets, strict=True)))
    finally:
        proc.terminate()
        try:
            await asyncio.to_thread(proc.wait, 10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    out: Obs = {}
    for r in results:
        out.update(r)
    return out


async def observe_px4(
    groups: list[str] | None = None, max_parallel: int = 3, params: dict | None = None
) -> Obs:
    """Every group on its own freshly booted PX4 SITL instance (``max_parallel`` at a time)."""
    from sim_bridge.px4_sitl import Px4Sitl

    names = list(groups or GROUPS)
    out: Obs = {}
    with Px4Sitl() as sitl:
        for k in range(0, len(names), max_parallel):
            batch = names[k : k + max_parallel]
            ports = await asyncio.to_thread(sitl.start, len(batch), params=params)
            try:
                targets = [
                    Target(("127.0.0.1", p.api_local), ("127.0.0.1", p.gcs_local), p.system_id) for p in ports
                ]
                results = await asyncio.gather(
                    *(run_group(n, t) for n, t in zip(batch, targets, strict=True))
                )
            finally:
                await asyncio.to_thread(sitl.stop, [p.instance for p in ports])
            for r in results:
                out.update(r)
    return out


# ----------------------------------------------------------------------------------------------
# calibration: step responses (tools/px4_calibrate.py records PX4's; tests compare the emulator)

STEP_DATA_PATH = REFERENCE_PATH.parent / "px4_step_responses.json"

#: (name, duration s, (vn, ve, vd), yaw offset from the start heading, rad)
STEPS = (
    ("hover", 2.0, (0.0, 0.0, 0.0), 0.0),
    ("north_2", 5.0, (2.0, 0.0, 0.0), 0.0),
    ("stop_north", 4.0, (0.0, 0.0, 0.0), 0.0),
    ("east_5", 5.0, (0.0, 5.0, 0.0), 0.0),
    ("stop_east", 5.0, (0.0, 0.0, 0.0), 0.0),
    ("climb_1_5", 3.0, (0.0, 0.0, -1.5), 0.0),
    ("stop_climb", 2.0, (0.0, 0.0, 0.0), 0.0),
    ("descend_1", 3.0, (0.0, 0.0, 1.0), 0.0),
    ("stop_descend", 2.0, (0.0, 0.0, 0.0), 0.0),
    ("yaw_plus_90", 4.0, (0.0, 0.0, 0.0), math.pi / 2),
    ("yaw_back", 4.0, (0.0, 0.0, 0.0), 0.0),
)


async def fly_steps(s: Session) -> dict:
    """The calibration flight (:data:`STEPS`) on one vehicle; 10 Hz samples of each step in vehicle time."""
    api = s.api
    await s.take_off_to_hold()
    yaw0 = api.last("ATTITUDE").yaw
    sp = {"v": (0.0, 0.0, 0.0), "yaw": yaw0}

    async def stream():
        while True:
            api.setpoint_velocity(*sp["v"], sp["yaw"])
            await s.sleep(0.05)

    task = asyncio.get_running_loop().create_task(stream())
    out: dict = {"yaw0_rad": yaw0, "steps": []}
    try:
        await asyncio.sleep(0.2)
        for _ in range(5):  # confirm from HEARTBEAT, retry (a loaded machine can lose a command)
            await s.set_mode(6, 0)
            if await api.wait_mode(6, 0, s.wall(2.0)) is not None:
                break
        else:
            raise TimeoutError("OFFBOARD never confirmed")
        for name, dur, v, dyaw in STEPS:
            sp["v"], sp["yaw"] = v, yaw0 + dyaw
            lp0 = api.last("LOCAL_POSITION_NED")
            rows = []
            t_end = lp0.time_boot_ms + dur * 1000
            next_ms = lp0.time_boot_ms
            while True:
                lp = await api.wait_type("LOCAL_POSITION_NED", s.wall(1.0))
                if lp is None or lp.time_boot_ms > t_end:
                    break
                if lp.time_boot_ms >= next_ms:
                    att = api.last("ATTITUDE")
                    rows.append(
                        [
                            round((lp.time_boot_ms - lp0.time_boot_ms) / 1000, 2),
                            round(lp.x - lp0.x, 3),
                            round(lp.y - lp0.y, 3),
                            round(lp.z - lp0.z, 3),
                            round(lp.vx, 3),
                            round(lp.vy, 3),
                            round(lp.vz, 3),
                            round(math.remainder(att.yaw - yaw0, 2 * math.pi), 4),
                        ]
                    )
                    next_ms += 100
            out["steps"].append(
                {"name": name, "duration_s": dur, "sp_vel_ned_m_s": v, "sp_dyaw_rad": dyaw, "rows": rows}
            )
    finally:
        task.cancel()
    await s.set_mode(4, 3)
    await s.command(M.MAV_CMD_NAV_LAND, [0, 0, 0, math.nan, math.nan, math.nan, math.nan])
    await api.wait(
        lambda m: (
            m.get_type() == "HEARTBEAT"
            and m.get_srcComponent() == 1
            and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        ),
        s.wall(30.0),
    )
    return out


def step_metrics(rec: dict) -> dict[str, float]:
    """Per step: speed along the setpoint at 1/2/3 s and at the end, distance at the end; yaw error."""
    out: dict[str, float] = {}
    for st in rec["steps"]:
        rows, name, v = st["rows"], st["name"], st["sp_vel_ned_m_s"]
        if not rows:
            continue

        def at(t: float, rows=rows):
            return min(rows, key=lambda row: abs(row[0] - t))

        mag = math.hypot(*v)
        u = [c / mag for c in v] if mag > 0 else None
        for t in (1.0, 2.0, 3.0, st["duration_s"]):
            r = at(t)
            if u is not None:
                out[f"{name}.speed_{t:g}s"] = round(u[0] * r[4] + u[1] * r[5] + u[2] * r[6], 2)
            else:
                out[f"{name}.speed_{t:g}s"] = round(math.hypot(r[4], r[5], r[6]), 2)
            if st["sp_dyaw_rad"] or name == "yaw_back":
                out[f"{name}.yaw_err_{t:g}s_deg"] = round(
                    math.degrees(abs(math.remainder(r[7] - st["sp_dyaw_rad"], 2 * math.pi))), 1
                )
        r = rows[-1]
        out[f"{name}.dist_m"] = round(math.hypot(r[1], r[2], r[3]), 2)
    return out


async def record_steps(target: Target) -> dict:
    s = await _open_session(target)
    try:
        return await fly_steps(s)
    finally:
        s.api.close()
        if s.gcs is not None:
            s.gcs.close()


async def record_steps_on_emulator(speed: float = 1.0) -> dict:
    """:func:`record_steps` on one freshly started emulated vehicle (PX4 SITL's default scenario)."""
    from sim_bridge.ports import PortPlan, consecutive_free_udp_ports
    from sim_bridge.runner import RunnerConfig, SimRunner
    from sim_bridge.scenario import resolve_scenario, with_vehicle_count

    cfg = RunnerConfig(
        scenario=with_vehicle_count(resolve_scenario("px4_sitl"), 1),
        speed=speed,
        ports=PortPlan(base_port=consecutive_free_udp_ports(1), gcs_port=0, local_port_base=0,
                       gcs_local_port_base=0),
    )
    async with SimRunner(cfg) as sim:
        return await record_steps(Target(sim.endpoint_addresses()[0]["offboard"], None, 1, speed))


__all__ = [
    "GROUPS",
    "Obs",
    "REFERENCE_PATH",
    "Target",
    "compare",
    "observe_emulator",
    "observe_px4",
    "rate_band",
    "report",
    "time_band",
]


async def dump_params(target: Target) -> list[tuple[str, int, float]]:
    """Every parameter of a freshly booted autopilot: (name, MAV_PARAM_TYPE, value) sorted by name."""
    s = await _open_session(target)
    try:
        t0 = s.api.now()
        s.api.send(M.MAVLink_param_request_list_message(target.sysid, 1))
        first = await s.api.wait_type("PARAM_VALUE", s.wall(5.0))
        if first is None:
            return []
        await s.sleep(2.0 + first.param_count / 300)
        got: dict[int, object] = {}
        for r in s.api.since(t0, "PARAM_VALUE"):
            got.setdefault(r.msg.param_index, r.msg)
        missing = [k for k in range(first.param_count) if k not in got]
        for k in missing:  # re-read what UDP dropped
            s.api.send(M.MAVLink_param_request_read_message(target.sysid, 1, b"", k))
            m = await s.api.wait_type("PARAM_VALUE", s.wall(0.5), lambda m, k=k: m.param_index == k)
            if m is not None:
                got[k] = m
        from sim_bridge.autopilot import params as P

        def value(m):
            if m.param_type in (M.MAV_PARAM_TYPE_REAL32, M.MAV_PARAM_TYPE_REAL64):
                return float(f"{m.param_value:.7g}")
            return P.decode_bytewise(m.param_value, m.param_type)

        return sorted((m.param_id, m.param_type, value(m)) for m in got.values())
    finally:
        s.api.close()
        if s.gcs is not None:
            s.gcs.close()

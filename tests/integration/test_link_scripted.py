"""VehicleLink against a small pymavlink-scripted PX4 peer over real loopback UDP.

The peer (:class:`ScriptedPX4`) reproduces the PX4 behaviours the link must cope with, one per
knob: double ACK of mode commands, dropped ACKs, no ACK at all, OFFBOARD refused without a
setpoint stream, arming refused from LAND, HOME_POSITION only on request. Every test binds port 0,
waits on conditions with deadlines, and stops its traffic in ``finally``.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.errors import CommandError, LinkError, LinkTimeout
from swarm_ctl.link import LinkConfig, VehicleLink
from swarm_ctl.link.codec import VELOCITY_YAW_RATE_TYPE_MASK
from swarm_ctl.link.command import CommandTimeout
from swarm_ctl.link.core import DuplicateSystemId
from swarm_ctl.link.offboard import SetpointStreamError
from swarm_ctl.wire.px4_modes import FlightMode, decode_custom_mode, encode_custom_mode
from swarm_ctl.wire.udp import MavlinkEndpoint
from tests.support import run_async

SYSID = 7



@dataclass
class ScriptedPX4:
    """Minimal PX4-like autopilot (system ``sysid``, component 1) sending to one link address."""

    sysid: int = SYSID
    heartbeat_hz: float = 5.0
    double_ack_modes: bool = True
    drop_acks: dict[int, int] = field(default_factory=dict)   # command -> ACKs to drop first
    never_ack: set[int] = field(default_factory=set)
    silent_accept: set[int] = field(default_factory=set)  # act on it but never ACK
    in_progress_s: dict[int, float] = field(default_factory=dict)  # IN_PROGRESS, final ACK later
    mode: FlightMode = FlightMode.HOLD
    armed: bool = False
    landed: bool = True
    home_amsl_m: float = 488.0
    ep: MavlinkEndpoint | None = None
    commands: list = field(default_factory=list)
    setpoints: list = field(default_factory=list)
    gimbal: list = field(default_factory=list)
    received_heartbeats: list = field(default_factory=list)
    _tasks: list = field(default_factory=list)
    _sp_first: float | None = None

    async def start(self, link_addr):
        self.ep = await MavlinkEndpoint.open(("127.0.0.1", 0), remote=link_addr, on_message=self._on_msg)
        self._tasks.append(asyncio.create_task(self._telemetry()))
        return self

    def stop(self):
        for t in self._tasks:
            t.cancel()
        if self.ep is not None:
            self.ep.close()

    def send(self, msg, comp=1):
        self.ep.send(msg, self.sysid, comp)

    def heartbeat(self):
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                    base, self.mode.custom_mode, mavlink.MAV_STATE_STANDBY,
                                                    3))

    async def _telemetry(self):
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        n = 0
        while True:
            ms = int((loop.time() - t0) * 1000)
            if n % max(1, round(20 / self.heartbeat_hz)) == 0:
                self.heartbeat()
            z = 0.0 if self.landed else -10.0
            self.send(mavlink.MAVLink_local_position_ned_message(ms, 1.0, 2.0, z, 0.0, 0.0, 0.0))
            self.send(mavlink.MAVLink_attitude_message(ms, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0))
            landed = mavlink.MAV_LANDED_STATE_ON_GROUND if self.landed else mavlink.MAV_LANDED_STATE_IN_AIR
            self.send(mavlink.MAVLink_extended_sys_state_message(0, landed))
            n += 1
            await asyncio.sleep(0.05)

    def ack(self, msg, result):
        self.send(mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                      msg.get_srcComponent()))

    def _on_msg(self, msg, addr):
        t = msg.get_type()
        if t == "HEARTBEAT":
            self.received_heartbeats.append(msg)
        elif t == "SET_POSITION_TARGET_LOCAL_NED":
            now = asyncio.get_running_loop().time()
            if self._sp_first is None:
                self._sp_first = now
            self.setpoints.append(msg)
        elif t == "GIMBAL_MANAGER_SET_PITCHYAW":
            self.gimbal.append(msg)
        elif t == "COMMAND_LONG" and msg.target_system == self.sysid:
            self.commands.append(msg)
            if msg.command in self.never_ack:
                return
            if msg.command in self.silent_accept:
                self.ack = lambda *_: None  # swallow every ACK of this command
                try:
                    self._command(msg)
                finally:
                    del self.ack
                return
            if msg.command in self.in_progress_s:
                self.ack(msg, mavlink.MAV_RESULT_IN_PROGRESS)
                asyncio.get_running_loop().call_later(self.in_progress_s[msg.command], self._command, msg)
                return
            if self.drop_acks.get(msg.command, 0) > 0:
                self.drop_acks[msg.command] -= 1
                return
            self._command(msg)

    def _command(self, msg):
        c = msg.command
        if c == mavlink.MAV_CMD_REQUEST_MESSAGE and int(msg.param1) == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            self.ack(msg, mavlink.MAV_RESULT_ACCEPTED)
            self.send(mavlink.MAVLink_home_position_message(
                473977418, 85455940, int(self.home_amsl_m * 1000), 0.0, 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0))
        elif c == mavlink.MAV_CMD_DO_SET_MODE:
            mode = FlightMode.from_custom_mode(encode_custom_mode(int(msg.param2), int(msg.param3)))
            if self.double_ack_modes:
                self.ack(msg, mavlink.MAV_RESULT_ACCEPTED)  # PX4's MAVLink layer, at once
            ok = mode is not None
            if mode is FlightMode.OFFBOARD and self.armed:
                now = asyncio.get_running_loop().time()
                ok = self._sp_first is not None and now - self._sp_first >= 1.0
            if ok:
                self.mode = mode
            self.ack(msg, mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
        elif c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == 1.0 and self.mode in (FlightMode.LAND, FlightMode.OFFBOARD):
                self.ack(msg, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
                return
            self.armed = msg.param1 == 1.0
            self.ack(msg, mavlink.MAV_RESULT_ACCEPTED)
        elif c == mavlink.MAV_CMD_NAV_TAKEOFF:
            self.ack(msg, mavlink.MAV_RESULT_ACCEPTED)
            if self.armed:
                self.mode, self.landed = FlightMode.TAKEOFF, False
        elif c == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.ack(msg, mavlink.MAV_RESULT_ACCEPTED)
            self.mode = FlightMode.RTL
        elif c == mavlink.MAV_CMD_NAV_LAND:
            self.ack(msg, mavlink.MAV_RESULT_ACCEPTED)
            self.mode = FlightMode.LAND
        elif c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = int(msg.param1) != mavlink.MAVLINK_MSG_ID_HEARTBEAT
            self.ack(msg, mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_FAILED)
        else:
            self.ack(msg, mavlink.MAV_RESULT_UNSUPPORTED)


FAST = LinkConfig(ack_timeout_s=0.15, command_deadline_s=2.0, mode_confirm_s=2.0, arm_timeout_s=3.0,
                  offboard_timeout_s=4.0, heartbeat_period_s=0.2)


async def _pair(peer: ScriptedPX4 | None = None, config: LinkConfig = FAST):
    link = await VehicleLink("udpin://127.0.0.1:0", SYSID, config=config).start()
    peer = await (peer or ScriptedPX4()).start(link.endpoint.local_address)
    return link, peer


async def _stream(link: VehicleLink, vel=(0.0, 0.0, 0.0), rate_hz=20.0):
    while True:
        link.send_velocity_ned(np.array(vel), 0.0)
        await asyncio.sleep(1.0 / rate_hz)


async def _until(cond, timeout_s: float, step_s: float = 0.05) -> None:
    async with asyncio.timeout(timeout_s):
        while not cond():
            await asyncio.sleep(step_s)


@run_async()
async def test_wait_ready_requests_home_and_mirrors_state():
    link, peer = await _pair()
    try:
        st = await link.wait_ready(timeout_s=5.0)
        assert st.mode is FlightMode.HOLD and st.armed is False and st.on_ground
        np.testing.assert_allclose(st.pos_ned_m, [1.0, 2.0, 0.0])
        assert st.home is not None and st.home.alt_amsl_m == pytest.approx(488.0)
        assert st.yaw_rad == pytest.approx(0.5)
        assert st.time_boot_ms is not None and st.age_s("pos_ned_m", link.now_s()) < 1.0
        assert any(c.command == mavlink.MAV_CMD_REQUEST_MESSAGE for c in peer.commands)
        assert link.link_alive
        # our own heartbeat: onboard controller, component 191, our system id
        await link.wait_for(lambda s: bool(peer.received_heartbeats), 3.0, "peer hears us")
        hb = peer.received_heartbeats[0]
        assert hb.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
        assert hb.get_srcComponent() == mavlink.MAV_COMP_ID_ONBOARD_COMPUTER == 191
        assert hb.get_srcSystem() == SYSID
    finally:
        peer.stop()
        await link.close()


@run_async()
async def test_double_ack_last_one_wins_and_mode_confirmed_by_heartbeat():
    link, peer = await _pair()
    try:
        await link.wait_ready(timeout_s=5.0)
        # armed with no setpoints: ACCEPTED then TEMPORARILY_REJECTED -> refused
        peer.armed = True
        await link.wait_for(lambda s: bool(s.armed), 3.0, "armed")
        with pytest.raises(CommandError) as exc:
            await link.set_mode(FlightMode.OFFBOARD)
        assert exc.value.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        await link.set_mode(FlightMode.POSITION)
        assert link.state.mode is FlightMode.POSITION
        assert decode_custom_mode(link.state.custom_mode) == (3, 0)
    finally:
        peer.stop()
        await link.close()


@run_async()
async def test_lost_ack_is_retried_with_confirmation_counter():
    peer = ScriptedPX4(drop_acks={mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: 2})
    link, peer = await _pair(peer)
    try:
        await link.wait_ready(timeout_s=5.0)
        await link.set_message_interval("LOCAL_POSITION_NED", 50.0)
        sent = [c for c in peer.commands if c.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]
        assert [c.confirmation for c in sent] == [0, 1, 2]
        assert sent[0].param2 == pytest.approx(20000.0)
        with pytest.raises(CommandError) as exc:
            await link.set_message_interval("HEARTBEAT", 2.0)
        assert exc.value.result == mavlink.MAV_RESULT_FAILED
    finally:
        peer.stop()
        await link.close()


@run_async()
async def test_no_ack_gives_link_timeout_after_deadline():
    peer = ScriptedPX4(never_ack={mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH})
    link, peer = await _pair(peer)
    try:
        await link.wait_ready(timeout_s=5.0)
        t0 = link.now_s()
        with pytest.raises(LinkTimeout) as exc:
            await link.command_long(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, timeout_s=1.0, retries=10)
        assert isinstance(exc.value, CommandTimeout) and isinstance(exc.value, CommandError)
        assert exc.value.result is None
        assert link.now_s() - t0 >= 1.0 - 1e-3
        assert 2 <= sum(c.command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH for c in peer.commands) <= 11
    finally:
        peer.stop()
        await link.close()


@run_async(20.0)
async def test_arm_from_land_goes_hold_first_then_takeoff_offboard_land():
    peer = ScriptedPX4(mode=FlightMode.LAND)
    link, peer = await _pair(peer)
    stream = None
    try:
        await link.wait_ready(timeout_s=5.0)
        await link.arm()
        assert link.state.armed and link.state.mode is FlightMode.HOLD
        await link.takeoff(10.0)
        takeoff = [c for c in peer.commands if c.command == mavlink.MAV_CMD_NAV_TAKEOFF][-1]
        assert takeoff.param7 == pytest.approx(498.0) and math.isnan(takeoff.param4)
        with pytest.raises(SetpointStreamError):
            await link.start_offboard()
        stream = asyncio.create_task(_stream(link, vel=(1.0, 0.0, 0.0)))
        await _until(link.setpoint_stream_ok, 3.0)
        await link.start_offboard()
        assert link.state.mode is FlightMode.OFFBOARD
        sp = peer.setpoints[-1]
        assert sp.type_mask == VELOCITY_YAW_RATE_TYPE_MASK == 0x05C7
        assert sp.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED and sp.vx == pytest.approx(1.0)
        await link.land()
        assert link.state.mode is FlightMode.LAND
    finally:
        if stream is not None:
            stream.cancel()
        peer.stop()
        await link.close()


@run_async()
async def test_nan_and_inf_refused_locally():
    link, peer = await _pair()
    try:
        await link.wait_ready(timeout_s=5.0)
        before = link.endpoint.stats.messages_out
        for bad in ([math.nan, 0, 0], [0, math.inf, 0], [0, 0]):
            with pytest.raises(ValueError):
                link.send_velocity_ned(bad, 0.0)
        with pytest.raises(ValueError):
            link.send_velocity_ned([0, 0, 0], math.nan)
        with pytest.raises(ValueError):
            link.send_gimbal_pitch_yaw(math.inf, 0.0)
        assert link.endpoint.stats.messages_out - before <= 2  # only our own heartbeats, if any
        link.send_gimbal_pitch_yaw(-0.5, 1.0)
        await link.wait_for(lambda s: bool(peer.gimbal), 2.0, "gimbal command at the peer")
        g = peer.gimbal[0]
        assert g.pitch == pytest.approx(-0.5) and g.yaw == pytest.approx(1.0)
        assert math.isnan(g.pitch_rate) and math.isnan(g.yaw_rate)
        assert g.flags & mavlink.GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME
    finally:
        peer.stop()
        await link.close()


@run_async()
async def test_duplicate_system_id_refused():
    link, peer = await _pair()
    twin = None
    try:
        await link.wait_ready(timeout_s=5.0)
        twin = await ScriptedPX4().start(link.endpoint.local_address)
        with pytest.raises(DuplicateSystemId) as exc:
            await link.wait_for(lambda s: False, 3.0, "a fault")
        assert exc.value.system_id == SYSID
        assert link.fault is exc.value
        with pytest.raises(DuplicateSystemId):
            await link.arm()
        with pytest.raises(LinkError):
            link.send_velocity_ned([0, 0, 0], 0.0)
    finally:
        if twin is not None:
            twin.stop()
        peer.stop()
        await link.close()


@run_async()
async def test_subscription_filters_component():
    link, peer = await _pair()
    try:
        await link.wait_ready(timeout_s=5.0)
        with link.subscribe("CAMERA_TRACKING_IMAGE_STATUS", component=link.camera_component_id) as sub:
            status = mavlink.MAVLink_camera_tracking_image_status_message(
                mavlink.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE, mavlink.CAMERA_TRACKING_MODE_POINT, 0,
                0.4, 0.6, math.nan, math.nan, math.nan, math.nan, math.nan, 0)
            peer.send(status, comp=mavlink.MAV_COMP_ID_AUTOPILOT1)  # wrong component: filtered out
            peer.send(status, comp=mavlink.MAV_COMP_ID_CAMERA)
            msg = await sub.get(timeout_s=2.0)
            assert msg.get_srcComponent() == mavlink.MAV_COMP_ID_CAMERA and msg.point_x == pytest.approx(0.4)
            with pytest.raises(LinkTimeout):
                await sub.get(timeout_s=0.2)
    finally:
        peer.stop()
        await link.close()


@run_async()
async def test_in_progress_waits_without_resending():
    peer = ScriptedPX4(in_progress_s={mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: 0.6})
    link, peer = await _pair(peer)
    try:
        await link.wait_ready(timeout_s=5.0)
        await link.set_message_interval(mavlink.MAVLINK_MSG_ID_ATTITUDE, 10.0)
        assert sum(c.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL for c in peer.commands) == 1
    finally:
        peer.stop()
        await link.close()


@run_async()
async def test_lost_mode_ack_forgiven_when_heartbeat_shows_mode_and_disarm_revert():
    peer = ScriptedPX4(silent_accept={mavlink.MAV_CMD_DO_SET_MODE})
    link, peer = await _pair(peer)
    try:
        await link.wait_ready(timeout_s=5.0)
        await link.set_mode(FlightMode.POSITION)  # no ACK at all, HEARTBEAT shows it
        assert link.state.mode is FlightMode.POSITION
        peer.silent_accept.clear()
        await link.arm()
        # PX4 reverts to the last requested mode after a disarm (here OFFBOARD): arm() goes HOLD first
        peer.mode = FlightMode.OFFBOARD
        await link.disarm()
        assert link.state.armed is False
        await link.arm()
        assert link.state.armed and link.state.mode is FlightMode.HOLD
    finally:
        peer.stop()
        await link.close()


@run_async()
async def test_callbacks_rtl_and_interval_encoding():
    link, peer = await _pair()
    seen = []
    remove = link.add_message_callback("ATTITUDE", seen.append)
    try:
        await link.wait_ready(timeout_s=5.0)
        await link.wait_for(lambda s: len(seen) >= 3, 2.0, "ATTITUDE callbacks")
        assert all(m.get_type() == "ATTITUDE" and m.get_srcSystem() == SYSID for m in seen)
        remove()
        n = len(seen)
        await link.set_message_interval("ATTITUDE", 0.0)     # stop  -> -1
        await link.set_message_interval("ATTITUDE", None)    # default -> 0
        await link.request_message("HOME_POSITION")
        intervals = [c.param2 for c in peer.commands if c.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]
        assert intervals == [-1.0, 0.0]
        with pytest.raises(ValueError):
            await link.set_message_interval("ATTITUDE", -5.0)
        peer.armed, peer.landed = True, False
        await link.return_to_launch()
        assert link.state.mode is FlightMode.RTL
        assert len(seen) == n  # removed callback no longer called
    finally:
        peer.stop()
        await link.close()


def test_link_config_validation_and_url_errors():
    with pytest.raises(ValueError):
        LinkConfig(ack_backoff=0.5)
    with pytest.raises(ValueError):
        LinkConfig(command_deadline_s=math.nan)
    with pytest.raises(ValueError):
        LinkConfig(own_component_id=300)
    with pytest.raises(ValueError):
        VehicleLink("udpin://127.0.0.1:0", 0)
    with pytest.raises(LinkError):
        VehicleLink("ftp://1.2.3.4:5", 1)
    idle = VehicleLink("udpin://127.0.0.1:0", 1)
    assert idle.state.heartbeat_s is None and idle.state.mode is None  # empty mirror before start()
    with pytest.raises(LinkError):
        idle.send_velocity_ned([0.0, 0.0, 0.0], 0.0)  # not started


@run_async()
async def test_batch_is_one_datagram():
    link, peer = await _pair()
    seen: list[list[str]] = []
    orig = peer.ep._on_datagram
    parser = mavlink.MAVLink(None)

    def record(data, addr):
        seen.append([m.get_type() for m in parser.parse_buffer(data) or []])
        orig(data, addr)

    peer.ep._on_datagram = record
    try:
        await link.wait_ready(timeout_s=5.0)
        with link.batch():
            link.send_velocity_ned(np.array([1.0, 0.0, 0.0]), 0.0)
            link.send_gimbal_pitch_yaw(-0.5, math.nan)
            with link.batch():  # nested: still the outer datagram
                link.send_velocity_ned(np.array([2.0, 0.0, 0.0]), 0.0)
        await _until(lambda: any("GIMBAL_MANAGER_SET_PITCHYAW" in s for s in seen), 2.0)
        assert ["SET_POSITION_TARGET_LOCAL_NED", "GIMBAL_MANAGER_SET_PITCHYAW",
                "SET_POSITION_TARGET_LOCAL_NED"] in seen
        assert [m.vx for m in peer.setpoints[-2:]] == [1.0, 2.0]
        assert link.endpoint.faults.total() == 0
    finally:
        peer.stop()
        await link.close()

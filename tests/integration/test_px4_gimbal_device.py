"""The bridge as PX4's MAVLink gimbal device (``sim-bridge camera --gimbal-device``) against real PX4 SITL.

PX4 with MNT_MODE_IN=4 MNT_MODE_OUT=2 runs its gimbal manager (protocol v2) in the autopilot and
drives a gimbal device on its gimbal link (PX4 binds 13030+i).  The bridge, talking to that port
from an ephemeral one, answers PX4's REQUEST_MESSAGE(GIMBAL_DEVICE_INFORMATION), streams
GIMBAL_DEVICE_ATTITUDE_STATUS, and follows PX4's GIMBAL_DEVICE_SET_ATTITUDE slew-limited.  A client
on the API link takes control (DO_GIMBAL_MANAGER_CONFIGURE) and points the gimbal
(DO_GIMBAL_MANAGER_PITCHYAW); we check on PX4's GCS link what PX4 reports and forwards.
"""

from __future__ import annotations

import asyncio
import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.bridge.camera_bridge import CameraBridge
from sim_bridge.px4_sitl import Px4Sitl, px4_sitl_missing_reason
from sim_bridge.scenario import resolve_scenario
from swarm_ctl.link import codec
from swarm_ctl.wire.udp import MavlinkEndpoint
from tests.integration.px4_flight import GIMBAL_PARAMS
from tests.support import run_async

_MISSING = px4_sitl_missing_reason()
pytestmark = [pytest.mark.skipif(_MISSING is not None, reason=f"real PX4 SITL not available: {_MISSING}"),
              pytest.mark.timeout(120)]


def _is(name: str, comp: int | None = None):
    return lambda m: m.get_type() == name and (comp is None or m.get_srcComponent() == comp)


def _cmd(sysid: int, command: int, *params: float):
    return mavlink.MAVLink_command_long_message(sysid, 1, command, 0, *params, *([0.0] * (7 - len(params))))


class _GcsGimbal:
    """GIMBAL_DEVICE_ATTITUDE_STATUS (from component 154) on PX4's GCS link, kept as they arrive."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, float, float]] = []  # t, earth yaw (vehicle yaw ≈ 0), pitch
        self.info = None

    def on_message(self, msg, addr) -> None:
        if msg.get_srcComponent() != 154:
            return
        if msg.get_type() == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            yaw, pitch = codec.gimbal_earth_yaw_pitch(msg.q, msg.flags, 0.0)
            self.rows.append((asyncio.get_running_loop().time(), yaw, pitch))
        elif msg.get_type() == "GIMBAL_DEVICE_INFORMATION":
            self.info = msg

    async def wait(self, pred, timeout_s: float):
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while loop.time() < deadline:
            if self.rows and pred(self.rows[-1]):
                return self.rows[-1]
            await asyncio.sleep(0.02)
        return self.rows[-1] if self.rows else None


def test_bridge_is_px4s_gimbal_device():
    with Px4Sitl() as sitl:
        port = sitl.start(1, params=GIMBAL_PARAMS)[0]

        @run_async(90)
        async def main():
            seen = _GcsGimbal()
            gcs = await MavlinkEndpoint.open(("127.0.0.1", 0), remote=("127.0.0.1", port.gcs_local),
                                             on_message=seen.on_message)
            gcs.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, 8, 0, 0, 4, 3), 250, 190)
            api = None
            bridge = CameraBridge(resolve_scenario(None), gimbal_device=True, camera_out="autopilot",
                                  telemetry_urls=[f"udpout://127.0.0.1:{port.payload_local}"],
                                  gimbal_urls={port.system_id: f"udpout://127.0.0.1:{port.gimbal_local}"},
                                  greet_system_ids=[port.system_id], target_url=None)
            stop = asyncio.Event()
            task = asyncio.create_task(bridge.run(stop=stop))
            try:
                # PX4 found the device: its manager reports our limits, the device id = our component
                sid = port.system_id
                assert await seen.wait(lambda r: seen.info is not None, 20), "no gimbal device status via PX4"
                assert seen.info is not None and seen.info.pitch_min == pytest.approx(-math.pi / 2)
                # the agent's side (API link), opened now so its bounded queue holds only fresh messages
                api = await MavlinkEndpoint.open(("127.0.0.1", 0), remote=("127.0.0.1", port.api_local))
                # PX4 DENIES REQUEST_MESSAGE(GIMBAL_MANAGER_INFORMATION) for ≈ 1 s after the device answered
                gmi = None
                for _ in range(20):  # the message comes before its ACK
                    api.send(_cmd(sid, mavlink.MAV_CMD_REQUEST_MESSAGE, 280), sid, 191)
                    m = await api.recv_match(lambda m: _is("GIMBAL_MANAGER_INFORMATION")(m) or (
                        _is("COMMAND_ACK")(m) and m.command == 512), timeout_s=5)
                    if m.get_type() == "GIMBAL_MANAGER_INFORMATION":
                        gmi = m
                        break
                    await asyncio.sleep(0.5)
                assert gmi is not None, "PX4 never answered GIMBAL_MANAGER_INFORMATION"
                assert gmi.gimbal_device_id == 154
                assert gmi.pitch_max == pytest.approx(math.radians(30), abs=1e-6)
                # at rest: the device holds its start pitch (−30°), PX4 sends NaN attitudes (hold)
                _, _yaw0, pitch0 = await seen.wait(lambda r: True, 5)
                assert math.degrees(pitch0) == pytest.approx(-30.0, abs=0.1)
                # take control, then point: pitch −70°, yaw 90° earth frame (flags YAW_LOCK)
                api.send(_cmd(sid, mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, sid, 191, -1, -1), sid, 191)
                ack = await api.recv_match(lambda m: _is("COMMAND_ACK")(m) and m.command == 1001, timeout_s=5)
                assert ack.result == mavlink.MAV_RESULT_ACCEPTED
                t_cmd = asyncio.get_running_loop().time()
                nan, lock = math.nan, mavlink.GIMBAL_MANAGER_FLAGS_YAW_LOCK
                api.send(_cmd(sid, 1000, -70.0, 90.0, nan, nan, lock), sid, 191)  # DO_GIMBAL_MANAGER_PITCHYAW
                # slew-limited (90°/s): 40° of pitch and 90° of yaw take ≥ 1 s, and arrive within 5 s
                def there(r):
                    return abs(math.degrees(r[2]) + 70) < 0.5 and abs(math.degrees(r[1]) - 90) < 1

                got = await seen.wait(there, 5)
                assert got is not None
                t_there, yaw, pitch = got
                assert t_there - t_cmd >= 0.9, "the device moved faster than its slew rate"
                moving = [r for r in seen.rows if t_cmd < r[0] < t_there]
                assert len(moving) >= 10 and all(-70.5 < math.degrees(r[2]) < -29.5 for r in moving)
                assert math.degrees(pitch) == pytest.approx(-70.0, abs=0.5)
                assert math.degrees(yaw) == pytest.approx(90.0, abs=1.0)   # vehicle yaw ≈ 0 on the ground
                v = bridge.vehicles[port.system_id]
                cam_yaw, cam_pitch = v.camera_attitude(bridge.now(), math.radians(-30))
                assert math.degrees(cam_pitch) == pytest.approx(-70.0, abs=0.5)  # the camera looks through it
                assert v.gimbal.counts["set_attitude"] > 0 and v.gimbal.counts["info_requests"] >= 1
                # the status stream, as forwarded by PX4: ≥ 20 Hz
                n0, t0 = len(seen.rows), asyncio.get_running_loop().time()
                await asyncio.sleep(2.0)
                rate = (len(seen.rows) - n0) / (asyncio.get_running_loop().time() - t0)
                assert rate >= 20.0, f"gimbal status via PX4 at {rate:.1f} Hz"
            finally:
                stop.set()
                await task
                gcs.close()
                if api is not None:
                    api.close()

        main()

"""Every message the emulator can send (streams and REQUEST_MESSAGE answers) builds and encodes,
and decodes back with the same id — including the raw frames pymavlink cannot encode."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as M

from sim_bridge import telemetry
from sim_bridge.framing import pack_v2
from sim_bridge.runner import RunnerConfig, SimRunner
from sim_bridge.scenario import resolve_scenario


@pytest.fixture(scope="module")
def vehicle():
    sim = SimRunner(RunnerConfig(scenario=resolve_scenario("px4_sitl")))
    sim.geo.update(0, sim.fleet.reported_pos_ned_m())  # what the physics step does
    return sim.vehicles[0]


@pytest.mark.parametrize("msgid", sorted(telemetry.BUILDABLE))
def test_builds_encodes_and_decodes(vehicle, msgid):
    msg = telemetry.build(msgid, vehicle, 5.0)
    if msgid in telemetry.GIMBAL_IDS:  # px4_sitl has no gimbal, as PX4 SITL: none of these
        assert msg is None
        return
    assert msg is not None
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = pack_v2(msg, mav)
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    out = parser.parse_buffer(frame)
    assert out and len(out) == 1
    got = out[0]
    if got.get_type().startswith("UNKNOWN_"):  # no pymavlink decoder: frame intact
        assert got.get_type() == f"UNKNOWN_{msgid}"
    else:
        assert got.get_msgId() == msgid


def test_raw_frames_have_px4_crc():
    """CURRENT_MODE as PX4 sends it in HOLD (captured frame's payload + CRC extra 193)."""
    raw = telemetry.RawMessage(436, "CURRENT_MODE", 193, bytes.fromhex("0000040300000403"))
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = pack_v2(raw, mav)
    assert frame[7:10] == bytes((436 & 0xFF, 436 >> 8, 0))
    body = frame[1:-2]
    assert int.from_bytes(frame[-2:], "little") == M.x25crc(body + bytes((193,))).crc

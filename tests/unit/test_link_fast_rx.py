"""Fast receive path: same messages as pymavlink's parser, unused ids skipped, bad input falls back."""

from __future__ import annotations

import asyncio
import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from swarm_ctl.link.fast_rx import FilteringEndpoint, decode_datagram, message_ids
from swarm_ctl.link.vehicle_link import LINK_MESSAGES


def _samples() -> list[mavlink.MAVLink_message]:
    """One of every message the link and the agent read, plus some it skips (arrays, chars, NaN)."""
    nan = math.nan
    return [
        mavlink.MAVLink_heartbeat_message(2, 12, 157, 393216, 4, 3),
        mavlink.MAVLink_command_ack_message(176, 0, 5, 0, 7, 191),
        mavlink.MAVLink_local_position_ned_message(1234, 1.5, -2.25, -10.0, 0.1, -0.2, 0.3),
        mavlink.MAVLink_attitude_message(1234, 0.01, -0.02, 3.1, 0.0, 0.0, 0.25),
        mavlink.MAVLink_global_position_int_message(99, 473977418, 85455939, 498000, 10000, 1, -2, 3, 9000),
        mavlink.MAVLink_extended_sys_state_message(0, 2),
        mavlink.MAVLink_home_position_message(473977418, 85455939, 488000, 0.0, 0.0, 0.0,
                                              [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0),
        mavlink.MAVLink_sys_status_message(1, 2, 3, 100, 16000, -1, 87, 0, 0, 0, 0, 0, 0),
        mavlink.MAVLink_battery_status_message(0, 1, 1, 250, [4000] * 10, -1, -1, -1, 77),
        mavlink.MAVLink_timesync_message(0, 123456789),
        mavlink.MAVLink_gimbal_device_attitude_status_message(0, 0, 2400, 64, [0.9, 0.1, -0.3, 0.2],
                                                              nan, nan, nan, 0),
        mavlink.MAVLink_camera_tracking_image_status_message(1, 1, 2, 0.4, 0.6, nan, nan, nan, nan, 0),
        mavlink.MAVLink_attitude_quaternion_message(5, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        mavlink.MAVLink_statustext_message(6, b"Takeoff detected"),
        mavlink.MAVLink_altitude_message(5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0),
    ]


def _pack(msgs, sysid=1, compid=1) -> bytes:
    tx = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    out = b""
    for i, m in enumerate(msgs):
        tx.seq = (17 + i) % 256
        out += m.pack(tx)
    return out


def _same(a, b) -> None:
    assert type(a) is type(b)
    assert repr(a.to_dict()) == repr(b.to_dict())  # repr: NaN fields compare equal
    assert a.get_header().__dict__ == b.get_header().__dict__
    assert (a.get_msgbuf(), a.get_payload(), a.get_crc(), a.get_signed()) == \
        (b.get_msgbuf(), b.get_payload(), b.get_crc(), b.get_signed())
    assert set(a.__dict__) == set(b.__dict__)


def test_decodes_exactly_what_pymavlink_decodes():
    data = _pack(_samples())
    ref = mavlink.MAVLink(None)
    ref.robust_parsing = True
    want = ref.parse_buffer(data)
    got, skipped = decode_datagram(data, None)
    assert skipped == 0 and len(got) == len(want) == len(_samples())
    for a, b in zip(got, want, strict=True):
        _same(a, b)


def test_skips_unaccepted_ids_and_keeps_the_rest():
    data = _pack(_samples())
    accept = message_ids(LINK_MESSAGES)
    got, skipped = decode_datagram(data, accept)
    assert {m.get_type() for m in got} == set(LINK_MESSAGES)
    assert skipped == 4  # tracking status, attitude quaternion, statustext, altitude
    assert message_ids(["ATTITUDE", "NO_SUCH_MESSAGE"]) == {mavlink.MAVLINK_MSG_ID_ATTITUDE}


def test_irregular_datagrams_are_left_to_pymavlink():
    frames = _pack(_samples()[:3])
    accept = message_ids(LINK_MESSAGES)
    bad_crc = bytearray(frames)
    bad_crc[-1] ^= 0xFF  # last frame (LOCAL_POSITION_NED, accepted): CRC broken
    assert decode_datagram(bytes(bad_crc), accept) is None
    assert decode_datagram(b"\x00" + frames, accept) is None  # garbage before a frame
    assert decode_datagram(frames[:-3], accept) is None  # truncated
    signed = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signed.signing.secret_key = bytes(32)
    signed.signing.sign_outgoing = True
    signed.signing.link_id = 0
    signed.signing.timestamp = 1
    assert decode_datagram(_samples()[2].pack(signed), accept) is None
    v1 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    assert decode_datagram(_samples()[2].pack(v1, force_mavlink1=True), accept) is None  # MAVLink 1
    assert decode_datagram(b"", accept) == ([], 0)


async def _endpoint_run(datagrams: list[bytes], accept) -> tuple[FilteringEndpoint, list]:
    got: list = []
    ep = await FilteringEndpoint.open(("127.0.0.1", 0), on_message=lambda m, a: got.append(m))
    ep.accept = accept
    for d in datagrams:
        ep._on_datagram(d, ("127.0.0.1", 9))
    ep.close()
    return ep, got


def test_endpoint_counts_faults_like_the_transport():
    good = _pack(_samples())
    bad_crc = bytearray(_pack(_samples()[2:3]))
    bad_crc[-2] ^= 0x55
    ep, got = asyncio.run(_endpoint_run([good, bytes(bad_crc), b"\x01\x02garbage"],
                                        message_ids(LINK_MESSAGES)))
    assert [m.get_type() for m in got] == list(LINK_MESSAGES)  # the bad frame never delivered
    assert ep.skipped == 4
    assert ep.faults["bad crc"] == 1 and ep.faults["garbage"] >= 1
    assert ep.stats.datagrams_in == 3 and ep.stats.messages_in == len(LINK_MESSAGES)
    assert ep.remote_address == ("127.0.0.1", 9)  # learned from the first valid datagram
    ep, got = asyncio.run(_endpoint_run([good], None))  # accept None = everything
    assert len(got) == len(_samples()) and ep.skipped == 0


@pytest.mark.parametrize("n", [1, 2])
def test_round_trip_after_skipping_keeps_frame_boundaries(n):
    # an unaccepted frame with a long payload between accepted ones must not shift the parse
    msgs = [_samples()[13]] * n + [_samples()[2]] + [_samples()[13]] * n + [_samples()[3]]
    got, skipped = decode_datagram(_pack(msgs), message_ids(LINK_MESSAGES))
    assert [m.get_type() for m in got] == ["LOCAL_POSITION_NED", "ATTITUDE"] and skipped == 2 * n
    assert got[0].x == 1.5 and got[1].yawspeed == 0.25

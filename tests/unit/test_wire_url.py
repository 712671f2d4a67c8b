"""Endpoint URLs in MAVSDK's forms, and the stream framer's resynchronisation (pure, no sockets)."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.errors import LinkError
from swarm_ctl.wire.framing import StreamFramer
from swarm_ctl.wire.url import DEFAULT_BAUD, SerialUrl, TcpUrl, UdpUrl, parse_url


def test_every_mavsdk_form_parses():
    assert parse_url("udpin://0.0.0.0:14540") == UdpUrl("udpin", "0.0.0.0", 14540)
    assert parse_url("udp://:14550") == UdpUrl("udpin", "127.0.0.1", 14550)
    assert parse_url("udpout://127.0.0.1:14580").address == ("127.0.0.1", 14580)
    assert parse_url("tcpin://0.0.0.0:5760") == TcpUrl("tcpin", "0.0.0.0", 5760)
    assert parse_url("tcpout://127.0.0.1:5760") == TcpUrl("tcpout", "127.0.0.1", 5760)
    assert parse_url("tcp://127.0.0.1:5760") == TcpUrl("tcpout", "127.0.0.1", 5760)
    assert parse_url("serial:///dev/ttyUSB0:921600") == SerialUrl("/dev/ttyUSB0", 921600)
    assert parse_url("serial:///dev/serial/by-id/usb-FTDI-if00") == SerialUrl(
        "/dev/serial/by-id/usb-FTDI-if00", DEFAULT_BAUD)
    assert str(parse_url("serial:///dev/pts/3:57600")) == "serial:///dev/pts/3:57600"


def test_udpout_bind_is_a_fixed_local_port_and_round_trips():
    u = parse_url("udpout://127.0.0.1:14581?bind=14541")
    assert u == UdpUrl("udpout", "127.0.0.1", 14581, 14541) and u.address == ("127.0.0.1", 14581)
    assert str(u) == "udpout://127.0.0.1:14581?bind=14541" and parse_url(str(u)) == u
    assert parse_url("udpout://127.0.0.1:14581").bind_port is None


@pytest.mark.parametrize("bad, why", [
    ("udpout://127.0.0.1:14581?bind=0", "local port 1..65535"),
    ("udpout://127.0.0.1:14581?bind=", "local port 1..65535"),
    ("udpout://127.0.0.1:14581?port=14541", "only option is"),
    ("udpin://127.0.0.1:14541?bind=14541", "udpout only"),
    ("tcpout://127.0.0.1:5760?bind=1", "udpout only"),
    ("ftp://1.2.3.4:5", "scheme must be"),
    ("udpin://host", "port"),
    ("udpin:14540", "expected"),
    ("udpout://0.0.0.0:1", "concrete remote host"),
    ("tcpout://0.0.0.0:5760", "concrete remote host"),
    ("tcpout://127.0.0.1:0", "server's port"),
    ("udpin://h:70000", "out of range"),
    ("serial://ttyUSB0:57600", "absolute device path"),
    ("serial:///dev/ttyUSB0:12345", "not a standard rate"),
])
def test_malformed_urls_say_what_is_wrong(bad, why):
    with pytest.raises(LinkError, match=why):
        parse_url(bad)


def _frames(n: int, signed: bool = False) -> list[bytes]:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    if signed:
        mav.signing.secret_key = bytes(range(32))
        mav.signing.link_id = 1
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = 1
    return [mavlink2.MAVLink_heartbeat_message(2, 12, 0, i, 4, 3).pack(mav) for i in range(n)]


def _kinds(msgs) -> list[str]:
    return [m.get_type() for m in msgs]


def test_framer_joins_frames_fed_a_byte_at_a_time():
    framer = StreamFramer(mavlink2.MAVLink(None))
    got = []
    for b in b"".join(_frames(5)):
        got += framer.feed(bytes([b]))
    assert _kinds(got) == ["HEARTBEAT"] * 5
    assert [m.custom_mode for m in got] == [0, 1, 2, 3, 4]
    assert framer.pending == 0


def test_framer_skips_garbage_between_frames():
    f = _frames(2)
    framer = StreamFramer(mavlink2.MAVLink(None))
    got = framer.feed(b"\x00junk\x01" + f[0] + b"\x55\xaa" + f[1])
    assert _kinds(got) == ["BAD_DATA", "HEARTBEAT", "BAD_DATA", "HEARTBEAT"]
    assert "prefix" in got[0].reason


def test_framer_recovers_the_frame_after_one_cut_in_half():
    """A frame cut short (bytes lost on a serial line) must not swallow the good frame after it."""
    f = _frames(3)
    framer = StreamFramer(mavlink2.MAVLink(None))
    got = framer.feed(f[0][: len(f[0]) // 2] + f[1] + f[2])
    good = [m for m in got if m.get_type() == "HEARTBEAT"]
    assert [m.custom_mode for m in good] == [1, 2]
    assert any("CRC" in m.reason or "length" in m.reason for m in got if m.get_type() == "BAD_DATA")
    # pymavlink's own stream parser loses the frame that follows the cut one (it skips the
    # whole announced length): the reason the framer exists
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    theirs = [m for m in (mav.parse_buffer(f[0][: len(f[0]) // 2] + f[1] + f[2]) or [])
              if m.get_type() == "HEARTBEAT"]
    assert len(theirs) < 2


def test_framer_keeps_a_partial_frame_until_the_rest_arrives_and_reset_drops_it():
    f = _frames(1)[0]
    framer = StreamFramer(mavlink2.MAVLink(None))
    assert framer.feed(f[:7]) == []
    assert framer.pending == 7
    assert _kinds(framer.feed(f[7:])) == ["HEARTBEAT"]
    framer.feed(f[:4])
    assert framer.reset() == 4 and framer.pending == 0


def test_framer_reads_signed_frames_and_mavlink1():
    signed = _frames(2, signed=True)
    v1 = mavlink2.MAVLink(None, srcSystem=9, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    frame_v1 = mavlink2.MAVLink_heartbeat_message(2, 12, 0, 7, 4, 3).pack(v1, force_mavlink1=True)
    framer = StreamFramer(mavlink2.MAVLink(None))
    got = framer.feed(signed[0] + frame_v1 + signed[1])
    assert _kinds(got) == ["HEARTBEAT"] * 3
    assert bytes(got[0].get_msgbuf()) == signed[0]  # the signature block travels with the frame
    assert got[1].get_srcSystem() == 9


def test_framer_does_not_take_a_cut_frame_for_an_unknown_id():
    """Cut after 6 bytes, a frame's header borrows the next frame's start as its message id (9 here,
    which the dialect does not define, so no CRC can refute it): the good frame inside still wins."""
    f = _frames(2)
    framer = StreamFramer(mavlink2.MAVLink(None))
    got = framer.feed(f[0][:6] + f[1])
    assert [m.custom_mode for m in got if m.get_type() == "HEARTBEAT"] == [1]
    # a genuine unknown-id frame (PX4 sends several) is still one message, not garbage
    unknown = bytearray(f[0])
    unknown[7:10] = (436).to_bytes(3, "little")  # CURRENT_MODE: not in pymavlink's common
    got = StreamFramer(mavlink2.MAVLink(None)).feed(bytes(unknown) + f[1])
    assert _kinds(got) == ["UNKNOWN_436", "HEARTBEAT"]

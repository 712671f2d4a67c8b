"""MavlinkEndpoint over real loopback UDP: URLs, per-sender sequence numbers, bad-frame counting."""

from __future__ import annotations

import asyncio
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.errors import LinkError, LinkTimeout
from swarm_ctl.wire.ratelog import RateLimitedLog
from swarm_ctl.wire.udp import MavlinkEndpoint


def run_async(fn):
    """Run an async test body in a fresh event loop (no pytest-asyncio dependency)."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        return asyncio.run(asyncio.wait_for(fn(*args, **kwargs), 20.0))

    return wrapper


def _hb() -> mavlink2.MAVLink_heartbeat_message:
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
    )


@run_async
async def test_udpin_learns_remote_and_answers():
    server = await MavlinkEndpoint.from_url("udpin://127.0.0.1:0")
    port = server.local_address[1]
    client = await MavlinkEndpoint.from_url(f"udpout://127.0.0.1:{port}")
    try:
        assert server.remote_address is None
        server.send(_hb(), 1, 1)  # no remote yet: dropped, counted
        assert server.stats.dropped_no_remote == 1
        client.send(_hb(), 255, 190)
        msg, addr = await server.recv(timeout_s=2.0)
        assert msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 255 and msg.get_srcComponent() == 190
        assert server.remote_address == client.local_address == addr
        server.send(_hb(), 1, 1)
        reply, _ = await client.recv(timeout_s=2.0)
        assert reply.get_srcSystem() == 1
    finally:
        server.close()
        client.close()


@run_async
async def test_sequence_numbers_per_sender():
    rx = await MavlinkEndpoint.open(("127.0.0.1", 0))
    tx = await MavlinkEndpoint.open(("127.0.0.1", 0), remote=rx.local_address)
    try:
        for _ in range(3):
            tx.send(_hb(), 1, 1)
            tx.send(_hb(), 1, 100)
        seqs: dict[int, list[int]] = {1: [], 100: []}
        for _ in range(6):
            msg, _ = await rx.recv(timeout_s=2.0)
            seqs[msg.get_srcComponent()].append(msg.get_seq())
        assert seqs == {1: [0, 1, 2], 100: [0, 1, 2]}
    finally:
        rx.close()
        tx.close()


@run_async
async def test_bad_frames_counted_and_link_survives():
    got: list[mavlink2.MAVLink_message] = []
    rx = await MavlinkEndpoint.open(("127.0.0.1", 0), on_message=lambda m, a: got.append(m))
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        good = _hb().pack(mavlink2.MAVLink(None, 7, 1))
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0xFF
        unknown = bytearray(_hb().pack(mavlink2.MAVLink(None, 7, 1)))
        unknown[7] = 0x55  # msgid low byte -> an id the dialect does not know (CRC can't be checked)
        unknown[8] = 0x55
        junk = b"\x00garbage\xff" * 5
        for payload in (junk, bytes(bad_crc), good[:7], bytes(unknown), b"\xfd" * 300, good):
            raw.sendto(payload, rx.local_address)
        async with asyncio.timeout(3.0):
            while not got:
                await asyncio.sleep(0.01)
        assert [m.get_srcSystem() for m in got] == [7]
        assert rx.faults["garbage"] >= 1
        assert rx.faults["bad crc"] >= 1
        assert rx.faults["truncated frame"] >= 1
        assert rx.faults["unknown message id"] >= 1
    finally:
        raw.close()
        rx.close()


@run_async
async def test_px4_messages_pymavlink_lacks_are_counted_not_faults():
    """PX4 sends TIME_ESTIMATE_TO_TARGET (380), EVENT (410), … on every link; pymavlink's common
    lacks them: counted, not faults."""
    got: list[mavlink2.MAVLink_message] = []
    rx = await MavlinkEndpoint.open(("127.0.0.1", 0), on_message=lambda m, a: got.append(m))
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        frames = []
        for msgid in (380, 411, 0x5555):
            f = bytearray(_hb().pack(mavlink2.MAVLink(None, 7, 1)))
            f[7:10] = msgid.to_bytes(3, "little")
            frames.append(bytes(f))
        for payload in (*frames, _hb().pack(mavlink2.MAVLink(None, 7, 1))):
            raw.sendto(payload, rx.local_address)
        async with asyncio.timeout(3.0):
            while not got:
                await asyncio.sleep(0.01)
        assert [m.get_type() for m in got] == ["HEARTBEAT"]
        assert rx.stats.undecoded_px4_in == 2
        assert rx.faults["unknown message id"] == 1  # 0x5555: a real unknown
    finally:
        raw.close()
        rx.close()


@run_async
async def test_recv_timeout_and_queue_bound():
    rx = await MavlinkEndpoint.open(("127.0.0.1", 0), queue_size=2)
    tx = await MavlinkEndpoint.open(("127.0.0.1", 0), remote=rx.local_address)
    try:
        with pytest.raises(LinkTimeout):
            await rx.recv(timeout_s=0.05)
        for _ in range(5):
            tx.send(_hb(), 1, 1)
        async with asyncio.timeout(3.0):
            while rx.stats.datagrams_in < 5:
                await asyncio.sleep(0.01)
        assert rx.stats.dropped_queue_full == 3
        m1, _ = await rx.recv(timeout_s=1.0)
        assert m1.get_seq() == 3  # oldest dropped
    finally:
        rx.close()
        tx.close()


@run_async
async def test_bind_conflict_raises_link_error():
    a = await MavlinkEndpoint.open(("127.0.0.1", 0))
    try:
        with pytest.raises(LinkError):
            await MavlinkEndpoint.open(a.local_address)
    finally:
        a.close()


def test_fast_framing_is_byte_identical_to_pymavlink():
    import math

    from sim_bridge.mavlink.framing import pack_v2

    msgs = [
        mavlink2.MAVLink_attitude_message(5, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0),
        mavlink2.MAVLink_attitude_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),  # all-zero payload
        mavlink2.MAVLink_statustext_message(4, b"hello"),
        mavlink2.MAVLink_camera_tracking_image_status_message(1, 2, 3, math.nan, 0.5, 0, 0, 0, 0, 0),
        _hb(),
    ]
    a, b = mavlink2.MAVLink(None, 3, 100), mavlink2.MAVLink(None, 3, 100)
    for msg in msgs:
        for seq in (0, 77, 255):
            a.seq = b.seq = seq
            assert pack_v2(msg, a) == msg.pack(b)


async def _batch_body():
    rx = await MavlinkEndpoint.open(("127.0.0.1", 0))
    tx = await MavlinkEndpoint.open(("127.0.0.1", 0), remote=rx.local_address)
    try:
        for _ in range(100):
            tx.queue(_hb(), 1, 1)
        tx.flush()
        got = [await rx.recv(timeout_s=2.0) for _ in range(100)]
        assert [m.get_seq() for m, _ in got] == [k % 256 for k in range(100)]
        assert tx.stats.messages_out == 100 and 1 < tx.stats.datagrams_out < 100
    finally:
        rx.close()
        tx.close()


def test_batched_frames_in_one_datagram():
    asyncio.run(asyncio.wait_for(_batch_body(), 10.0))


async def _close_body():
    rx = await MavlinkEndpoint.open(("127.0.0.1", 0))
    tx = await MavlinkEndpoint.open(("127.0.0.1", 0), remote=rx.local_address)
    tx.send(_hb(), 1, 1)
    got = []

    async def consume():
        async for msg, _ in rx.messages():
            got.append(msg)

    task = asyncio.ensure_future(consume())
    async with asyncio.timeout(3.0):
        while not got:
            await asyncio.sleep(0.01)
    rx.close()
    await asyncio.wait_for(task, 2.0)  # the iterator ends instead of hanging
    with pytest.raises(LinkError):
        await rx.recv(timeout_s=1.0)
    tx.close()


def test_messages_iterator_ends_on_close():
    asyncio.run(asyncio.wait_for(_close_body(), 10.0))


def test_rate_limited_log(caplog):
    import logging

    now = [0.0]
    rl = RateLimitedLog(logging.getLogger("t"), interval_s=10.0, clock=lambda: now[0])
    with caplog.at_level(logging.WARNING, logger="t"):
        for i in range(100):
            now[0] = i * 0.1
            rl.fault("bad crc", "x")
        now[0] = 20.0
        rl.fault("bad crc", "x")
    assert rl.counts["bad crc"] == 101
    assert len(caplog.records) == 2


async def _emulator_wire_body(scenario_name: str, n: int) -> None:
    from sim_bridge.ports import PortPlan
    from sim_bridge.runner import RunnerConfig, SimRunner
    from sim_bridge.scenario import resolve_scenario, with_vehicle_count
    from tests.ports import free_udp_ports

    base = free_udp_ports(n + 1)[0]
    sinks = []
    for port in range(base, base + n + 1):  # offboard remotes base..base+n-1, GCS base+n
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        s.bind(("127.0.0.1", port))
        s.setblocking(False)
        sinks.append(s)
    ports = PortPlan(base_port=base, gcs_port=base + n, local_port_base=0, gcs_local_port_base=0)
    sc = with_vehicle_count(resolve_scenario(scenario_name), n)
    datagrams: list[bytes] = []
    loop = asyncio.get_running_loop()
    for s in sinks:
        loop.add_reader(s.fileno(), lambda s=s: datagrams.append(s.recv(65536)))
    try:
        await SimRunner(RunnerConfig(scenario=sc, duration_s=2.5, ports=ports)).run()
    finally:
        for s in sinks:
            loop.remove_reader(s.fileno())
            s.close()
    frames = checked = 0
    ids = set()
    for data in datagrams:
        last: dict[tuple[int, int], int] = {}
        k = 0
        while k < len(data):  # MAVLink 2 frames back to back: STX 0xFD, len, ..., payload, CRC
            assert data[k] == 253, f"not a MAVLink 2 frame at byte {k}"
            raw = data[k : k + 12 + data[k + 1]]
            k += len(raw)
            frames += 1
            seq, key, msgid = raw[4], (raw[5], raw[6]), int.from_bytes(raw[7:10], "little")
            if key in last:  # one sender's frames in one datagram: consecutive sequence numbers
                assert seq == (last[key] + 1) % 256, (msgid, key)
            last[key] = seq
            ids.add(msgid)
            if msgid not in mavlink2.mavlink_map:
                continue  # ids pymavlink cannot encode (raw frames, tests/unit/test_sim_messages.py)
            parser = mavlink2.MAVLink(None)
            (m,) = parser.parse_buffer(raw)
            assert m.get_type() != "BAD_DATA", "a frame with a bad CRC or header"
            packer = mavlink2.MAVLink(None, *key)
            packer.seq = seq
            assert m.pack(packer) == raw, m.get_type()
            checked += 1
    assert frames > n * 500 and checked > 0.9 * frames, (frames, checked)
    assert {mavlink2.MAVLINK_MSG_ID_ATTITUDE, mavlink2.MAVLINK_MSG_ID_ODOMETRY,
            mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink2.MAVLINK_MSG_ID_SYS_STATUS} <= ids


@pytest.mark.parametrize("scenario_name", ["px4_sitl", "paper"])
def test_emulator_wire_output_is_pymavlink_exact(scenario_name):
    """Everything the emulator streams (both links, a small fleet, on the ground and airborne with
    camera and gimbal), received on real sockets: every frame parses with a valid CRC, one sender's
    frames in a datagram have consecutive sequence numbers, and re-packing each decoded message
    with pymavlink (same sender, same sequence number) gives the very bytes on the wire."""
    asyncio.run(asyncio.wait_for(_emulator_wire_body(scenario_name, 4), 30.0))

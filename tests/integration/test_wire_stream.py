"""Stream endpoints on real sockets and real ptys: TCP both ways, serial through pyserial, a pty as
the device end; garbage and half frames on the stream; a peer or a device that goes and comes back;
pymavlink's own client (mavutil) on the other end."""

from __future__ import annotations

import asyncio
import os
import socket
import tty

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.wire.connect import open_endpoint
from swarm_ctl.wire.stream import StreamEndpoint
from tests.support import run_async


def _heartbeat(custom_mode: int = 0) -> mavlink2.MAVLink_heartbeat_message:
    return mavlink2.MAVLink_heartbeat_message(2, 12, 0, custom_mode, 4, 3)


def _frame(custom_mode: int, sysid: int = 1) -> bytes:
    return _heartbeat(custom_mode).pack(mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1))


async def _recv_modes(ep, n: int, timeout_s: float = 5.0) -> list[int]:
    got = []
    while len(got) < n:
        msg, _ = await ep.recv(timeout_s)
        if msg.get_type() == "HEARTBEAT":
            got.append(msg.custom_mode)
    return got


async def _until(pred, timeout_s: float = 5.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not pred():
            await asyncio.sleep(0.02)


@run_async(30)
async def test_tcp_client_and_server_exchange_and_the_client_reconnects():
    server = await open_endpoint("tcpin://127.0.0.1:0", name="server")
    port = server.local_address[1]
    client = await open_endpoint(f"tcpout://127.0.0.1:{port}", name="client", reconnect_s=0.05)
    await client.wait_connected(5)
    await server.wait_connected(5)
    client.send(_heartbeat(1), 255, 190)
    msg, addr = await server.recv(5)
    assert msg.custom_mode == 1 and addr == client.local_address
    server.send(_heartbeat(2), 1, 1, addr)  # a reply to the client that asked
    assert await _recv_modes(client, 1) == [2]

    # the server goes away (a MAVLink router restarting): the client notices and keeps trying
    server.close()
    await _until(lambda: not client.link.connected)
    client.send(_heartbeat(3), 255, 190)  # nowhere to go: dropped and counted, not raised
    assert client.stats.dropped_no_remote >= 1
    server2 = await open_endpoint(f"tcpin://127.0.0.1:{port}", name="server2")
    await client.wait_connected(5)
    client.send(_heartbeat(4), 255, 190)
    assert (await server2.recv(5))[0].custom_mode == 4
    assert client.link.connects == 2 and client.link.disconnects == 1
    assert client.link.summary()["connected"] is True
    client.close()
    server2.close()


@run_async(30)
async def test_tcp_server_serves_several_clients_and_pymavlink_reads_it():
    server = await open_endpoint("tcpin://127.0.0.1:0", name="server")
    port = server.local_address[1]
    a = await open_endpoint(f"tcp://127.0.0.1:{port}", name="a")
    await a.wait_connected(5)
    # pymavlink's own TCP client, as a GCS or a script would connect
    conn = await asyncio.to_thread(mavutil.mavlink_connection, f"tcp:127.0.0.1:{port}",
                                   source_system=250, autoreconnect=False)
    await _until(lambda: server.link.clients == 2)
    server.send(_heartbeat(7), 1, 1)  # no address: every client
    assert await _recv_modes(a, 1) == [7]
    got = await asyncio.to_thread(conn.recv_match, type="HEARTBEAT", blocking=True, timeout=5)
    assert got is not None and got.custom_mode == 7 and got.get_srcSystem() == 1
    conn.mav.heartbeat_send(6, 8, 0, 9, 0)
    msg, _ = await server.recv(5)
    assert msg.get_srcSystem() == 250 and msg.custom_mode == 9
    conn.close()
    await _until(lambda: server.link.clients == 1)
    a.close()
    server.close()


@run_async(30)
async def test_tcp_stream_resynchronises_on_garbage_and_a_frame_cut_in_half():
    server = await open_endpoint("tcpin://127.0.0.1:0", name="server")
    port = server.local_address[1]
    with socket.create_connection(("127.0.0.1", port)) as raw:
        f0, f1, f2 = _frame(10), _frame(11), _frame(12)
        raw.sendall(b"\x00\x11garbage" + f0 + f1[: len(f1) // 2])
        raw.sendall(f2[:5])
        await asyncio.sleep(0.05)  # the rest of f2 arrives in a later segment
        raw.sendall(f2[5:] + _frame(13))
        assert await _recv_modes(server, 3) == [10, 12, 13]
        assert server.faults["garbage"] >= 1
        assert server.faults["bad crc"] + server.faults["bad frame"] >= 1
        raw.sendall(_frame(14)[:9])  # then the peer dies mid-frame
    await _until(lambda: server.link.clients == 0)
    assert server.faults["truncated frame"] == 1 and server.link.truncated_bytes == 9
    server.close()


def _raw_pty() -> tuple[int, str]:
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    os.close(slave)
    return master, path


async def _read_master(master: int, n_heartbeats: int, timeout_s: float = 5.0) -> list[int]:
    parser = mavlink2.MAVLink(None)
    got: list[int] = []
    loop = asyncio.get_running_loop()
    async with asyncio.timeout(timeout_s):
        while len(got) < n_heartbeats:
            data = await loop.run_in_executor(None, os.read, master, 4096)
            got += [m.custom_mode for m in parser.parse_buffer(data) or [] if m.get_type() == "HEARTBEAT"]
    return got


@run_async(30)
async def test_serial_url_over_a_real_pty_and_the_device_coming_back(tmp_path):
    """A USB serial adapter is seen through a stable name (/dev/serial/by-id/…): pulled out, the
    name dangles; plugged in again, it points at a new device. The endpoint reopens it."""
    m1, dev1 = _raw_pty()
    link = tmp_path / "usb-FTDI-if00"
    link.symlink_to(dev1)
    ep = await open_endpoint(f"serial://{link}:921600", name="fc", reconnect_s=0.05)
    assert isinstance(ep, StreamEndpoint) and ep.link.connected
    ep.send(_heartbeat(1), 255, 190)
    assert await _read_master(m1, 1) == [1]
    os.write(m1, b"\xff\x00noise" + _frame(2) + _frame(3)[:6] + _frame(4))
    assert await _recv_modes(ep, 2) == [2, 4]

    os.close(m1)  # unplugged: the device end goes away
    await _until(lambda: not ep.link.connected)
    m2, dev2 = _raw_pty()
    link.unlink()
    link.symlink_to(dev2)  # plugged in again, enumerated as another device
    await ep.wait_connected(5)
    os.write(m2, _frame(5))
    assert await _recv_modes(ep, 1) == [5]
    ep.send(_heartbeat(6), 255, 190)
    assert 6 in await _read_master(m2, 1)
    assert ep.link.connects == 2 and ep.link.disconnects == 1
    ep.close()
    os.close(m2)


@run_async(30)
async def test_a_missing_serial_device_is_a_clear_error():
    from swarm_ctl.errors import LinkError

    try:
        await open_endpoint("serial:///dev/ttyNOSUCH0:57600")
    except LinkError as exc:
        assert "/dev/ttyNOSUCH0" in str(exc) and "no such device" in str(exc)
    else:
        raise AssertionError("opened a device that does not exist")


@run_async(30)
async def test_pty_device_end_serves_pymavlink_over_serial_and_survives_a_client_restart(tmp_path):
    """The emulator's way to look like a flight controller on a UART: it holds the pty's master side
    and names the device; pymavlink opens it as a serial port (pyserial), goes away, comes back."""
    fc = await StreamEndpoint.open_pty(baud=921600, link_path=str(tmp_path / "fc0"), name="fc")
    assert os.path.realpath(tmp_path / "fc0") == fc.device
    for attempt in range(2):  # the second time is the companion computer after a reboot
        conn = await asyncio.to_thread(mavutil.mavlink_connection, str(tmp_path / "fc0"),
                                       baud=921600, source_system=255)
        await asyncio.to_thread(conn.mav.heartbeat_send, 18, 8, 0, 100 + attempt, 0)
        msg, _ = await fc.recv(5)
        assert msg.custom_mode == 100 + attempt
        fc.send(_heartbeat(200 + attempt), 1, 1)
        got = await asyncio.to_thread(conn.recv_match, type="HEARTBEAT", blocking=True, timeout=5)
        assert got is not None and got.custom_mode == 200 + attempt
        conn.close()
    fc.close()
    assert not (tmp_path / "fc0").exists()


@run_async(30)
async def test_a_slow_reader_backs_up_into_drops_not_growing_latency():
    fc = await StreamEndpoint.open_pty(name="fc")  # nobody reads the device
    fc.max_buffer_bytes = 4096
    for i in range(2000):
        fc.send(_heartbeat(i), 1, 1)
    assert fc.stats.dropped_backpressure > 0
    assert fc.write_buffer_bytes() <= 4096
    fc.close()

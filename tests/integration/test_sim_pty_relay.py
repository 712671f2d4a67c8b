"""Two ptys back to back: a serial cable between two programs that each open a device path."""

from __future__ import annotations

import asyncio

from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.pty_relay import PtyRelay
from swarm_ctl.wire.connect import open_endpoint
from tests.support import run_async


@run_async(30)
async def test_two_serial_endpoints_talk_through_the_relay_and_a_paced_line_keeps_its_rate():
    relay = await PtyRelay.start(rate_bytes_s=5760.0)  # a 57600-baud line
    a = await open_endpoint(f"serial://{relay.device_a}:57600", name="fc")
    b = await open_endpoint(f"serial://{relay.device_b}:57600", name="companion")
    b.send(mavlink2.MAVLink_heartbeat_message(18, 8, 0, 5, 0, 3), 1, 191)
    msg, _ = await a.recv(5)
    assert msg.custom_mode == 5 and msg.get_srcComponent() == 191
    # 2 s of 2 kB chunks offered, far more than the line carries: what arrives keeps the rate
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    got = 0
    payload = mavlink2.MAVLink_statustext_message(6, b"x" * 50)
    while loop.time() - t0 < 2.0:
        for _ in range(20):
            a.send(payload, 1, 1)
        await asyncio.sleep(0.05)
        while True:
            try:
                await b.recv(0.001)
                got += 1
            except Exception:  # noqa: BLE001 - nothing queued right now
                break
    rate = relay.bytes_a_to_b / (loop.time() - t0)
    assert rate < 5760 * 1.3  # the line's rate, not the sender's
    assert got > 0
    for x in (a, b, relay):
        x.close()

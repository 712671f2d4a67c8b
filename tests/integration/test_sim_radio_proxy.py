"""The radio relay between two real UDP MAVLink endpoints: loss and delay measured on the wire."""

from __future__ import annotations

import asyncio

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.radio import RadioProfile
from sim_bridge.radio_proxy import RadioProxy
from swarm_ctl.wire.udp import MavlinkEndpoint
from tests.support import run_async


@run_async(30)
async def test_proxy_loses_and_delays_each_direction_as_configured():
    loop = asyncio.get_running_loop()
    arrivals: dict[int, float] = {}
    def on_message(msg, _addr):
        arrivals.setdefault(msg.custom_mode, loop.time())

    server = await MavlinkEndpoint.open(("127.0.0.1", 0), name="server", on_message=on_message)
    proxy = await RadioProxy.start(("127.0.0.1", 0), server.local_address,
                                   up=RadioProfile(loss=0.3, delay_s=0.05, jitter_s=0.02),
                                   down=RadioProfile(), rng=np.random.default_rng(7))
    client = await MavlinkEndpoint.open(("127.0.0.1", 0), remote=proxy.listen_address, name="client")
    sent: dict[int, float] = {}
    for i in range(400):
        sent[i] = loop.time()
        client.send(mavlink2.MAVLink_heartbeat_message(6, 8, 0, i, 0, 3), 255, 190)
        await asyncio.sleep(0.002)
    await asyncio.sleep(0.2)
    got = len(arrivals) / len(sent)
    assert 0.6 < got < 0.8  # 30 % lost, ± sampling
    assert proxy.up.stats.lost == len(sent) - len(arrivals)
    lat = np.array([arrivals[i] - sent[i] for i in arrivals])
    assert lat.min() >= 0.03 - 0.002 and np.median(lat) < 0.08
    # the way down is perfect: the server's reply to the client arrives
    server.send(mavlink2.MAVLink_heartbeat_message(1, 12, 0, 999, 4, 3), 1, 1)
    msg, _ = await client.recv(2.0)
    assert msg.custom_mode == 999
    for x in (client, server, proxy):
        x.close()

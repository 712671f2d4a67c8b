"""Swarm bus endpoint (swarm_ctl.bus): a real loopback multicast / broadcast exchange."""

import asyncio

import numpy as np
import pytest

from swarm_ctl.agent.clock import MonotonicClock
from swarm_ctl.bus import OwnState, SwarmBus
from swarm_ctl.config import SwarmBusConfig
from swarm_ctl.geometry.frames import Home
from tests.ports import free_udp_ports

HOME = Home(42.30, -83.23, 180.0)


@pytest.mark.parametrize("mode", ["multicast", "broadcast"])
def test_bus_exchange_on_loopback_ignores_own_messages(mode):
    async def main():
        cfg = SwarmBusConfig(mode=mode, port=free_udp_ports(1)[0], group="239.255.145.77")
        clock = MonotonicClock()
        a = await SwarmBus(cfg, 1, 2.0, clock).open()
        b = await SwarmBus(cfg, 2, 2.0, clock).open()
        a.home = b.home = HOME
        try:
            async with asyncio.timeout(3.0):
                while b.table.get(1) is None or a.table.get(2) is None:
                    a.publish(OwnState(np.array([1.0, 2.0, -30.0]), np.zeros(3)), 0)
                    b.publish(OwnState(np.array([5.0, 2.0, -30.0]), np.zeros(3)), 0)
                    await asyncio.sleep(0.02)
            assert a.table.get(1) is None and a.stats.own_echo > 0 and a.duplicate_sysid == 0
            assert b.table.get(1).pos_ned_m == pytest.approx([1.0, 2.0, -30.0], abs=0.05)
        finally:
            a.close()
            b.close()

    asyncio.run(main())


def test_bus_detects_duplicate_system_id():
    async def main():
        cfg = SwarmBusConfig(port=free_udp_ports(1)[0], group="239.255.145.78")
        clock = MonotonicClock()
        a = await SwarmBus(cfg, 4, 2.0, clock).open()
        b = await SwarmBus(cfg, 4, 2.0, clock).open()
        a.home = b.home = HOME
        try:
            async with asyncio.timeout(3.0):
                while a.duplicate_sysid == 0:
                    b.publish(OwnState(np.zeros(3), np.zeros(3)), 0)
                    await asyncio.sleep(0.02)
        finally:
            a.close()
            b.close()

    asyncio.run(main())


def test_agents_opening_one_hub_at_once_share_one_socket():
    """The agents of a process open their endpoints concurrently: one socket, each datagram in once
    (a second socket on the group handed every frame in twice, the copy rejected as a replay)."""
    from swarm_ctl.bus import BusHub
    from swarm_ctl.wire.signing import generate_key

    async def main():
        cfg = SwarmBusConfig(port=free_udp_ports(1)[0], group="239.255.145.79")
        clock = MonotonicClock()
        hub = BusHub(cfg, key=generate_key())
        buses = [SwarmBus(cfg, i, 2.0, clock, hub=hub) for i in (1, 2, 3)]
        await asyncio.gather(*(b.open() for b in buses))
        buses[0].home = HOME
        try:
            buses[0].publish(OwnState(np.zeros(3), np.zeros(3)), 0, status_period_s=float("inf"))  # 1 frame
            async with asyncio.timeout(3.0):
                while hub.accepted == 0:
                    await asyncio.sleep(0.01)
            await asyncio.sleep(0.2)  # a second socket's copy would arrive meanwhile
            assert hub.accepted == 1 and sum(hub.rejected.values()) == 0
        finally:
            for b in buses:
                b.close()
            hub.close()

    asyncio.run(main())

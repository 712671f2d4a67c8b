"""Swarm bus: pure neighbour table and encoding round trips; a real loopback multicast exchange."""

import asyncio

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.agent.clock import MonotonicClock
from swarm_ctl.agent.peers import (
    Home,
    OwnState,
    PeerTable,
    SwarmBus,
    conservative_diagonal,
    decode_into,
    encode_own_state,
    encode_status,
)
from swarm_ctl.config import SwarmBusConfig
from tests.ports import free_udp_ports

HOME = Home(42.30, -83.23, 180.0)


def _roundtrip(msgs, table, home=HOME, t=0.0, sysid=2):
    codec = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=191)
    parser = mavlink2.MAVLink(None)
    for m in msgs:
        for back in parser.parse_buffer(m.pack(codec)) or []:
            decode_into(table, back, home, t)


def test_table_staleness_range_and_own_id():
    t = PeerTable(own_system_id=1, stale_after_s=2.0)
    t.update_position(1, 0.0, [0, 0, 0], [0, 0, 0])  # own id ignored
    t.update_position(2, 0.0, [100, 0, -50], [0, 0, 0])
    t.update_position(3, 1.5, [2000, 0, -50], [0, 0, 0])
    assert len(t) == 2
    assert [p.system_id for p in t.neighbours([0, 0, -50], range_m=1000.0)] == [2]
    assert [p.system_id for p in t.neighbours([0, 0, -50], 1000.0, now_s=2.5)] == []  # 2 is stale
    assert t.prune(2.5) == [2]
    assert t.prune(2.6) == []  # dropped once
    assert [p.system_id for p in t.all()] == [3]


def test_encoding_roundtrip_between_different_homes():
    home2 = Home(42.30, -83.229, 180.0)  # ~82 m east of HOME
    own = OwnState(np.array([10.0, 20.0, -50.0]), np.array([1.0, -2.0, 0.5]), yaw_rad=0.3,
                   target_pos_ned_m=np.array([100.0, 0.0, 0.0]), target_vel_ned_m_s=np.array([2.0, 1.0, 0.0]),
                   target_cov=np.diag([4.0, 9.0, 1.0, 0.25, 0.25, 0.01]), sees_target=True, status=3)
    table = PeerTable(own_system_id=1, stale_after_s=5.0)
    _roundtrip(encode_own_state(own, HOME, 1234) + [encode_status(own)], table, home=home2, t=1.0)
    p = table.get(2)
    east_offset = float(np.asarray(__import__("swarm_ctl.geometry.frames", fromlist=["x"]).geodetic_to_ned(
        HOME.lat_deg, HOME.lon_deg, HOME.alt_m, home2.lat_deg, home2.lon_deg, home2.alt_m))[1])
    assert p.pos_ned_m == pytest.approx([10.0, 20.0 + east_offset, -50.0], abs=0.05)
    assert p.vel_ned_m_s == pytest.approx([1.0, -2.0, 0.5], abs=0.01)
    assert p.target.pos_ned_m == pytest.approx([100.0, east_offset, 0.0], abs=0.05)
    assert p.target.vel_ned_m_s == pytest.approx([2.0, 1.0, 0.0])
    assert np.diag(p.target.cov) == pytest.approx([4.0, 9.0, 1.0, 0.25, 0.25, 0.01], rel=1e-5)
    assert p.target.sees_target and p.status == 3


def test_conservative_diagonal_dominates_full_covariance():
    rng = np.random.default_rng(0)
    for _ in range(50):
        A = rng.normal(size=(6, 6))
        P = A @ A.T + 0.1 * np.eye(6)
        d = conservative_diagonal(P)
        assert np.linalg.eigvalsh(np.diag(d) - P).min() > -1e-9
    assert np.all(conservative_diagonal(np.full((6, 6), np.nan)) == 1e4)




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


def test_origin_from_home_position_matches_pymap3d():
    """HOME_POSITION (geodetic home + its local x, y, z) -> the local origin's geodetic point."""
    import pymap3d

    from swarm_ctl.agent.peers import origin_from_home

    home, p_home = Home(47.397742, 8.545594, 488.0), np.array([120.0, -80.0, 3.0])
    o = origin_from_home(home, p_home)
    lat, lon, alt = pymap3d.ned2geodetic(*(-p_home), home.lat_deg, home.lon_deg, home.alt_m)
    assert (o.lat_deg, o.lon_deg) == pytest.approx((lat, lon), abs=1e-7)
    assert o.alt_m == pytest.approx(alt, abs=0.01)
    # the home, expressed about that origin, is where HOME_POSITION says it is
    back = np.asarray(pymap3d.geodetic2ned(home.lat_deg, home.lon_deg, home.alt_m,
                                           o.lat_deg, o.lon_deg, o.alt_m))
    assert back == pytest.approx(p_home, abs=0.02)


def test_two_vehicles_with_different_ekf_origins_agree_on_positions_and_the_target():
    """Vehicles A and B with their own EKF origins (~300 m apart, 12 m of altitude): one physical point
    (B's position, the target) decoded by A lands where A's own frame has it (pymap3d reference)."""
    import pymap3d

    o_a, o_b = Home(47.3977, 8.5456, 488.0), Home(47.3990, 8.5490, 500.0)
    world_target = (47.3985, 8.5470, 488.0)  # on the ground, 488 m AMSL
    b_pos = np.asarray(pymap3d.geodetic2ned(47.3987, 8.5475, 538.0, o_b.lat_deg, o_b.lon_deg, o_b.alt_m))
    b_tgt = np.asarray(pymap3d.geodetic2ned(*world_target, o_b.lat_deg, o_b.lon_deg, o_b.alt_m))
    own_b = OwnState(b_pos, np.array([1.0, 0.0, 0.0]), 0.0, b_tgt, np.zeros(3), np.eye(6), True, 3)
    table_a = PeerTable(own_system_id=1, stale_after_s=5.0)
    _roundtrip(encode_own_state(own_b, o_b, 100), table_a, home=o_a, t=1.0)
    p = table_a.get(2)
    want_pos = pymap3d.geodetic2ned(47.3987, 8.5475, 538.0, o_a.lat_deg, o_a.lon_deg, o_a.alt_m)
    want_tgt = pymap3d.geodetic2ned(*world_target, o_a.lat_deg, o_a.lon_deg, o_a.alt_m)
    assert p.pos_ned_m == pytest.approx(want_pos, abs=0.1)
    assert p.target.pos_ned_m == pytest.approx(want_tgt, abs=0.1)
    # a shared-local-frame assumption would be off by the origins' offset (hundreds of metres)
    assert np.linalg.norm(b_pos - np.asarray(want_pos)) > 100.0


def test_geofence_is_about_home_not_the_local_origin():
    """PX4's local origin (EKF origin) need not be home: the fence cylinder is centred on home."""
    from swarm_ctl.agent.control_step import ControlStep, StepInputs
    from swarm_ctl.agent.safety import Mode
    from swarm_ctl.config import MissionConfig

    cfg = MissionConfig.model_validate({"vehicles": [{"url": "udpin://127.0.0.1:1", "system_id": 1}],
                                        "geofence": {"radius_m": 500.0}})
    home = np.array([800.0, 0.0, 0.0])  # home 800 m north of the origin
    x = StepInputs(0.0, np.array([0.0, 0.0, -50.0]), np.zeros(3), 0.0, -0.5, None, None, None,
                   np.zeros((0, 3)), np.zeros((0, 3)))
    v = ControlStep(cfg, cfg.core(), 0.1, home_ned_m=home).compute(Mode.TARGET_LOST_HOLD, x).vel_ned_m_s
    assert v[0] > 0.4  # 800 m from home, outside the 500 m fence: back towards home (north)
    v0 = ControlStep(cfg, cfg.core(), 0.1).compute(Mode.TARGET_LOST_HOLD, x).vel_ned_m_s
    assert abs(v0[0]) < 1e-6  # the same position with home at the origin: inside, nothing to do


def test_detection_ray_roundtrip_between_different_homes():
    """CAMERA_TRACKING_GEO_STATUS after GLOBAL_POSITION_INT: the receiver gets the sender's ray in its own
    frame — origin the sender's position, direction kept within 1e-4 rad — and refuses a ray whose
    ``dist`` does not match (a split datagram) or from a sender whose position it does not know."""
    other = Home(42.3005, -83.2290, 181.0)
    pos = np.array([30.0, -40.0, -50.0])
    ray = np.array([70.0, 20.0, 50.0])
    table = PeerTable(own_system_id=1, stale_after_s=2.0)
    _roundtrip(encode_own_state(OwnState(pos, np.zeros(3), ray_ned_m=ray), HOME, 0), table, home=other, t=5.0)
    p = table.get(2)
    assert p is not None and p.ray is not None and p.ray.t_s == 5.0
    assert np.allclose(p.ray.origin_ned_m, p.pos_ned_m)
    d = p.ray.point_ned_m - p.ray.origin_ned_m
    cos = float(d @ ray) / (np.linalg.norm(d) * np.linalg.norm(ray))
    assert np.arccos(min(cos, 1.0)) < 1e-4
    assert [sid for sid, _ in table.rays(-1.0, 5.1, 0.3)] == [2]
    assert table.rays(5.0, 5.1, 0.3) == [] and table.rays(-1.0, 5.5, 0.3) == []  # used / too old
    # the ray's geo point without the position it is relative to: refused
    lone = PeerTable(own_system_id=1, stale_after_s=2.0)
    msgs = encode_own_state(OwnState(pos, np.zeros(3), ray_ned_m=ray), HOME, 0)
    assert [m.get_type() for m in msgs] == ["GLOBAL_POSITION_INT", "CAMERA_TRACKING_GEO_STATUS"]
    _roundtrip(msgs[1:], lone)
    assert lone.get(2) is None
    # a position that does not fit the ray's distance (another datagram's): refused
    table2 = PeerTable(own_system_id=1, stale_after_s=2.0)
    table2.update_position(2, 0.0, pos + [20.0, 0.0, 0.0], np.zeros(3))
    _roundtrip(msgs[1:], table2)
    assert table2.get(2).ray is None

"""The swarm bus's bytes/s per agent from its rates per message kind (swarm_ctl.bus.budget)."""

import pytest

from swarm_ctl.bus.budget import UDP_IPV4_OVERHEAD_B, bus_bytes_per_agent_s
from swarm_ctl.config import MissionConfig, validate
from swarm_ctl.errors import ConfigError
from swarm_ctl.wire.sizes import frame_bytes


def test_default_rates_add_up_per_kind():
    b = bus_bytes_per_agent_s(10.0, None, None, 10.0)
    assert b["position"] == 10 * frame_bytes("GLOBAL_POSITION_INT")
    assert b["target"] == 10 * frame_bytes("FOLLOW_TARGET")
    assert b["ray"] == 10 * frame_bytes("CAMERA_TRACKING_GEO_STATUS")
    assert b["udp"] == 10 * UDP_IPV4_OVERHEAD_B  # the rays ride on the positions' datagrams
    assert b["total"] == pytest.approx(sum(v for k, v in b.items() if k != "total"))


def test_per_kind_rates_cut_the_bus_and_signing_costs_13_bytes_a_frame():
    full = bus_bytes_per_agent_s(10.0, None, None, 20.0, signed=True)
    lean = bus_bytes_per_agent_s(5.0, 1.0, 2.0, 20.0, signed=True)
    assert lean["total"] < 0.3 * full["total"]
    assert full["ray"] == 20 * frame_bytes("CAMERA_TRACKING_GEO_STATUS", signed=True)
    assert full["udp"] == 20 * UDP_IPV4_OVERHEAD_B  # a ray due between positions is its own datagram
    unsigned = bus_bytes_per_agent_s(5.0, 1.0, 2.0, 20.0)
    assert lean["position"] - unsigned["position"] == 5 * 13


def test_the_rates_are_validated_by_name():
    ok = validate(MissionConfig, {"vehicles": [{"url": "udpin://0.0.0.0:14540", "system_id": 1}],
                                  "bus": {"target_rate_hz": 1, "ray_rate_hz": 2}})
    assert ok.bus.target_rate_hz == 1 and ok.bus.ray_rate_hz == 2
    with pytest.raises(ConfigError, match=r"bus\.ray_rate_hz"):
        validate(MissionConfig, {"vehicles": [{"url": "udpin://0.0.0.0:14540", "system_id": 1}],
                                 "bus": {"ray_rate_hz": 0}})

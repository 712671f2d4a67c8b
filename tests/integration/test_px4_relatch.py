"""Real PX4 SITL: which peer a UDP link answers, and the offboard-loss parameters the agent checks.

PX4's UDP mavlink link latches the first sender's address for the instance's lifetime (docs/PX4.md).
Measured here on one fresh instance: a link from a fixed local port (``udpout://…?bind=P``) is
answered; once it is gone, a new client from an ephemeral port is **not** (the restart of issue 21);
a client from the same local port P again **is** at once — the same address, so a restarted agent
that binds P is the peer PX4 already answers. The parameters the agent reads at start
(PARAM_REQUEST_READ) give PX4's defaults, which the agent judges safe. Skipped without PX4 SITL.
"""

from __future__ import annotations

import asyncio
import time

import pytest

from sim_bridge.px4_sitl import Px4Sitl, px4_sitl_missing_reason
from swarm_ctl.agent.vehicle_failsafe import FAILSAFE_PARAMS, offboard_loss_warnings
from swarm_ctl.errors import LinkTimeout
from swarm_ctl.link import VehicleLink
from tests.ports import free_udp_ports

_MISSING = px4_sitl_missing_reason()
pytestmark = [pytest.mark.skipif(_MISSING is not None, reason=f"real PX4 SITL not available: {_MISSING}"),
              pytest.mark.timeout(120)]


def test_px4_answers_the_same_local_port_again_and_never_a_new_one():
    bind = free_udp_ports(1)[0]
    seen: dict[str, object] = {}

    async def main(api_port: int, sysid: int) -> None:
        fixed = f"udpout://127.0.0.1:{api_port}?bind={bind}"
        async with VehicleLink(fixed, sysid) as first:
            await first.wait_ready(40.0)  # PX4's boot
            seen["params"] = await first.read_params(FAILSAFE_PARAMS)
        async with VehicleLink(f"udpout://127.0.0.1:{api_port}", sysid) as stranger:
            with pytest.raises(LinkTimeout, match="heartbeat"):
                await stranger.wait_ready(5.0)
            seen["stranger_out"] = stranger.endpoint.stats.messages_out
        t0 = time.monotonic()
        async with VehicleLink(fixed, sysid) as again:
            await again.wait_ready(5.0)
            seen["again_ready_s"] = time.monotonic() - t0
            assert again.endpoint.local_address[1] == bind

    with Px4Sitl() as sitl:
        p = sitl.start(1)[0]
        asyncio.run(asyncio.wait_for(main(p.api_local, p.system_id), 90))
    print(f"PX4 defaults {seen['params']}; the stranger sent {seen['stranger_out']} messages unanswered; "
          f"the same local port again was ready in {seen['again_ready_s']:.2f} s")
    assert seen["stranger_out"] > 3  # it did talk (heartbeats, HOME_POSITION requests)
    assert seen["params"] == {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0}
    assert offboard_loss_warnings(seen["params"], max_speed_xy_m_s=12.0) == []

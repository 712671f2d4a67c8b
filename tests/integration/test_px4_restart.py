"""An agent killed in flight and restarted rejoins — on real PX4 SITL (issue 21, part 3).

Two PX4 SIH instances (default failsafe parameters, the tests' fast climb profile), the camera
bridge, and one agent process per vehicle on ``udpout://127.0.0.1:14580+i?bind=P`` (a fixed local
port per vehicle link). Vehicle 2's agent gets SIGKILL at the mission altitude; for 10 s PX4's own
offboard-loss failsafe flies it (COM_OF_LOSS_T 1 s, COM_OBL_RC_ACT 0 = Position, no RC); then the
same command starts again. Before this change the restart was never answered (PX4 latches the
first sender of each UDP link and kept sending to the dead agent's ephemeral port). Judged from
PX4's GCS-link telemetry: while no agent ran the vehicle left OFFBOARD, stayed armed and near where it
was, never climbed; the restarted agent took it over without arming and within 30 s it is back in
OFFBOARD, the target centred, at the ring's range. Real time (marker ``realtime``, alone after the
parallel part of ``make test``); skipped, with the reason, without PX4 SITL.
"""

from __future__ import annotations

import time

import pytest

from sim_bridge.px4_sitl import px4_sitl_missing_reason
from tests.integration.px4_flight import OFFBOARD
from tests.integration.restart_flight import (
    RESTART_PLAN,
    RestartFlight,
    first_offboard_after,
    rejoin_problems,
    unattended,
)

_MISSING = px4_sitl_missing_reason()
pytestmark = [pytest.mark.skipif(_MISSING is not None, reason=f"real PX4 SITL not available: {_MISSING}"),
              pytest.mark.timeout(420), pytest.mark.realtime]
DOWN_S = 10.0
REJOIN_S = 30.0


def test_px4_agent_killed_in_flight_vehicle_failsafe_then_the_restart_rejoins(tmp_path):
    f = RestartFlight(RESTART_PLAN, tmp_path)
    try:
        f.start().form_up()
        t_kill = f.kill_agent(2)
        f._wait("vehicle 2 leaves OFFBOARD", lambda: f.state.poll().last[2].get("mode") != OFFBOARD, 5.0)
        time.sleep(max(0.0, DOWN_S - (f.recorder.now_s() - t_kill)))
        t_restart = f.restart_agent(2)
        alone = unattended(f, 2, t_kill, t_restart)
        rejoin_s = f.wait_rejoined(2, REJOIN_S)
        offboard_s = first_offboard_after(f, 2, t_restart)
        log = f.agent_log(2)
        print(f"PX4: while no agent ran {alone}; OFFBOARD {offboard_s:.1f} s and rejoined {rejoin_s:.1f} s "
              f"after the restart; {f.health()}")
        assert alone.problems() == [] and alone.left_offboard_after_s < 3.0, alone
        assert "already airborne" in log and ": armed (" not in log, log[-2000:]
        assert "offboard loss after COM_OF_LOSS_T = 1 s: COM_OBL_RC_ACT = 0" in log, log[-2000:]
        assert "UNSAFE VEHICLE FAILSAFE" not in log
        assert rejoin_problems(f, 1) == [], "vehicle 1 stopped tracking while 2 was away"
    finally:
        f.close()
        f.dump()

"""An agent killed in flight and restarted rejoins the formation — on the emulator (issue 21, part 3).

Two vehicles, each with its own agent process (as two companion computers), fly the restart plan on
``sim-bridge run`` (3× real time). Vehicle 2's agent gets SIGKILL at the mission altitude; for 20 s
of vehicle time no agent runs and the emulated PX4's offboard-loss failsafe flies it (default
COM_OBL_RC_ACT = Position, no RC: it descends); then the same command starts again. Judged from the
emulator's own GCS telemetry: while no agent ran the vehicle left OFFBOARD, stayed armed and within
:data:`NO_FLY_OFF_M` of where it was, never climbed; the restarted agent took the airborne vehicle
over without arming or taking off, and within 30 s of vehicle time it is back in OFFBOARD with the
target centred at the ring's range; vehicle 1 kept tracking meanwhile.
"""

from __future__ import annotations

import dataclasses

import pytest

from tests.integration.px4_flight import OFFBOARD
from tests.integration.restart_flight import (
    RESTART_PLAN,
    SETTLE_S,
    RestartFlight,
    first_offboard_after,
    rejoin_problems,
    unattended,
)

SPEED = 3.0
DOWN_S = 20.0      # vehicle seconds without an agent (the measurement)
REJOIN_S = 30.0    # vehicle seconds from the restart to rejoined


@pytest.mark.timeout(240)
def test_agent_killed_in_flight_vehicle_holds_or_descends_then_the_restart_rejoins(tmp_path):
    plan = dataclasses.replace(RESTART_PLAN, backend="emulator", speed=SPEED)
    f = RestartFlight(plan, tmp_path)
    try:
        f.start().form_up()
        t_kill = f.kill_agent(2)
        f._wait("vehicle 2 leaves OFFBOARD", lambda: f.state.poll().last[2].get("mode") != OFFBOARD, 5.0)
        f._wait("the agent's absence", lambda: f.recorder.now_s() >= t_kill + DOWN_S / SPEED, DOWN_S)
        t_restart = f.restart_agent(2)
        alone = unattended(f, 2, t_kill, t_restart, settle_s=SETTLE_S / SPEED)
        rejoin_wall_s = f.wait_rejoined(2, REJOIN_S / SPEED)
        offboard_s = first_offboard_after(f, 2, t_restart)
        log = f.agent_log(2)
        print(f"emulator: while no agent ran {alone}; OFFBOARD {offboard_s * SPEED:.1f} s and rejoined "
              f"{rejoin_wall_s * SPEED:.1f} s (vehicle time) after the restart")
        assert alone.problems() == [], alone
        assert "already airborne" in log and ": armed (" not in log, log[-2000:]
        assert "vehicle failsafe: offboard loss after COM_OF_LOSS_T = 1 s" in log, log[-2000:]
        assert rejoin_problems(f, 1) == [], "vehicle 1 stopped tracking while 2 was away"
    finally:
        f.close()
        f.dump()

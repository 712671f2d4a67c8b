"""The swarm deployed as in the field — three companion computers, the vehicles, and
the operator's laptop, each its own network namespace, the signed swarm bus on a virtual LAN between
them (topology: tests/integration/field_lab.py).

One flight per kind of vehicle link (each agent on its vehicle's serial pty, or on a UDP cable to it),
judged from the vehicles' own telemetry (the emulator's GCS link, recorded in the vehicles' namespace):
each companion boots its on-board service (``swarm-ctl agent run``), which waits; the operator, in its
own namespace, starts the mission over the signed bus (``swarm-ctl ground start``) → they form up around
the target → ``ground status`` → ``kill -9`` of one agent in flight: its vehicle leaves OFFBOARD and
holds or descends on its own failsafe, never flies off, the others go on → its companion reboots the
agent, which takes the airborne vehicle back at once and rejoins the formation → ``ground stop`` → all
landed and disarmed. Real time (the bus signatures and the restart are wall-clock), so it runs alone
(``realtime``).
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from swarm_ctl.geometry.frames import geodetic_to_ned
from swarm_ctl.report.judge import first_time_holding
from tests.integration.field_lab import (
    DeployPlan,
    FieldDeployment,
    formation,
    mode_series,
    operator_bus_view,
    operator_start_all,
    operator_status,
    operator_stop_all,
    positions,
)
from tests.integration.px4_flight import OFFBOARD
from tests.netns import netns_unavailable
from tests.support import wait_until

pytestmark = [pytest.mark.skipif(netns_unavailable() is not None, reason=str(netns_unavailable())),
              pytest.mark.timeout(420), pytest.mark.realtime]

VICTIM = 2                # the companion that crashes
OUTAGE_S = 5.0            # wall seconds its agent stays dead (the reboot), once its vehicle left OFFBOARD
REJOIN_LIMIT_S = 30.0     # vehicle seconds from the restart to back in formation (issue 21)
HOLD_S = 2.0              # "in formation" must hold this long (vehicle s)


def _formed_after(dep: FieldDeployment, cols: list[int], after_rec_s: float) -> float | None:
    """Recorder time at which the vehicles ``cols`` (system ids) are all in formation, held HOLD_S, at
    or after recorder time ``after_rec_s``; None while not yet."""
    f = formation(dep)
    ok = f.ok[:, [k - 1 for k in cols]].all(axis=1) & (f.t_s >= f.t_vehicle(after_rec_s))
    t = first_time_holding(f.t_s, ok, HOLD_S)
    return None if t is None else f.t0_rec_s + t / f.time_scale


def _wait_formed(dep: FieldDeployment, cols: list[int], after_rec_s: float, timeout_s: float, what: str):
    got = wait_until(lambda: _formed_after(dep, cols, after_rec_s) or dep.died(), timeout_s, 2.0)
    if not isinstance(got, float):
        f = formation(dep)
        raise AssertionError(f"timed out ({timeout_s:.0f} s) waiting for {what}; {dep.died()}; last "
                             f"centring {f.centring[-1]}, range error {f.range_err_m[-1]}\n{dep.tails()}")
    return got


def _all(pred):
    return lambda last: all(pred(last.get(k, {})) for k in (1, 2, 3))


@pytest.fixture(scope="module", params=["serial", "udp"])
def flight(request, tmp_path_factory):
    """The flight, once per kind of vehicle link (field_lab: a pty per vehicle, or a UDP cable)."""
    dep = FieldDeployment(tmp_path_factory.mktemp(f"field-{request.param}"),
                          DeployPlan(vehicle_link=request.param))
    ev: dict = {}
    try:
        dep.start()
        ev["start"] = dep.recorder_now_s()
        operator_start_all(dep)
        ev["offboard"] = dep.wait_truth("all three in OFFBOARD",
                                        _all(lambda s: s.get("mode") == OFFBOARD), 90)
        ev["formed"] = _wait_formed(dep, dep.sids, ev["start"], 90, "the formation")
        ev["status"] = operator_status(dep)
        ev["bus_view"] = operator_bus_view(dep)
        # a companion computer dies in flight
        ev["kill"] = dep.recorder_now_s()
        dep.companion_crash(VICTIM)
        ev["dropped"] = dep.wait_truth(f"vehicle {VICTIM} out of OFFBOARD",
                                       lambda last: last.get(VICTIM, {}).get("mode") != OFFBOARD, 20)
        time.sleep(OUTAGE_S)  # the reboot: the outage is the scenario's duration, not a wait for something
        ev["restart"] = dep.recorder_now_s()
        dep.companion_boot(VICTIM)
        ev["back_offboard"] = dep.wait_truth(f"vehicle {VICTIM} in OFFBOARD again",
                                             lambda last: last.get(VICTIM, {}).get("mode") == OFFBOARD, 60)
        ev["rejoined"] = _wait_formed(dep, [VICTIM], ev["restart"], 90, f"vehicle {VICTIM} back in formation")
        ev["status_after"] = operator_status(dep)
        ev["stop"] = dep.recorder_now_s()
        ev["stop_results"] = operator_stop_all(dep)
        ev["landed"] = dep.wait_truth("all landed and disarmed", _all(
            lambda s: s.get("armed") is False and abs(s.get("rel_alt_m", 99.0)) < 2.0), 120)
        ev["agent_rc"] = {k: p.wait(30) for k, p in dep.agents.items()}
        back = next(t for t, m, _ in mode_series(dep, VICTIM) if t > ev["restart"] and m == OFFBOARD)
        f = formation(dep)
        scale, t_r = f.time_scale, ev["restart"]
        print(f"field deployment ({request.param} vehicle links): form-up {f.t_vehicle(ev['formed']):.1f} s "
              f"(vehicle time from mission start), restart -> OFFBOARD {(back - t_r) * scale:.1f} s, "
              f"restart -> in formation {(ev['rejoined'] - t_r) * scale:.1f} s "
              f"(wall {ev['rejoined'] - t_r:.1f} s)")
        yield dep, ev
    finally:
        dep.close()


def test_the_operator_sees_three_agents_on_the_signed_bus(flight):
    dep, ev = flight
    for k, v in ev["status"].items():
        assert v.get("heard") and v.get("flight_mode") == "OFFBOARD", (k, v)
        assert v["armed"] and v["link"] == "ok", (k, v)
        assert v["neighbours"] == len(dep.sids) - 1 and v["phase"] == "tracking", (k, v)
        assert v["bus"]["signed"] and v["bus"]["key_id"] == dep.key_id and v["bus"]["rejected"] == 0, v["bus"]
    view = ev["bus_view"]  # heard in the operator's own namespace, checked with the mission key
    assert set(view["systems"]) == {"1", "2", "3"} and view["rejected_by_reason"] == {}, view
    assert view["senders"] == sorted(dep.cc[k].addr for k in dep.sids), view


def test_the_swarm_forms_up(flight):
    dep, ev = flight
    f = formation(dep)
    window = (f.t_s >= f.t_vehicle(ev["formed"])) & (f.t_s < f.t_vehicle(ev["kill"]))
    assert window.sum() > 0
    c95, r95 = np.percentile(f.centring[window], 95), np.percentile(f.range_err_m[window], 95)
    print(f"formed at {f.t_vehicle(ev['formed']):.1f} s; before the crash: centring p95 {c95:.3f}, "
          f"range error p95 {r95:.1f} m")
    assert np.percentile(f.centring[window], 95) < 0.05


def test_a_crashed_agents_vehicle_holds_or_descends_and_the_others_go_on(flight):
    dep, ev = flight
    modes = mode_series(dep, VICTIM)
    dead = [(t, m, armed) for t, m, armed in modes if ev["kill"] < t <= ev["restart"]]  # no agent running
    t_out = next(t for t, m, _ in dead if m != OFFBOARD)
    assert all(m != OFFBOARD for t, m, _ in dead if t >= t_out), "back in OFFBOARD with no agent"
    assert all(armed for _, _, armed in dead), "disarmed in the air"
    # PX4's COM_OF_LOSS_T (1 s) + the mode change, seen on a 1 Hz HEARTBEAT
    assert (t_out - ev["kill"]) * dep.plan.speed < 3.5, (t_out - ev["kill"]) * dep.plan.speed
    pos = positions(dep, VICTIM)
    at_kill = pos[np.searchsorted(pos[:, 0], ev["kill"])]
    out = pos[(pos[:, 0] >= ev["kill"]) & (pos[:, 0] <= ev["restart"])]
    ned = geodetic_to_ned(out[:, 1], out[:, 2], np.zeros(len(out)), at_kill[1], at_kill[2], 0.0)
    drift_m = float(np.max(np.hypot(ned[:, 0], ned[:, 1])))
    climb_m = float(out[:, 3].max() - at_kill[3])
    print(f"vehicle {VICTIM} with no agent: {(ev['restart'] - ev['kill']) * dep.plan.speed:.1f} s, moved "
          f"{drift_m:.1f} m horizontally, altitude {at_kill[3]:.1f} -> {out[-1, 3]:.1f} m, PX4 main modes "
          f"{sorted({m for _, m, _ in dead})}")
    assert drift_m < 10.0 and climb_m < 1.0 and out[-1, 3] > 1.0  # still airborne: the restart takes it back
    # the other two stayed in OFFBOARD and in formation while it was gone
    f = formation(dep)
    outage = (f.t_s >= f.t_vehicle(ev["kill"])) & (f.t_s <= f.t_vehicle(ev["back_offboard"]))
    for k in dep.sids:
        if k != VICTIM:
            assert all(m == OFFBOARD for t, m, _ in mode_series(dep, k) if ev["kill"] < t < ev["stop"]), k
            assert np.mean(f.ok[outage, k - 1]) > 0.9, (k, np.mean(f.ok[outage, k - 1]))


def test_the_restarted_agent_rejoins_within_30_s(flight):
    dep, ev = flight
    rejoin_s = (ev["rejoined"] - ev["restart"]) * dep.plan.speed
    assert rejoin_s <= REJOIN_LIMIT_S, rejoin_s
    log = (dep.work / f"cc{VICTIM}" / "agent.log").read_text(errors="replace")
    restarted = log[log.rindex(f"mission v{VICTIM}: 1 vehicle"):]  # the second start's log
    assert "already airborne" in restarted, f"the restarted agent armed / took off again:\n{restarted[:3000]}"
    st = ev["status_after"][VICTIM]
    assert st["flight_mode"] == "OFFBOARD" and st["neighbours"] == 2, st


def test_the_operator_stops_all_and_every_vehicle_lands_and_disarms(flight):
    dep, ev = flight
    res = ev["stop_results"]  # `ground stop` from the operator's namespace: every agent acknowledged
    assert res["returncode"] == 0 and res["ok"], res
    assert {int(k): v["result"] for k, v in res["vehicles"].items()} == {k: "ACCEPTED" for k in dep.sids}, res
    assert ev["agent_rc"] == {k: 0 for k in dep.sids}  # each on-board service ends once its vehicle landed
    for k in dep.sids:
        after = [(m, armed) for t, m, armed in mode_series(dep, k) if t > ev["stop"]]
        assert after and not after[-1][1], f"vehicle {k} still armed"
        assert abs(positions(dep, k)[-1, 3]) < 2.0, f"vehicle {k} not on the ground"
    assert not math.isnan(ev["landed"])

"""The emulator, as ``sim-bridge run`` starts it, behaves like real PX4 SITL: the differential probe
(:mod:`sim_bridge.conformance`) run against it agrees with the committed PX4 reference
(``sim_bridge/conformance/data/px4_reference.json``, recorded by ``tools/px4_reference.py``) on ≥ 95 %
of the items.

With PX4 SITL on the machine, a bounded re-check runs two probe groups on real PX4 now and asserts
the reference still describes it (a PX4 upgrade or a probe change must re-record the reference).
"""

from __future__ import annotations

import asyncio

import pytest

from sim_bridge.conformance.groups import observe_emulator, observe_px4
from sim_bridge.conformance.reference import compare, load_reference, report
from sim_bridge.px4_sitl import px4_sitl_missing_reason

REFERENCE = load_reference()
UNSTABLE = set(REFERENCE["unstable"])
#: agreement the emulator must reach (issue 9: ≥ 95 %)
MIN_AGREEMENT = 0.95


@pytest.mark.timeout(150)
def test_emulator_agrees_with_the_px4_reference():
    observed = asyncio.run(asyncio.wait_for(observe_emulator(REFERENCE["groups"]), 120))
    rows = compare(REFERENCE["observations"], observed, UNSTABLE)
    ok = sum(r["agree"] for r in rows)
    print(report(rows))
    assert len(rows) >= 300, "the probe lost items: re-record the reference"
    assert ok / len(rows) >= MIN_AGREEMENT, report(rows)
    # the headline behaviours of issue 9 must agree whatever the percentage
    must = [
        "flight.offboard_one_setpoint.ack",
        "flight.offboard_one_setpoint.entered_s",
        "mission.download0.mission.reply",
        "mission.download0.fence.reply",
        "mission.download0.rally.reply",
        "flight.land.mode_after_disarm",
        "commands.takeoff_disarmed.ack",
        "commands.routing.target_sys0.ack",
    ]
    bad = [r for r in rows if r["item"] in must and not r["agree"]]
    assert not bad, bad


@pytest.mark.skipif(px4_sitl_missing_reason() is not None, reason=str(px4_sitl_missing_reason()))
@pytest.mark.timeout(180)
def test_px4_reference_is_still_true():
    groups = ["identity", "commands"]  # the quick ones (≈ 60 s on two instances)
    observed = asyncio.run(asyncio.wait_for(observe_px4(groups), 150))
    ref = {k: v for k, v in REFERENCE["observations"].items() if k.split(".", 1)[0] in groups}
    rows = compare(ref, observed, UNSTABLE)
    ok = sum(r["agree"] for r in rows)
    assert ok / len(rows) >= 0.97, report(rows)

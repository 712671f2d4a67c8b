"""The recorded PX4 reference (package data in ``sim_bridge/conformance/data/``) and the comparison
of an observation against it (:func:`compare`, :func:`report`)."""

from __future__ import annotations

import json
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.conformance.session import Obs

M = mavlink2

#: the package data directory of the recorded PX4 behaviour
DATA_DIR = Path(__file__).resolve().parent / "data"
REFERENCE_PATH = DATA_DIR / "px4_reference.json"


def compare(reference: Obs, observed: Obs, unstable: set[str] | frozenset[str] = frozenset()) -> list[dict]:
    """Item-by-item rows {item, px4, emulator, agree} over the union of items (minus ``unstable``).

    A stream item missing on one side counts as rate '0' there; any other missing item as 'absent'.
    """
    rows = []
    for item in sorted(set(reference) | set(observed)):
        if item in unstable:
            continue
        default = "0" if ".stream." in f".{item}" else "absent"
        a, b = reference.get(item, default), observed.get(item, default)
        rows.append({"item": item, "px4": a, "emulator": b, "agree": a == b})
    return rows


def report(rows: list[dict]) -> str:
    n = len(rows)
    ok = sum(r["agree"] for r in rows)
    lines = [f"agreement: {ok} / {n} items ({100 * ok / max(n, 1):.1f} %)", ""]
    for r in rows:
        if not r["agree"]:
            lines.append(f"DIFF {r['item']}: px4={json.dumps(r['px4'])} emulator={json.dumps(r['emulator'])}")
    return "\n".join(lines)


def load_reference(path: Path = REFERENCE_PATH) -> dict:
    return json.loads(Path(path).read_text())


STEP_DATA_PATH = REFERENCE_PATH.parent / "px4_step_responses.json"
#: the same flight with the cruise steps (:data:`sim_bridge.conformance.steps.CRUISE_STEPS`)
CRUISE_STEP_DATA_PATH = REFERENCE_PATH.parent / "px4_cruise_steps.json"
#: the ramp flight (:data:`sim_bridge.conformance.steps.RAMP_STEPS`)
RAMP_STEP_DATA_PATH = REFERENCE_PATH.parent / "px4_ramp_steps.json"
#: the cruise flight with the drag fed forward as acceleration (a_ff = 1.0 /s · v_sp, horizontal)
CRUISE_FF_STEP_DATA_PATH = REFERENCE_PATH.parent / "px4_cruise_ff_steps.json"
#: east 12 m/s held 15 s (:data:`sim_bridge.conformance.steps.TOP_SPEED_STEPS`): the level top speed
TOP_SPEED_STEP_DATA_PATH = REFERENCE_PATH.parent / "px4_top_speed_steps.json"
#: PX4's yaw response hovering in OFFBOARD (``tools/px4_yaw_response.py``: yaw-rate steps and sines, the yaw
#: angle with and without the rate as feed-forward; ATTITUDE yaw and yawspeed)
YAW_RESPONSE_DATA_PATH = REFERENCE_PATH.parent / "px4_yaw_response.json"

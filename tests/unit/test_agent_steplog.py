"""Step log lines are strict JSON (NaN -> null) and read back."""

import json

import numpy as np

from swarm_ctl.agent.steplog import StepLogger, read_steps


def test_steplog_strict_json(tmp_path):
    log = StepLogger(tmp_path / "v.jsonl")
    log.write({"t_s": 1.0, "e_a": float("nan"), "pos_ned_m": np.array([1.0, np.inf, 3.0]), "n": np.int64(3),
               "ok": np.bool_(True), "uv_px": None})
    log.close()
    line = (tmp_path / "v.jsonl").read_text().strip()
    json.loads(line, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))  # no NaN/Infinity
    row = read_steps(tmp_path / "v.jsonl")[0]
    assert row == {"t_s": 1.0, "e_a": None, "pos_ned_m": [1.0, None, 3.0], "n": 3, "ok": True, "uv_px": None}

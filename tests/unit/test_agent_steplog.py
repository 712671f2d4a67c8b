"""Step log lines are strict JSON (NaN -> null) and read back."""

import json
import math

import numpy as np

from swarm_ctl.agent.peers import Home, LocalGeodetic
from swarm_ctl.agent.steplog import StepLogger, read_steps
from swarm_ctl.geometry.frames import geodetic_to_ned, ned_to_geodetic


def test_steplog_strict_json(tmp_path):
    log = StepLogger(tmp_path / "v.jsonl")
    log.write({"t_s": 1.0, "e_a": float("nan"), "pos_ned_m": np.array([1.0, np.inf, 3.0]), "n": np.int64(3),
               "ok": np.bool_(True), "uv_px": None})
    log.close()
    line = (tmp_path / "v.jsonl").read_text().strip()
    json.loads(line, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))  # no NaN/Infinity
    row = read_steps(tmp_path / "v.jsonl")[0]
    assert row == {"t_s": 1.0, "e_a": None, "pos_ned_m": [1.0, None, 3.0], "n": 3, "ok": True, "uv_px": None}


def test_local_geodetic_matches_pymap3d_within_bound():
    home = Home(47.397742, 8.545594, 488.0)
    geo = LocalGeodetic.about(home)
    for ned in ([100.0, 0.0, -50.0], [0.0, 500.0, -20.0], [-1000.0, 1000.0, -100.0]):
        lat, lon, alt = geo.to_geodetic(ned)
        exact = geodetic_to_ned(lat, lon, alt, home.lat_deg, home.lon_deg, home.alt_m)
        d = math.hypot(ned[0], ned[1])
        bound = d * d / 6.37e6 + 0.02  # second order in the distance from home
        assert np.linalg.norm(exact - np.array(ned)) < bound
        lat2, lon2, alt2 = ned_to_geodetic(np.array(ned), home.lat_deg, home.lon_deg, home.alt_m)
        assert np.linalg.norm(geo.to_ned(float(lat2), float(lon2), float(alt2)) - np.array(ned)) < bound

"""``swarm-ctl demo`` with 6 UAVs: the formation keeps full 360° coverage of the moving target.

Split from test_demo.py so that each module stays under a minute (docs/TEAM_NOTES.md). Same
set-up: emulator + agents in one process on free loopback ports, real time, ground-truth metrics.
"""

from __future__ import annotations

import numpy as np
import pytest

from swarm_ctl.report.summary import compute_metrics
from tests.integration.test_demo import _record, _run


@pytest.mark.timeout(90)
def test_six_uavs_hold_full_coverage(tmp_path):
    """6 UAVs from the ring layout (60° apart, 150 m) track the paper target for 16 s (‖v_q‖ ≤ 16 m/s,
    inside the vehicles' 20 m/s): 6 × 80° cameras can cover 360°; we require ≥ 350° effective
    (97 % of the ideal: at most one 10° gap, i.e. one pair ≤ 90° apart in bearing) at the final
    step and as the median of the last 5 s, and no pair closer than the 15 m minimum separation."""
    summary, run_dir = _run(tmp_path, vehicles=6, duration_s=16.0)
    assert summary["n_vehicles"] == 6 and summary["coverage_ideal_deg"] == 360.0
    assert summary["coverage_effective_deg"] >= 350.0, summary["coverage_effective_deg"]
    m = compute_metrics(_record(run_dir, 6))
    last_5s = m.coverage_effective_deg[-50:]
    assert float(np.median(last_5s)) >= 350.0, last_5s
    assert summary["min_separation_m"] >= 15.0, summary["min_separation_m"]

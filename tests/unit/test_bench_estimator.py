"""tools/bench_estimator.py: the course suite's targets through the estimator alone."""

from __future__ import annotations

from swarm_ctl.config.mission import MISSION_SECTION_DEFAULTS
from tests.support import load_tool

EST = dict(MISSION_SECTION_DEFAULTS["estimator"])


def test_the_filter_is_told_the_scenarios_noise_and_a_filter_told_less_does_worse():
    """The bench tells the filter the scenario's 3 px as a mission is told it (the same run as with
    3 px given, not the estimator's default 2 px); a filter told 1 px (over-confident) gates good
    detections and follows worse."""
    bench = load_tool("bench_estimator")
    ca = {**EST, "motion_model": "ca"}
    told = bench.run_course("occlusions", ca, duration_s=45.0)
    assert told == bench.run_course("occlusions", {**ca, "pixel_noise_px": 3.0}, duration_s=45.0)
    assert told != bench.run_course("occlusions", {**ca, "pixel_noise_px": 2.0}, duration_s=45.0)
    wrong = bench.run_course("occlusions", {**ca, "pixel_noise_px": 1.0}, duration_s=45.0)
    assert told["reinits"] == 0 and wrong["reinits"] > 0
    assert wrong["vel_err_median_m_s"] > 2.0 * told["vel_err_median_m_s"]


def test_a_blind_of_every_camera_is_reported_and_cv_coasts_worse_than_ca_through_the_end_loop():
    """The occlusion course's first blind of every camera (3 s in the figure-eight's end loop): the
    constant-velocity filter's lagging velocity runs several metres further off than CA's; a course
    without such a blind reports none."""
    bench = load_tool("bench_estimator")
    ca = bench.run_course("occlusions", {**EST, "motion_model": "ca"}, duration_s=45.0)
    cv = bench.run_course("occlusions", {**EST, "motion_model": "cv"}, duration_s=45.0)
    assert 0.3 < ca["pos_err_blind_max_m"] < 5.0
    assert cv["pos_err_blind_max_m"] > ca["pos_err_blind_max_m"] + 3.0
    assert bench.run_course("figure_eight", EST, duration_s=20.0)["pos_err_blind_max_m"] == 0.0

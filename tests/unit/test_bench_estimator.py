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

    def run(est: dict) -> dict:  # the errors, not the update's cost (a timing)
        r = bench.run_course("occlusions", est, duration_s=45.0)
        assert r.pop("update_us_median") > 0
        return r

    told = run(ca)
    assert told == run({**ca, "pixel_noise_px": 3.0})
    assert told != run({**ca, "pixel_noise_px": 2.0})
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


def test_rays_that_arrive_late_are_applied_when_they_were_taken():
    """The neighbours' detections 0.3 s late: applied at the estimate's time they drag it behind the
    car; applied at their own time (the default window) the position error is a fraction of that."""
    bench = load_tool("bench_estimator")
    imm = {**EST, "motion_model": "imm"}
    at_taken = bench.run_course("double_back", imm, duration_s=40.0, late_s=0.3)
    at_estimate = bench.run_course("double_back", {**imm, "retrodiction_window_s": 0.0}, duration_s=40.0,
                                   late_s=0.3)
    assert at_taken["pos_err_median_m"] < 0.5 * at_estimate["pos_err_median_m"], (at_taken, at_estimate)
    assert at_taken["reinits"] == 0

"""Late detections (swarm_ctl.estimation.history and TargetUKF's re-filtering): a detection delivered
late is applied at the time it was taken — the same estimate as in-order delivery, to round-off —
and a stream that arrives late as a whole no longer drags the estimate behind a moving target."""

from __future__ import annotations

import numpy as np
import pytest

from swarm_ctl.config import EstimatorConfig
from swarm_ctl.estimation.history import Event, History, Snapshot
from swarm_ctl.estimation.observation import CameraObservation
from swarm_ctl.estimation.results import TargetEstimate
from swarm_ctl.estimation.target_ukf import TargetUKF
from tests.unit.test_ukf import CAM, camera_offsets, cv_target, observe, turning_target


def _snap(t: float) -> Snapshot:
    return Snapshot(t, np.full(6, t), np.eye(6))


def _event(t: float) -> Event:
    return Event(t, (), None, _snap(t))


# --- the record ----------------------------------------------------------------------------------
def test_history_keeps_its_window_and_rewinds_to_the_last_state_before_a_time():
    h = History(window_s=0.5)
    h.reset(_snap(0.0))
    for k in range(1, 11):  # events at 0.1 … 1.0 s
        h.record(_event(0.1 * k))
    assert [round(e.t_s, 1) for e in h.events] == [0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
    assert h.base.t_s == pytest.approx(0.4)  # the state before the oldest kept event
    state, later = h.rewind(0.75)
    assert state.t_s == pytest.approx(0.7)
    assert [round(e.t_s, 1) for e in later] == [0.8, 0.9, 1.0]
    assert [round(e.t_s, 1) for e in h.events] == [0.5, 0.6, 0.7]  # re-applying records them again
    state, later = h.rewind(0.7)  # an event at the same time is re-applied, not rolled back to
    assert state.t_s == pytest.approx(0.6) and [round(e.t_s, 1) for e in later] == [0.7]
    state, later = h.rewind(0.45)  # before every kept event: the base
    assert state.t_s == pytest.approx(0.4) and len(later) == 2
    assert h.rewind(0.3) is None  # before the recorded past
    h.record(_event(0.5))
    with pytest.raises(ValueError, match="recorded after"):
        h.record(_event(0.3))
    with pytest.raises(ValueError):
        History(window_s=-1.0)


def test_history_is_bounded_in_events():
    h = History(window_s=10.0, max_events=4)
    h.reset(_snap(0.0))
    for k in range(1, 8):
        h.record(_event(0.01 * k))
    assert len(h.events) == 4 and h.base.t_s == pytest.approx(0.03)


# --- the filter ----------------------------------------------------------------------------------
def _stream(seed: int, steps: int = 60, n_cams: int = 3):
    """Detections of a turning 8 m/s target by ``n_cams`` cameras at 20 Hz: [(t, [obs per camera])]."""
    rng = np.random.default_rng(seed)
    offsets = camera_offsets(n_cams)
    out = []
    for k in range(steps):
        t = 5.0 + 0.05 * k
        p, _ = turning_target(t)
        out.append((t, [observe(p, p + off, t, rng, sigma_px=3.0) for off in offsets]))
    return out


def _filter(model: str, window_s: float = 0.5, target=turning_target) -> TargetUKF:
    cfg = EstimatorConfig(motion_model=model, pixel_noise_px=3.0, retrodiction_window_s=window_s)
    ukf = TargetUKF(cfg, CAM)
    p, v = target(5.0)
    ukf.initialise(p, v, 5.0, pos_sigma_m=2.0, vel_sigma_m_s=2.0)
    return ukf


@pytest.mark.parametrize("model", ["cv", "ca", "imm"])
def test_late_rays_give_the_estimate_of_in_order_delivery(model):
    """Camera 0 delivers at once, cameras 1 and 2 (the neighbours' rays) 0.15 s late, with a
    neighbour's estimate fused in between; the filter that was given everything in time order, one
    camera per update as the late one re-applies them, ends with the same estimate."""
    stream = _stream(3)
    in_order, late = _filter(model), _filter(model)
    shared = TargetEstimate(6.0, np.r_[turning_target(6.0)[0], turning_target(6.0)[1]], np.eye(6) * 4.0)
    delay = 3  # frames
    rewound = []
    for k, (t, obs) in enumerate(stream):
        in_order.update([obs[0]], t)
        if t == pytest.approx(6.0):  # the late rays of 6.0 s will come after the fusion at 6.0 s
            in_order.fuse(shared)
        in_order.update(obs[1:], t)
        arriving = [obs[0]] + (stream[k - delay][1][1:] if k >= delay else [])
        res = late.update(arriving, t)
        assert len(res.accepted) == len(arriving), res
        rewound.append(res.rewound_s)
        if t == pytest.approx(6.0):
            late.fuse(shared)
    # the last `delay` frames' rays are still in flight for the late filter: deliver them
    t_end = stream[-1][0]
    late.update([o for _, obs in stream[-delay:] for o in obs[1:]], t_end)
    assert max(rewound) == pytest.approx(0.15, abs=1e-9)
    np.testing.assert_allclose(late.x, in_order.x, atol=1e-6)
    np.testing.assert_allclose(late.P, in_order.P, atol=1e-6)


def test_without_a_window_a_late_ray_is_applied_at_the_estimates_time():
    stream = _stream(4, steps=20)
    a, b = _filter("ca", window_s=0.0), _filter("ca")
    res = {}
    for name, ukf in (("a", a), ("b", b)):
        for t, obs in stream[:17]:
            ukf.update(obs[:1], t)
        res[name] = ukf.update(stream[13][1][1:], stream[19][0])  # rays taken 0.15 s before the estimate
        assert res[name].accepted == (0, 1)
    assert res["a"].rewound_s == 0.0 and res["a"].reapplied == 0
    # back to the state after frame 12's detection, frames 13–16 applied again
    assert res["b"].rewound_s == pytest.approx(0.2) and res["b"].reapplied == 4
    assert not np.allclose(a.x, b.x, atol=1e-3)


def test_a_detection_older_than_the_window_is_applied_at_the_estimates_time():
    """0.45 s old rays (8 m/s: 3.6 m behind where the estimate is): with a 0.3 s window they are
    applied at the estimate's time, where the gate throws out what no longer fits; with 0.5 s both
    are applied when they were taken."""
    stream = _stream(5, steps=30)
    for window, rewound in ((0.3, False), (0.5, True)):
        ukf = _filter("ca", window_s=window)
        for t, obs in stream[10:]:
            ukf.update(obs[:1], t)
        res = ukf.update(stream[20][1][1:], stream[-1][0])
        assert (res.rewound_s > 0.4) is rewound and (res.reapplied == 10) is rewound, res
        assert set(res.reasons.values()) <= {"gated"}
        if rewound:
            assert res.accepted == (0, 1)


def test_a_video_stream_late_as_a_whole_no_longer_trails_the_target():
    """Every detection reaches the filter 0.3 s after capture (a video stream's latency), the filter
    being advanced to the tick time each 0.1 s: applied at the estimate's time the estimate trails
    the 8 m/s target by ≈ v·0.3 s; applied at their own time it does not."""
    rng = np.random.default_rng(6)
    offsets = camera_offsets(3)
    errs = {}
    for window in (0.0, 0.5):
        ukf = _filter("ca", window_s=window, target=lambda t: cv_target(t, v=(8.0, 0.0, 0.0)))
        inbox = []
        err = []
        for k in range(200):
            t = 5.0 + 0.05 * k
            p, _ = cv_target(t, v=(8.0, 0.0, 0.0))
            inbox.append([observe(p, p + off, t, rng, sigma_px=3.0) for off in offsets])
            arrived = inbox.pop(0) if len(inbox) > 6 else []  # 0.3 s at 20 Hz
            ukf.update(arrived, t)
            if k > 100:
                err.append(ukf.pos_ned_m[:2] - p[:2])
        errs[window] = np.median(np.linalg.norm(err, axis=1))
    assert errs[0.0] > 1.5  # ≈ 2.4 m behind
    assert errs[0.5] < 0.5


def test_a_detection_milliseconds_late_is_stacked_at_the_estimates_time_without_refiltering():
    """Rays 10 ms older than the estimate (a LAN's delay): with the default 20 ms they are applied at
    the estimate's time in one stacked update with the fresh detection; with 0 the filter goes back."""
    stream = _stream(7, steps=20)
    t_now = stream[-1][0]
    for min_s, rewound in ((0.02, False), (0.0, True)):
        cfg = EstimatorConfig(motion_model="imm", pixel_noise_px=3.0, retrodiction_min_s=min_s)
        ukf = TargetUKF(cfg, CAM)
        p, v = turning_target(5.0)
        ukf.initialise(p, v, 5.0, pos_sigma_m=2.0, vel_sigma_m_s=2.0)
        for t, obs in stream[:-1]:
            ukf.update(obs, t)
        ukf.predict(t_now)
        rays = [CameraObservation(o.uv_px, o.cam_pos_ned_m, o.R_NC, t_now - 0.01) for o in stream[-1][1][1:]]
        res = ukf.update([stream[-1][1][0], *rays], t_now)
        assert res.accepted == (0, 1, 2)
        assert (res.rewound_s > 0.0) is rewound, res

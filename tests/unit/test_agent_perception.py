"""Perception (swarm_ctl.agent.perception): detections confirm the estimate; without confirmation it is
predicted for ``target_coast_s`` only, then frozen at the last confirmed position (no fly-away)."""

from __future__ import annotations

import math

import numpy as np

from swarm_ctl.agent.detector import Detection
from swarm_ctl.agent.perception import Perception
from swarm_ctl.agent.stats import AgentStats
from swarm_ctl.bus import SwarmBus
from swarm_ctl.config import MissionConfig
from swarm_ctl.geometry.frames import ned_to_camera, rot_ned_from_camera


class _Clock:
    speed = 1.0

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t


def _setup(coast_s: float = 1.0):
    cfg = MissionConfig.model_validate({"vehicles": [{"url": "udpin://127.0.0.1:1", "system_id": 1}],
                                        "failsafe": {"target_coast_s": coast_s, "target_lost_s": 3.0}})
    core = cfg.core()
    cam = core.camera.model()
    clock = _Clock()
    pose = {"p": np.array([-80.0, 0.0, -50.0]), "yaw": 0.0, "pitch": math.radians(-30)}
    bus = SwarmBus(cfg.bus, 1, 3.0, clock)
    per = Perception(cfg, cam, clock, bus, AgentStats(), lambda: (pose["p"], pose["yaw"], pose["pitch"]),
                     lambda: None, name="v1")
    per.start_estimator(core.estimator)
    return per, cam, clock, pose


def _detect(per, cam, clock, pose, target):
    R = rot_ned_from_camera(pose["yaw"], pose["pitch"])
    uv = cam.project(ned_to_camera(target, pose["p"], R))
    per.on_detection(Detection(np.asarray(uv, float), clock.t, "test"))


def test_detections_confirm_then_the_estimate_coasts_then_freezes_at_the_confirmed_position():
    per, cam, clock, pose = _setup(coast_s=1.0)
    v = np.array([0.0, 8.0, 0.0])
    for k in range(60):  # 6 s of a target moving east at 8 m/s, 10 Hz detections; the camera follows
        clock.t = 0.1 * k
        target = np.array([0.0, -20.0, 0.0]) + v * clock.t
        pose["p"] = target + np.array([-80.0, 0.0, -50.0])
        _detect(per, cam, clock, pose, target)
        per.step(clock.t)
    assert per.have_estimate and not per.frozen
    assert np.linalg.norm(per.ukf.vel_ned_m_s - v) < 2.0
    p_c = per.confirmed_pos_ned_m.copy()
    t_c = per.confirmed_t
    assert np.linalg.norm(p_c - target) < 3.0
    # detections stop: predicted (moving on) within the coast time ...
    clock.t = t_c + 0.5
    per.step(clock.t)
    assert not per.frozen and per.ukf.pos_ned_m[1] > p_c[1] + 2.0
    # ... then frozen at the last confirmed position, velocity 0, and it stays there
    clock.t = t_c + 1.5
    per.step(clock.t)
    assert per.frozen
    assert np.allclose(per.ukf.pos_ned_m, p_c) and np.allclose(per.ukf.vel_ned_m_s, 0.0)
    assert per.ukf.pos_sigma_m[1] >= 8.0 * 1.5 * 0.99  # it may have moved ‖v‖·gap: the covariance says so
    for k in range(100):  # 10 s more without detections
        clock.t = t_c + 1.6 + 0.1 * k
        per.step(clock.t)
    # it stays where it was confirmed; only its height may settle onto the ground prior (a CA
    # estimate's frozen height grows uncertain with its acceleration, so the prior pulls it the 1 mm,
    # and the horizontal by its µm of correlation with the height)
    assert np.linalg.norm(per.ukf.pos_ned_m[:2] - p_c[:2]) < 1e-4 and per.confirmed_t == t_c
    assert abs(per.ukf.pos_ned_m[2] - p_c[2]) < 0.01
    # a detection again (the target is 14 m further on): accepted, confirmed, thawed
    target = p_c + np.array([0.0, 14.0, 0.0])
    pose["p"] = target + np.array([-80.0, 0.0, -50.0])
    _detect(per, cam, clock, pose, target)
    per.step(clock.t)
    assert not per.frozen and per.confirmed_t == clock.t
    assert np.linalg.norm(per.ukf.pos_ned_m - target) < np.linalg.norm(p_c - target)

"""Perception of one vehicle: detections (either path) → camera observations → the target estimate.

Inputs: CAMERA_TRACKING_IMAGE_STATUS (the camera component's tracker) or rendered frames through an
image-detector plug-in; each detection becomes a :class:`CameraObservation` with the camera pose
*measured* at that moment (``camera_pose``; no pose → the detection is dropped, never a guess).
:meth:`Perception.step` updates the UKF with them and fuses neighbours' shared estimates by
covariance intersection (``TargetUKF.fuse``: consistent for unknown cross-correlation, so repeated
exchange of partly shared information never makes the filter over-confident).

Safe target loss: an update that used a detection (own, or a neighbour's share whose camera sees
the target) *confirms* the estimate. Without confirmation the constant-velocity prediction is trusted
for ``failsafe.target_coast_s`` only; then the estimate is **frozen** at the last confirmed position
(:meth:`Perception.freeze`: velocity 0, the position covariance grown by the distance the target
could have covered, ``(‖v‖·gap)²``), so nothing — feed-forward, the orbit centre, the bus share —
follows an extrapolation no camera confirms (the fly-away of issue 8: vehicles chased a
constant-velocity extrapolation at 12 m/s for 600 m). The next confirmation thaws it.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable

import numpy as np

from swarm_ctl.agent.detector import (
    Detection,
    FrameHub,
    detection_from_boxes,
    detection_from_tracking_status,
    load_detector,
)
from swarm_ctl.agent.stats import AgentStats
from swarm_ctl.bus import SwarmBus
from swarm_ctl.config import EstimatorConfig, MissionConfig
from swarm_ctl.errors import SwarmCtlError
from swarm_ctl.estimation.observation import (
    CameraObservation,
    ground_point_pixel,
    observation_ray_ned,
    ray_observation,
)
from swarm_ctl.estimation.results import TargetEstimate
from swarm_ctl.estimation.target_ukf import TargetUKF
from swarm_ctl.geometry.camera import PinholeCamera
from swarm_ctl.geometry.frames import rot_ned_from_camera

log = logging.getLogger(__name__)

#: Neighbour-estimate fusion budget: each neighbour at most every FUSE_PERIOD_S (vehicle s), and at
#: most FUSE_MAX_PER_TICK fusions per control tick (20 agents × 19 neighbours would otherwise cost
#: 19 covariance intersections per tick and agent).
#: While the own camera sees the target, only neighbours that see it too are fused, and slower.
FUSE_PERIOD_S = 0.5
FUSE_PERIOD_OWN_FRESH_S = 2.0
FUSE_MAX_PER_TICK = 1
#: While the own camera sees the target (10 Hz own updates), at most one fusion per this many vehicle
#: seconds in total, whatever the swarm size (a covariance intersection costs ≈ 0.4 ms: with 19
#: neighbours every 2 s it ran on ~90 % of the ticks). 3 vehicles (2 neighbours every 2 s) are not
#: affected.
FUSE_INTERVAL_OWN_FRESH_S = 1.0
#: Where the renderer sends frames by default (sim_bridge.sensors.render; PX4 SITL's video port).
DEFAULT_FRAME_URL = "udp://127.0.0.1:5600"
#: A detection is used as the IBVS feature while younger than this many control periods.
DETECTION_FRESH_PERIODS = 1.5

#: bus.share_detections: neighbours' rays at most this old (vehicle s) are used, at most
#: RAYS_MAX_PER_TICK per tick (the newest; one per neighbour), so a large swarm stays within a tick.
RAY_MAX_AGE_S = 0.3
RAYS_MAX_PER_TICK = 4

#: a detection older than this (vehicle s) is paired with the camera pose of its own time
POSE_LOOKUP_MIN_AGE_S = 0.03


class PoseHistory:
    """The last ``size`` camera poses ``(t_s, pos_ned_m, yaw_rad, pitch_rad)``, looked up by time with
    linear interpolation (yaw and pitch along the shortest arc)::

        a = (t − t₀) / (t₁ − t₀),  p(t) = p₀ + a (p₁ − p₀),  ψ(t) = ψ₀ + a · wrap(ψ₁ − ψ₀)

    Outside the recorded span :meth:`at` returns None (no extrapolation: the caller keeps its own)."""

    def __init__(self, size: int = 64) -> None:
        self._items: deque = deque(maxlen=size)

    def add(self, t_s: float, pos_ned_m, yaw_rad: float, pitch_rad: float) -> None:
        if self._items and t_s <= self._items[-1][0]:
            return
        self._items.append((t_s, np.asarray(pos_ned_m, float), float(yaw_rad), float(pitch_rad)))

    def at(self, t_s: float) -> tuple[np.ndarray, float, float] | None:
        items = self._items
        if len(items) < 2 or not items[0][0] <= t_s <= items[-1][0]:
            return None
        k = next(i for i in range(1, len(items)) if items[i][0] >= t_s)
        (t0, p0, y0, q0), (t1, p1, y1, q1) = items[k - 1], items[k]
        a = 0.0 if t1 == t0 else (t_s - t0) / (t1 - t0)
        wrap = lambda d: (d + math.pi) % (2 * math.pi) - math.pi  # noqa: E731
        return p0 + a * (p1 - p0), y0 + a * wrap(y1 - y0), q0 + a * wrap(q1 - q0)


#: ``camera_pose()`` → (camera position NED m, earth yaw rad, earth pitch rad), or None when unknown.
CameraPose = Callable[[], "tuple[np.ndarray, float, float] | None"]


class Perception:
    """Detections → observations → the UKF (own) + covariance intersection (neighbours)."""

    def __init__(self, cfg: MissionConfig, camera: PinholeCamera, clock, bus: SwarmBus,
                 stats: AgentStats, camera_pose: CameraPose, on_new: Callable[[], None],
                 name: str = "agent") -> None:
        self.cfg = cfg
        self.name = name
        self.camera = camera
        self.clock = clock
        self.bus = bus
        self.stats = stats
        self.camera_pose = camera_pose
        self._on_new = on_new
        self.ukf: TargetUKF | None = None
        self.last_detection: Detection | None = None
        self.last_detection_wall: float | None = None  # perf_counter at receipt (latency bench)
        self.last_detection_mono: float | None = None
        self.last_detection_any_t: float | None = None  # own or shared (vehicle time)
        self._pending: list[CameraObservation] = []
        self._last_obs: CameraObservation | None = None
        self._fused_t: dict[int, float] = {}
        self._last_fuse_t = -math.inf
        self._rays_t = -math.inf  # newest neighbour ray used (vehicle time)
        self._ray_sent_t = -math.inf  # own detection last shared (vehicle time)
        self._own_hub: FrameHub | None = None
        self._video = None  # VideoSource, when the camera is a standard stream
        #: recent camera poses (vehicle time), for detections whose frame is older than now
        self.poses = PoseHistory()
        #: the estimate at its last confirmation (vehicle time, NED position, NED velocity)
        self.confirmed_t: float | None = None
        self.confirmed_pos_ned_m: np.ndarray | None = None
        self.confirmed_vel_ned_m_s: np.ndarray | None = None
        self.frozen = False

    # ---- set-up --------------------------------------------------------------------------------
    def start_estimator(self, est_cfg: EstimatorConfig) -> None:
        self.ukf = TargetUKF(est_cfg, self.camera)

    @property
    def have_estimate(self) -> bool:
        return self.ukf is not None and self.ukf.initialised

    async def open_frames(self, system_id: int, hub: FrameHub | None, video_url: str | None = None) -> None:
        """Feed the image detector: the vehicle's standard video stream (``video_url``), else rendered
        frames of ``system_id`` on the frame transport (own hub on ``detection.frame_url`` if none)."""
        detector = load_detector(self.cfg.detection)
        if video_url is not None:
            self._open_video(video_url, detector)
            return
        if hub is None:
            url = self.cfg.detection.frame_url or DEFAULT_FRAME_URL
            try:
                hub = self._own_hub = await FrameHub(url).open()
            except OSError as exc:
                raise OSError(f"cannot receive frames on {self.cfg.detection.frame_url}: {exc}") from None
        cam = self.camera

        def on_frame(image, time_s: float) -> None:
            t_s = min(time_s, self.clock.now())
            det = detection_from_boxes(detector.detect(image), image.shape, cam, t_s)
            if det is not None:
                self.on_detection(det)

        hub.subscribe(system_id, on_frame)

    def _open_video(self, url: str, detector) -> None:
        from swarm_ctl.wire.video import VideoSource

        d, cam = self.cfg.detection, self.camera

        def on_frame(image, time_s: float) -> None:
            t_s = min(time_s, self.clock.now())
            det = detection_from_boxes(detector.detect(image), image.shape, cam, t_s)
            if det is not None:
                self.on_detection(det)

        self._video = VideoSource(url, on_frame, time=d.video_time, latency_s=d.video_latency_s,
                                  clock=self.clock.now).start()

    def close(self) -> None:
        if self._video is not None:
            self._video.close()
            self._video = None
        if self._own_hub is not None:
            self._own_hub.close()

    # ---- inputs --------------------------------------------------------------------------------
    def on_tracking_status(self, msg) -> None:
        det = detection_from_tracking_status(msg, self.camera, self.clock.now())
        if det is not None:
            self.on_detection(det)

    def on_detection(self, det: Detection) -> None:
        """Feed one detection (either path) with the camera's pose when its frame was taken (the pose
        now for a fresh detection; from :attr:`poses` for a late one — a video stream arrives 0.1–0.4 s
        after capture); triggers a control tick."""
        now = self.clock.now()
        pose = self.camera_pose()
        if pose is None:
            return
        self.poses.add(now, *pose)
        if det.t_s < now - POSE_LOOKUP_MIN_AGE_S:
            pose = self.poses.at(det.t_s) or pose
        pos, yaw, pitch = pose
        self.stats.detections += 1
        self.last_detection = det
        self.last_detection_wall = time.perf_counter()
        self.last_detection_mono = time.monotonic()
        self.last_detection_any_t = det.t_s
        self._last_obs = CameraObservation(det.uv_px, pos, rot_ned_from_camera(yaw, pitch), det.t_s)
        self._pending.append(self._last_obs)
        self._on_new()

    def fresh_uv(self, t_s: float, dt_s: float) -> np.ndarray | None:
        """The own detection's pixel if younger than DETECTION_FRESH_PERIODS control periods, moved
        from the detected point (box centre) to the target's ground point when
        ``estimator.detection_height_m`` > 0 (``ground_point_pixel``): the controller centres the
        point the target's position refers to."""
        det, obs = self.last_detection, self._last_obs
        if det is None or t_s - det.t_s > DETECTION_FRESH_PERIODS * dt_s:
            return None
        h = self.cfg.estimator.detection_height_m
        if h > 0.0 and obs is not None and self.have_estimate:
            return ground_point_pixel(det.uv_px, self.ukf.pos_ned_m, obs.cam_pos_ned_m, obs.R_NC,
                                      self.camera, h)
        return det.uv_px

    def detection_age_s(self, t_s: float) -> float | None:
        """Age of the last own or shared detection (None = never)."""
        return None if self.last_detection_any_t is None else max(0.0, t_s - self.last_detection_any_t)

    # ---- estimator step ------------------------------------------------------------------------
    def step(self, t: float) -> None:
        """Update the UKF with the pending observations, then fuse (within budget) neighbours' shares."""
        ukf = self.ukf
        if ukf is None:
            return
        obs, self._pending = self._pending, []
        rays = self._neighbour_rays(t) if self.cfg.bus.share_detections else []
        obs += rays
        if obs or ukf.initialised:
            t_upd = max([t] + [o.t_s for o in obs])
            if ukf.initialised:
                t_upd = max(t_upd, ukf.t_s)
            if obs and self.frozen and self._reacquire(obs):
                pass
            else:
                res = ukf.update(obs, t_upd)
                if res.rewound_s > 0.0:
                    self.stats.late_updates += 1
                    self.stats.rewound_s_max = max(self.stats.rewound_s_max, res.rewound_s)
                if obs and (res.accepted or res.initialised_now):
                    self._confirm()
            if rays:
                self.last_detection_any_t = max(self.last_detection_any_t or -math.inf,
                                                max(r.t_s for r in rays))
        # Each neighbour at most every FUSE_PERIOD_S, at most FUSE_MAX_PER_TICK per tick, those
        # whose camera sees the target first, then the most certain (smallest trace).
        self._fuse_shares(t)
        # unconfirmed for target_coast_s (detections that the filter rejects do not count): freeze
        if (ukf.initialised and not self.frozen and self.confirmed_t is not None
                and t - self.confirmed_t > self.cfg.failsafe.target_coast_s):
            self.freeze(t)

    def _neighbour_rays(self, t: float) -> list[CameraObservation]:
        """Neighbours' detection rays (swarm bus) not used yet, as virtual-camera observations."""
        rays = self.bus.table.rays(self._rays_t, t, RAY_MAX_AGE_S)[:RAYS_MAX_PER_TICK]
        if not rays:
            return []
        self._rays_t = max(r.t_s for _, r in rays)
        self.stats.neighbour_rays += len(rays)
        return [ray_observation(r.origin_ned_m, r.point_ned_m, min(r.taken_s, t), self.camera)
                for _, r in rays]

    def own_ray(self, t: float, dt_s: float) -> np.ndarray | None:
        """This tick's own detection as a ray to share (camera → a point at the estimated range, NED m),
        once per detection and only while fresh (half a control period): the receiver takes the ray's
        origin from the position published with it."""
        det, obs = self.last_detection, self._last_obs
        if (det is None or obs is None or det.t_s <= self._ray_sent_t or t - det.t_s > 0.5 * dt_s
                or not self.cfg.bus.share_detections):
            return None
        u = observation_ray_ned(obs, self.camera)
        rng = float(np.linalg.norm(self.ukf.pos_ned_m - obs.cam_pos_ned_m)) if self.have_estimate else 100.0
        if not np.isfinite(u).all() or not math.isfinite(rng):
            return None
        self._ray_sent_t = det.t_s
        return u * min(max(rng, 10.0), 1000.0)

    def _confirm(self) -> None:
        ukf = self.ukf
        self.confirmed_t = ukf.t_s
        self.confirmed_pos_ned_m = ukf.pos_ned_m.copy()
        self.confirmed_vel_ned_m_s = ukf.vel_ned_m_s.copy()
        if self.frozen:
            log.info("%s: target confirmed again: the estimate follows the detections", self.name)
        self.frozen = False

    def _reacquire(self, obs: list[CameraObservation]) -> bool:
        """A detection after a freeze starts the estimate afresh from its ray (as the first acquisition
        does): the frozen mean is a placeholder, not evidence to gate the detection against."""
        try:
            self.ukf.initialise_from_observation(obs)
        except SwarmCtlError as exc:
            log.debug("%s: re-acquisition from %d detection(s) failed: %s", self.name, len(obs), exc)
            return False
        self._confirm()
        return True

    def freeze(self, t: float) -> None:
        """Hold the estimate at the last confirmed position: ``x = [p_c, 0]``,
        ``P = diag(P_pp + (‖v_c‖·(t − t_c))² I, P_vv)`` (cross terms dropped), at ``t``; the next
        detection re-initialises it (:meth:`_reacquire`)."""
        ukf = self.ukf
        gap = max(t - (self.confirmed_t or t), 0.0)
        speed = float(np.linalg.norm(self.confirmed_vel_ned_m_s))
        P = ukf.P_pv
        cov = np.zeros((6, 6))
        cov[:3, :3] = P[:3, :3] + (speed * gap) ** 2 * np.eye(3)
        cov[3:, 3:] = P[3:, 3:]
        cov = 0.5 * (cov + cov.T)
        ukf.set_state(np.concatenate([self.confirmed_pos_ned_m, np.zeros(3)]), cov, max(t, ukf.t_s))
        self.frozen = True
        log.warning("%s: target not confirmed for %.1f s: estimate frozen at the last confirmed position "
                    "(%.0f, %.0f, %.0f) m NED", self.name, gap, *self.confirmed_pos_ned_m)

    def _fuse_shares(self, t: float) -> None:
        ukf = self.ukf
        own_fresh = self.last_detection is not None and t - self.last_detection.t_s <= 1.0
        if own_fresh and t - self._last_fuse_t < FUSE_INTERVAL_OWN_FRESH_S:
            return
        period = FUSE_PERIOD_OWN_FRESH_S if own_fresh else FUSE_PERIOD_S
        # a frozen estimate takes only shares of cameras that see the target (they confirm it)
        shares = [(sid, sh) for sid, sh in self.bus.table.target_shares(t, self.cfg.failsafe.target_lost_s)
                  if sh.t_s - self._fused_t.get(sid, -math.inf) >= period
                  and (sh.sees_target or not (own_fresh or self.frozen))]
        shares.sort(key=lambda x: (not x[1].sees_target, float(np.trace(x[1].cov))))
        for sid, share in shares[:FUSE_MAX_PER_TICK]:
            self._fused_t[sid] = share.t_s
            self._last_fuse_t = t
            if share.sees_target:
                self.last_detection_any_t = max(self.last_detection_any_t or -math.inf, share.t_s)
            est = TargetEstimate(min(share.t_s, t), share.mean, share.cov)
            if not ukf.initialised:
                ukf.set_state(share.mean, share.cov, max(t, share.t_s))
            else:
                if est.t_s < ukf.t_s - 5.0:
                    continue
                ukf.fuse(est)
            self.stats.fused += 1
            if share.sees_target:
                self._confirm()

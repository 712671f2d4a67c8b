"""The target filter: an unscented Kalman filter (filterpy) on pixel detections from known-pose cameras.

:class:`TargetUKF` is what the agent holds: it predicts with a motion model
(:mod:`swarm_ctl.estimation.motion`), screens and groups the detections
(:mod:`swarm_ctl.estimation.observation`), applies each group as one stacked update, gated camera by
camera (:mod:`swarm_ctl.estimation.camera_update`), fuses neighbours' estimates
(:mod:`swarm_ctl.estimation.fusion`), applies a late detection at the time it was taken by
re-filtering its recent past (:mod:`swarm_ctl.estimation.history`), and reports what it did
(:mod:`swarm_ctl.estimation.results`).

State ``x = [p, v]`` (6, motion_model 'cv') or ``[p, v, a]`` (9, 'ca' and 'imm'), NED, m, m/s, m/s².
With 'imm' the filter runs a smooth and a manoeuvring CA model side by side
(:mod:`swarm_ctl.estimation.imm`) and ``x, P`` are their mixture.  The
sigma points are filterpy's Merwe scaled points, generated and propagated in one matrix product each
(the motion models are linear; :mod:`swarm_ctl.estimation.sigma_points`); the measurement update is
done here rather than by filterpy's ``update`` so that cameras can be gated one by one inside a
stacked update.  (≈ 520 lines: one class — the update's bookkeeping, fusion, re-filtering and
re-initialisation share the filter's state.)

Bad *data* never raises: non-finite values, stale or future time stamps, detections outside the
image, predictions behind the camera (``behind_camera``; ``depth_uncertain`` when only part of the
sigma-point spread is behind it, i.e. the uncertainty is of the order of the range) and gated
outliers are rejected and listed with a reason in the :class:`UpdateResult`.  Caller bugs (wrong
shapes, time running backwards) raise :class:`~swarm_ctl.errors.EstimatorError`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import numpy as np

from swarm_ctl.config import EstimatorConfig
from swarm_ctl.errors import DegenerateGeometry, EstimatorError
from swarm_ctl.estimation.camera_update import gate_group, measurement_sigmas
from swarm_ctl.estimation.checks import check_cov, check_vec
from swarm_ctl.estimation.fusion import (
    covariance_intersection,
    kalman_update,
    partial_covariance_intersection,
)
from swarm_ctl.estimation.history import SAME_TIME_S, Event, History, Snapshot
from swarm_ctl.estimation.imm import combine, predict_models, switch_matrix, update_models
from swarm_ctl.estimation.motion import (
    DIM_X,
    DIM_X_CA,
    ca_process_noise,
    kinematic_model,
    kinematic_predict,
)
from swarm_ctl.estimation.observation import (
    CameraObservation,
    position_from_observations,
    project_sigma_points,
    screen_observations,
    time_groups,
)
from swarm_ctl.estimation.results import (
    REASON_DEPTH_UNCERTAIN,
    REASON_GATED,
    REASON_NONFINITE,
    REASON_NOT_INITIALISED,
    Rejection,
    TargetEstimate,
    UpdateResult,
)
from swarm_ctl.estimation.sigma_points import (
    ALPHA,
    BETA,
    KAPPA,
    VectorisedSigmaPoints,
    VectorisedUKF,
    fx_unused,
    hx_unused,
    upper_cholesky,
)
from swarm_ctl.geometry.camera import PinholeCamera

log = logging.getLogger(__name__)

#: Observations whose time stamps differ by less than this are processed as one stacked update.
_SAME_TIME_S = SAME_TIME_S

class TargetUKF:
    """UKF of a ground target's NED position and velocity from pixel detections (see module doc).

    Typical use (one vehicle, 10 Hz)::

        ukf = TargetUKF(cfg.estimator, cfg.camera.model())
        ukf.initialise(pos_ned_m, vel_ned_m_s, t_s)             # or let update() initialise
        res = ukf.update([CameraObservation(uv, cam_pos, R_NC, t_s)], t_s)
        ukf.predict(t_next_s)                                     # dropout: predict only
        ukf.pos_ned_m, ukf.vel_ned_m_s, ukf.P, ukf.pos_sigma_m

    If :meth:`update` is called before initialisation it initialises from the finite observations
    (ray/ground-plane intersection for one, least-squares triangulation for several) and marks the
    result ``initialised_now``; it does the same when every detection has been gated for
    ``reinit_after_gated`` updates in a row (the estimate lost the target).
    """

    def __init__(self, cfg: EstimatorConfig, camera: PinholeCamera, reinit_after_gated: int = 10) -> None:
        """``reinit_after_gated``: after this many consecutive updates in which every screened
        detection was gated, the estimate is taken to have lost the target and is re-initialised
        from the detections (0 disables)."""
        if not isinstance(cfg, EstimatorConfig):
            raise EstimatorError(f"cfg must be an EstimatorConfig, got {type(cfg).__name__}")
        if not isinstance(camera, PinholeCamera):
            raise EstimatorError(f"camera must be a PinholeCamera, got {type(camera).__name__}")
        self.cfg = cfg
        self.camera = camera
        self._det_offset_ned = np.array([0.0, 0.0, -float(cfg.detection_height_m)])  # detected − ground point
        #: state dimension: 6 = [p, v] ('cv'), 9 = [p, v, a] ('ca', 'imm')
        self.dim_x = DIM_X_CA if cfg.motion_model in ("ca", "imm") else DIM_X
        points = VectorisedSigmaPoints(self.dim_x, ALPHA, BETA, KAPPA)
        self._ukf = VectorisedUKF(dim_x=self.dim_x, dim_z=2, dt=0.1, hx=hx_unused, fx=fx_unused,
                                   points=points, sqrt_fn=upper_cholesky)
        self._ukf.transition, self._process_noise = kinematic_model(self.dim_x, cfg)
        self._wm = points.Wm
        self._wc = points.Wc
        self._t_s = 0.0
        self._initialised = False
        self._sigmas_fresh = False
        if int(reinit_after_gated) < 0:
            raise EstimatorError(f"reinit_after_gated must be >= 0, got {reinit_after_gated!r}")
        self._reinit_after_gated = int(reinit_after_gated)
        self._gated_streak = 0
        # 'imm': the models' states (2, 9), (2, 9, 9), their probabilities and process noises
        self._imm_x: np.ndarray | None = None
        self._imm_P: np.ndarray | None = None
        self._imm_mu = np.array([0.5, 0.5])
        self._imm_q = (self._process_noise,
                       lambda dt: ca_process_noise(dt, cfg.imm_agile_jerk_noise_m_s3))
        #: the recent past, for late detections (None: applied at the estimate's time)
        self._history = History(cfg.retrodiction_window_s) if cfg.retrodiction_window_s > 0 else None

    # --- state access -------------------------------------------------------------------------
    @property
    def initialised(self) -> bool:
        return self._initialised

    @property
    def mode_probabilities(self) -> np.ndarray | None:
        """'imm': the probabilities of the smooth and the manoeuvring model (None otherwise)."""
        return None if self._imm_x is None else self._imm_mu.copy()

    @property
    def t_s(self) -> float:
        """Time of the current estimate (s)."""
        return self._t_s

    @property
    def x(self) -> np.ndarray:
        """State (dim_x,) = [n, e, d, v_n, v_e, v_d(, a_n, a_e, a_d)] (copy)."""
        return self._ukf.x.copy()

    @property
    def pos_ned_m(self) -> np.ndarray:
        return self._ukf.x[:3].copy()

    @property
    def vel_ned_m_s(self) -> np.ndarray:
        return self._ukf.x[3:6].copy()

    @property
    def accel_ned_m_s2(self) -> np.ndarray:
        """Estimated acceleration (3,); zeros for the CV model."""
        return self._ukf.x[6:9].copy() if self.dim_x == DIM_X_CA else np.zeros(3)

    @property
    def P(self) -> np.ndarray:
        """State covariance (dim_x, dim_x) (copy)."""
        return self._ukf.P.copy()

    @property
    def P_pv(self) -> np.ndarray:
        """Covariance of [p, v] (6, 6) (copy) — what is shared with neighbours."""
        return self._ukf.P[:DIM_X, :DIM_X].copy()

    @property
    def pos_sigma_m(self) -> np.ndarray:
        """1-σ of north, east, down (3,)."""
        return np.sqrt(np.diag(self._ukf.P)[:3])

    @property
    def vel_sigma_m_s(self) -> np.ndarray:
        return np.sqrt(np.diag(self._ukf.P)[3:6])

    @property
    def trace_pos_m2(self) -> float:
        return float(np.trace(self._ukf.P[:3, :3]))

    @property
    def trace_P(self) -> float:
        """Trace of the [p, v] covariance (the same quantity for both motion models)."""
        return float(np.trace(self._ukf.P[:DIM_X, :DIM_X]))

    def estimate(self) -> TargetEstimate:
        """Snapshot (mean, covariance, time) — what a vehicle shares with its neighbours."""
        return TargetEstimate(self._t_s, self._ukf.x.copy(), self._ukf.P.copy())

    # --- initialisation -----------------------------------------------------------------------
    def initialise(self, pos_ned_m, vel_ned_m_s, t_s: float, pos_sigma_m=None, vel_sigma_m_s=None) -> None:
        """Start from a prior: mean (p, v), diagonal covariance from the sigmas (scalars or (3,);
        defaults ``init_pos_sigma_m`` / ``init_vel_sigma_m_s``)."""
        p = check_vec("pos_ned_m", pos_ned_m, 3)
        v = check_vec("vel_ned_m_s", vel_ned_m_s, 3)
        cfg = self.cfg
        ps = self._sigma3("pos_sigma_m", cfg.init_pos_sigma_m if pos_sigma_m is None else pos_sigma_m)
        vs = self._sigma3("vel_sigma_m_s", cfg.init_vel_sigma_m_s if vel_sigma_m_s is None else vel_sigma_m_s)
        if not math.isfinite(float(t_s)):
            raise EstimatorError(f"t_s must be finite, got {t_s!r}")
        self.set_state(np.concatenate([p, v]), np.diag(np.concatenate([ps, vs]) ** 2), t_s)

    def set_state(self, mean, cov, t_s: float) -> None:
        """Overwrite the estimate (e.g. with a fused one); marks the filter initialised.  A [p, v]
        (6) state given to the CA filter starts at zero acceleration, σ = ``init_accel_sigma_m_s2``."""
        self._gated_streak = 0
        n = self.dim_x
        if n == DIM_X_CA and np.shape(mean) == (DIM_X,):
            x = np.zeros(n)
            x[:DIM_X] = check_vec("mean", mean, DIM_X)
            P = np.eye(n) * self.cfg.init_accel_sigma_m_s2**2
            P[:DIM_X, :DIM_X] = check_cov("cov", cov, DIM_X)
            self._ukf.x, self._ukf.P = x, P
        else:
            self._ukf.x = check_vec("mean", mean, n).copy()
            self._ukf.P = check_cov("cov", cov, n).copy()
        self._t_s = float(t_s)
        self._initialised = True
        self._sigmas_fresh = False
        if self.cfg.motion_model == "imm":  # every model starts from the given state
            self._imm_x = np.stack([self._ukf.x, self._ukf.x])
            self._imm_P = np.stack([self._ukf.P, self._ukf.P])
        if self._history is not None:
            self._history.reset(self._snapshot())

    def _snapshot(self) -> Snapshot:
        """The state by reference: every step of the filter replaces its arrays (predict, update,
        fusion, mixing), none writes into them, so a snapshot stays as it was taken (the
        re-filtering tests would see it otherwise); :meth:`_restore` copies."""
        return Snapshot(self._t_s, self._ukf.x, self._ukf.P, self._imm_x, self._imm_P, self._imm_mu)

    def _restore(self, s: Snapshot) -> None:
        self._t_s, self._ukf.x, self._ukf.P = s.t_s, s.x.copy(), s.P.copy()
        if s.imm_x is not None:
            self._imm_x, self._imm_P, self._imm_mu = s.imm_x.copy(), s.imm_P.copy(), s.imm_mu.copy()
        self._sigmas_fresh = False

    def _record(self, observations: tuple[CameraObservation, ...],
                fused: TargetEstimate | None = None) -> None:
        if self._history is not None:
            self._history.record(Event(self._t_s, observations, fused, self._snapshot()))

    @staticmethod
    def _sigma3(name: str, value) -> np.ndarray:
        arr = np.broadcast_to(np.asarray(value, dtype=float), (3,)).copy() if np.ndim(value) == 0 else \
            np.asarray(value, dtype=float)
        if arr.shape != (3,) or not np.isfinite(arr).all() or np.any(arr <= 0):
            raise EstimatorError(f"{name} must be a positive finite scalar or (3,), got {value!r}")
        return arr

    def initialise_from_observation(self, obs: CameraObservation | Sequence[CameraObservation]) -> None:
        """Initialise from detections (:func:`~swarm_ctl.estimation.observation.position_from_observations`):
        one -> intersection of its ray with the plane of the detected point
        ``d = ground_down_m − detection_height_m``; several -> least-squares intersection of their rays
        (``p = (Σ A_k)⁻¹ Σ A_k c_k``, ``A_k = I − r_k r_kᵀ``), falling back to the ground plane when
        the rays are nearly parallel.  Velocity starts at 0 with ``init_vel_sigma_m_s``.

        Raises :class:`DegenerateGeometry` (``reason``: ``nonfinite``, ``ray_misses_ground``,
        ``behind_camera``) when no position can be formed.
        """
        seq = [obs] if isinstance(obs, CameraObservation) else list(obs)
        if not seq or not all(isinstance(o, CameraObservation) for o in seq):
            raise EstimatorError("initialise_from_observation needs CameraObservation(s)")
        if not all(o.finite() for o in seq):
            raise DegenerateGeometry(REASON_NONFINITE, "observation has non-finite values")
        t_s = max(o.t_s for o in seq)
        cfg = self.cfg
        p, sigmas = position_from_observations(seq, self.camera, self._det_offset_ned, cfg.ground_down_m,
                                               cfg.ground_sigma_m, cfg.init_pos_sigma_m)
        vs = self.cfg.init_vel_sigma_m_s
        self.set_state(np.concatenate([p, np.zeros(3)]),
                       np.diag(np.concatenate([sigmas, [vs, vs, vs]]) ** 2), t_s)
        log.debug("initialised target estimate at %s from %d observation(s)", p, len(seq))

    # --- predict ------------------------------------------------------------------------------
    def predict(self, t_s: float) -> None:
        """Propagate to absolute time ``t_s`` (≥ current time; equal -> no-op) with the motion model."""
        self._require_initialised("predict")
        t_s = float(t_s)
        if not math.isfinite(t_s):
            raise EstimatorError(f"t_s must be finite, got {t_s!r}")
        dt = t_s - self._t_s
        if dt < -_SAME_TIME_S:
            raise EstimatorError(f"time went backwards: predict to {t_s} s, estimate at {self._t_s} s")
        if dt <= 0.0:
            return
        if self._imm_x is not None:
            self._imm_predict(dt)
            self._t_s = t_s
            return
        self._ukf.Q = self._process_noise(dt)
        self._ukf.predict(dt=dt)
        self._t_s = t_s
        self._sigmas_fresh = True  # filterpy left the sigma points of the prior in sigmas_f

    def _imm_predict(self, dt: float) -> None:
        """Mix the models (Π(Δt)), predict each with its own Q, and their mixture becomes ``x, P``."""
        self._imm_x, self._imm_P, self._imm_mu = predict_models(
            self._imm_x, self._imm_P, self._imm_mu, self._ukf.transition(dt), [q(dt) for q in self._imm_q],
            switch_matrix(dt, self.cfg.imm_switch_rate_hz))
        self._ukf.x, self._ukf.P = combine(self._imm_x, self._imm_P, self._imm_mu)
        self._sigmas_fresh = False

    def _require_initialised(self, what: str) -> None:
        if not self._initialised:
            raise EstimatorError(f"{what}() before the filter was initialised")

    # --- update -------------------------------------------------------------------------------
    def update(self, observations: Sequence[CameraObservation], t_s: float) -> UpdateResult:
        """Predict to ``t_s`` and apply the valid detections; returns what was used and why not.

        Observations are screened (:func:`~swarm_ctl.estimation.observation.screen_observations`:
        ``nonfinite``, ``stale``, ``future``, ``outside_image``), grouped by time stamp and applied in
        time order, each group as one stacked measurement plus the ground prior; inside a group,
        cameras whose prediction is behind them (``behind_camera``, ``depth_uncertain``) or whose d²
        exceeds ``gate_chi2`` (``gated``) are dropped.  A group older than the estimate is applied at
        its own time: the filter rolls back to before it and re-applies what it applied since
        (:mod:`~swarm_ctl.estimation.history`, ``retrodiction_window_s``; older than that, or with the
        window 0, it is applied at the estimate's time).  Detections at most ``retrodiction_min_s``
        older than the estimate are applied at the estimate's time, stacked into one update.  An empty
        sequence is a prediction plus (if enabled) the ground prior.
        """
        if isinstance(observations, CameraObservation):
            raise EstimatorError("update() takes a sequence of CameraObservation, not a single one")
        obs_list = list(observations)
        for i, o in enumerate(obs_list):
            if not isinstance(o, CameraObservation):
                raise EstimatorError(f"observations[{i}] is {type(o).__name__}, not CameraObservation")
        t_s = float(t_s)
        if not math.isfinite(t_s):
            raise EstimatorError(f"t_s must be finite, got {t_s!r}")
        if self._initialised and t_s < self._t_s - _SAME_TIME_S:
            raise EstimatorError(f"time went backwards: update at {t_s} s, estimate at {self._t_s} s")

        good, rejected = screen_observations(obs_list, t_s, self.cfg.stale_after_s, self.camera, _SAME_TIME_S)
        if not self._initialised:
            return self._auto_initialise(obs_list, good, rejected, t_s)

        # a detection only milliseconds older than the estimate is applied with the estimate's time
        recent = self._t_s - self.cfg.retrodiction_min_s
        times = [max(o.t_s, self._t_s) if o.t_s >= recent else o.t_s for o in obs_list]
        groups = time_groups(times, good, _SAME_TIME_S)
        replay, rewound_s = self._rewind(groups[0][0]) if groups else ((), 0.0)
        accepted: list[int] = []
        d2: dict[int, float] = {}
        used_ground = False
        # the re-applied events and the new groups in time order (at equal times the event first)
        steps = sorted([(e.t_s, 0, k) for k, e in enumerate(replay)]
                       + [(t, 1, k) for k, (t, _) in enumerate(groups)])
        for t_step, new, k in steps:
            self.predict(max(t_step, self._t_s))
            if not new:
                self._reapply(replay[k])
                continue
            group = groups[k][1]
            acc, rej, dd = self._update_group([obs_list[i] for i in group], group)
            self._record(tuple(obs_list[i] for i in group))
            accepted += acc
            rejected += rej
            d2.update(dd)
            used_ground |= self.cfg.ground_prior
        self.predict(t_s)
        if not good and self.cfg.ground_prior:
            self._update_group([], [])
            self._record(())
            used_ground = True
        rejected.sort(key=lambda r: r.index)
        # detections that disagree with the estimate, or whose predicted uncertainty straddles the
        # camera (it grows while nothing is accepted): both count towards the re-initialisation
        gated = [r.index for r in rejected if r.reason in (REASON_GATED, REASON_DEPTH_UNCERTAIN)]
        if accepted:
            self._gated_streak = 0
        elif gated:
            self._gated_streak += 1
            if self._reinit_after_gated and self._gated_streak >= self._reinit_after_gated:
                result = self._reinitialise(obs_list, gated, rejected, d2, t_s)
                if result is not None:
                    return result
        return UpdateResult(t_s, tuple(sorted(accepted)), tuple(rejected), d2, False, used_ground,
                            rewound_s, len(replay))

    def _rewind(self, t_s: float) -> tuple[tuple[Event, ...], float]:
        """For a detection taken at ``t_s``: roll the filter back to the state after its last event
        before ``t_s`` and return the events to re-apply and how far it went back (nothing if the
        estimate is not newer, or ``t_s`` is before the recorded past)."""
        if self._history is None or t_s >= self._t_s - _SAME_TIME_S:
            return (), 0.0
        point = self._history.rewind(t_s)
        if point is None:
            return (), 0.0
        state, later = point
        rewound_s = self._t_s - state.t_s
        self._restore(state)
        return tuple(later), rewound_s

    def _reapply(self, event: Event) -> None:
        """Apply a recorded event again (the filter is at its time) and record it anew."""
        if event.fused is not None:
            self._fuse(event.fused)
        else:
            self._update_group(list(event.observations), list(range(len(event.observations))))
        self._record(event.observations, event.fused)

    def _reinitialise(self, obs_list, gated, rejected, d2, t_s) -> UpdateResult | None:
        """The detections have disagreed with the estimate for ``reinit_after_gated`` updates in a
        row: restart from them (None if they cannot give a position)."""
        usable = [obs_list[i] for i in gated]
        if not (self.cfg.ground_prior or len(usable) >= 2):
            return None
        streak = self._gated_streak
        try:
            self.initialise_from_observation(usable)  # resets the streak
        except DegenerateGeometry:
            return None
        self.predict(t_s)
        log.warning("target estimate re-initialised after %d consecutive gated updates", streak)
        rest = tuple(r for r in rejected if r.reason not in (REASON_GATED, REASON_DEPTH_UNCERTAIN))
        return UpdateResult(t_s, tuple(sorted(gated)), rest, d2, True, False)

    def _auto_initialise(self, obs_list, good, rejected, t_s) -> UpdateResult:
        usable = [obs_list[i] for i in good]
        if usable and (self.cfg.ground_prior or len(usable) >= 2):
            try:
                self.initialise_from_observation(usable)
            except DegenerateGeometry as exc:
                rejected = rejected + [Rejection(i, exc.reason, "initialisation failed") for i in good]
                return UpdateResult(t_s, (), tuple(sorted(rejected, key=lambda r: r.index)))
            self.predict(t_s)  # initialised at the latest observation time (<= t_s)
            return UpdateResult(t_s, tuple(good), tuple(rejected), {}, True, False)
        why = "one detection gives no range without the ground prior"
        rejected = rejected + [Rejection(i, REASON_NOT_INITIALISED, why) for i in good]
        return UpdateResult(t_s, (), tuple(sorted(rejected, key=lambda r: r.index)))

    def _update_group(self, group: list[CameraObservation], indices: list[int]
                      ) -> tuple[list[int], list[Rejection], dict[int, float]]:
        """One stacked UKF update at the current time (all ``group`` observations taken now), gated
        camera by camera (:func:`~swarm_ctl.estimation.camera_update.gate_group`)."""
        ukf = self._ukf
        # sigma points of (x, P), shape (2n + 1, n); predict() already computed them
        sigmas = ukf.sigmas_f if self._sigmas_fresh else ukf.points_fn.sigma_points(ukf.x, ukf.P)
        g = gate_group(sigmas, ukf.x, group, indices, self.cfg, self.camera, self._det_offset_ned,
                       self._wm, self._wc)
        if not g.rows:
            return g.accepted, g.rejected, g.d2
        if self._imm_x is not None:
            self._imm_update(g.cams, g.rows, g.z, g.r_var)
            return g.accepted, g.rejected, g.d2
        y, S, Pxz, r = g.y, g.S, g.Pxz, g.rows
        if len(r) != len(y):  # only the rows that passed the gate
            y, S, Pxz = y[r], S[np.ix_(r, r)], Pxz[:, r]
        posterior = kalman_update(ukf.x, ukf.P, y, S, Pxz)  # K = P_xz S⁻¹;  x⁺ = x + K y;  P⁺ = P − K S Kᵀ
        if posterior is None:  # S not positive definite (cannot happen with R > 0 unless round-off): skip
            log.warning("innovation covariance not positive definite; update skipped")
            return [], g.rejected + [Rejection(i, REASON_GATED, "singular S") for i in g.accepted], g.d2
        ukf.x, ukf.P = posterior
        self._sigmas_fresh = False
        return g.accepted, g.rejected, g.d2

    def _imm_update(self, cams: list[CameraObservation], keep_rows: list[int], z: np.ndarray,
                    r_var: np.ndarray) -> None:
        """Each model's own stacked update on the rows that passed the gate; μ from the likelihoods."""
        def measure(sig: np.ndarray) -> np.ndarray:
            uv = project_sigma_points(sig, cams, self._det_offset_ned, self.camera)[0] if cams else ()
            return measurement_sigmas(uv, sig, self.cfg.ground_prior)

        self._imm_x, self._imm_P, self._imm_mu = update_models(
            self._imm_x, self._imm_P, self._imm_mu, self._ukf.points_fn.sigma_points, measure, z, r_var,
            keep_rows, self._wm, self._wc)
        self._ukf.x, self._ukf.P = combine(self._imm_x, self._imm_P, self._imm_mu)
        self._sigmas_fresh = False

    # --- fusion -------------------------------------------------------------------------------
    def fuse(self, other: TargetEstimate) -> float:
        """Fuse a neighbour's shared estimate by covariance intersection; returns ω.

        The older of the two is first propagated with :func:`kinematic_predict` to the newer time
        (the local filter is advanced with :meth:`predict` if the neighbour's estimate is newer).  A
        [p, v] estimate fuses into a [p, v, a] filter on that block
        (:func:`partial_covariance_intersection`). With 'imm' each model fuses it (their probabilities
        unchanged) and ω is the probability-weighted mean of the models' ω.
        """
        self._require_initialised("fuse")
        if not isinstance(other, TargetEstimate):
            raise EstimatorError(f"fuse() needs a TargetEstimate, got {type(other).__name__}")
        w = self._fuse(other)
        self._record((), other)
        return w

    def _fuse(self, other: TargetEstimate) -> float:
        mean, cov = other.mean, other.cov
        if other.t_s > self._t_s:
            self.predict(other.t_s)
        elif other.t_s < self._t_s:
            mean, cov = kinematic_predict(mean, cov, self._t_s - other.t_s, self.cfg)
        if np.shape(mean) == (self.dim_x,):
            intersect = covariance_intersection
        elif np.shape(mean) == (DIM_X,):
            intersect = partial_covariance_intersection
        else:
            raise EstimatorError(f"fuse() needs a (6,) or ({self.dim_x},) estimate, got {np.shape(mean)}")
        if self._imm_x is None:
            self._ukf.x, self._ukf.P, w = intersect(self._ukf.x, self._ukf.P, mean, cov)
        else:
            # each model takes the estimate on its own: collapsing them to the fused mixture would give
            # the smooth model the mixture's covariance (its spread of means included) at every fusion
            fused = [intersect(self._imm_x[j], self._imm_P[j], mean, cov) for j in range(len(self._imm_x))]
            self._imm_x = np.stack([f[0] for f in fused])
            self._imm_P = np.stack([f[1] for f in fused])
            self._ukf.x, self._ukf.P = combine(self._imm_x, self._imm_P, self._imm_mu)
            w = float(self._imm_mu @ np.array([f[2] for f in fused]))
        self._sigmas_fresh = False
        return w

"""Target estimation: a UKF on pixel detections and decentralised fusion of neighbours' estimates.

* :mod:`~swarm_ctl.estimation.target_ukf`  — :class:`TargetUKF`, the filter the agent holds (filterpy
  UKF: predict, screen / group / stack / gate the detections, fuse, initialise, re-initialise).
* :mod:`~swarm_ctl.estimation.sigma_points` — filterpy's UKF vectorised for a linear model: sigma points
  in one matrix product, the LAPACK Cholesky factor they need.
* :mod:`~swarm_ctl.estimation.imm`         — the interacting-multiple-model equations (mixing, mode
  probabilities) that :class:`TargetUKF` runs with ``motion_model: imm``.
* :mod:`~swarm_ctl.estimation.motion`      — motion models: CV and CA ``F(Δt)``, ``Q(Δt)``, linear
  prediction (:func:`kinematic_predict`); a new motion model goes here.
* :mod:`~swarm_ctl.estimation.observation` — :class:`CameraObservation`, the camera measurement function,
  detection rays (own and neighbours'), box centre -> ground point, position from detections alone.
* :mod:`~swarm_ctl.estimation.fusion`      — the stacked cross-camera update (innovation, per-camera
  Mahalanobis gate, Kalman step) and covariance intersection of neighbours' estimates.
* :mod:`~swarm_ctl.estimation.results`     — :class:`TargetEstimate`, :class:`UpdateResult`,
  :class:`Rejection` and the rejection reason tags.
* :mod:`~swarm_ctl.estimation.checks`      — input checks (vector, covariance) shared by the above.
"""

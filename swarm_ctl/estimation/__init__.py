"""Target estimation (UKF on filterpy) and decentralised fusion (covariance intersection)."""

from swarm_ctl.estimation.target_ukf import (
    CameraObservation,
    Rejection,
    TargetEstimate,
    TargetUKF,
    UpdateResult,
    covariance_intersection,
    cv_predict,
    ground_point_pixel,
    kinematic_predict,
    partial_covariance_intersection,
    ray_observation,
)

__all__ = [
    "CameraObservation",
    "Rejection",
    "TargetEstimate",
    "TargetUKF",
    "UpdateResult",
    "covariance_intersection",
    "cv_predict",
    "ground_point_pixel",
    "kinematic_predict",
    "partial_covariance_intersection",
    "ray_observation",
]

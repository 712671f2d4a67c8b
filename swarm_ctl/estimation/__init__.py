"""Target estimation (UKF on filterpy)."""

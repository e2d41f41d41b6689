"""Model parameters identified from measurements (numpy only; no rclpy)."""

from lagrange_dynamics.identification.gravity import (GravityFit, first_moments, fit_device_gravity, fit_gravity,
                                                      gravity_regressor, with_first_moments)

__all__ = ["GravityFit", "first_moments", "fit_device_gravity", "fit_gravity", "gravity_regressor",
           "with_first_moments"]

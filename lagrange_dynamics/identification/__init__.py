"""Model parameters identified from measurements (numpy and scipy; no rclpy)."""

from lagrange_dynamics.identification.base_parameters import BaseParameters, base_parameters
from lagrange_dynamics.identification.dynamic import DynamicFit, fit_dynamics, physically_consistent
from lagrange_dynamics.identification.gravity import (GravityFit, first_moments, fit_device_gravity, fit_gravity,
                                                      gravity_regressor, with_first_moments)

__all__ = ["BaseParameters", "DynamicFit", "GravityFit", "base_parameters", "first_moments", "fit_device_gravity",
           "fit_dynamics", "fit_gravity", "gravity_regressor", "physically_consistent", "with_first_moments"]

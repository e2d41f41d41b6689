"""The feedforward cycle without ROS: trajectory sampling, modes, watchdogs, clamping."""

from lagrange_dynamics.feedforward.controller import (STATE_SOURCES, ActiveTrajectory, CycleOutput,
                                                      FeedforwardController, Level)
from lagrange_dynamics.feedforward.stats import CycleTimes
from lagrange_dynamics.feedforward.trajectory import Setpoint, Trajectory

__all__ = ["STATE_SOURCES", "ActiveTrajectory", "CycleOutput", "CycleTimes", "FeedforwardController",
           "Level", "Setpoint", "Trajectory"]

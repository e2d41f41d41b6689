"""The feedforward cycle without ROS: setpoints, the cycle policy (limits, staleness, modes, finite
output, scale, clamp), watchdogs and cycle statistics."""

from lagrange_dynamics.feedforward.controller import CycleOutput, FeedforwardController, Level
from lagrange_dynamics.feedforward.policy import STATE_SOURCES, CyclePolicy
from lagrange_dynamics.feedforward.setpoints import ActiveTrajectory, SetpointStore
from lagrange_dynamics.feedforward.stats import CycleTimes
from lagrange_dynamics.feedforward.trajectory import Setpoint, Trajectory

__all__ = ["STATE_SOURCES", "ActiveTrajectory", "CycleOutput", "CyclePolicy", "CycleTimes", "FeedforwardController",
           "Level", "SetpointStore", "Setpoint", "Trajectory"]

"""The one rule every setting of the cycle is checked by: a real number in a closed (or half-open)
range, never NaN or ±inf, named in the error. Every setting of a parameter set is checked by it
before any is applied (:meth:`~lagrange_dynamics.feedforward.FeedforwardController.set_parameters`),
by the node, replay and the command-line tools alike, so that none can fail later, half-applied, where
a value becomes a deadline in integer nanoseconds (``int(inf * 1e9)`` raises OverflowError).

Each run-time setting's range lives once, in :data:`SETTING_RANGES`: the library checks it
(:func:`check_setting`) and the node declares it as its parameter descriptor's
``floating_point_range`` (so a value the descriptor allows is one the library takes, and the other
way round, whether it comes as a ROS parameter, in replay, or from a tool's command line).
"""

from __future__ import annotations

import math
import numbers
from typing import NamedTuple

__all__ = ["EDGE_REL_TOL", "SETTING_RANGES", "SettingRange", "check_number", "check_setting", "check_settings_given"]


def check_number(name: str, value: object, low: float, high: float, *, low_open: bool = False,
                 unit: str = "") -> float:
    """``value`` as a float if it is a real number (not a bool) in [low, high] (``low_open``: (low, high]),
    else ValueError naming ``name``, the rule and the value. NaN and ±inf are never in range: every
    setting of the cycle is checked by this one rule, before any is applied."""
    unit = f" {unit}" if unit else ""
    rule = f"in {'(' if low_open else '['}{low:g}, {high:g}]{unit}"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name}: must be a number {rule}, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or not (low < v if low_open else low <= v) or not v <= high:
        raise ValueError(f"{name}: must be {rule}, got {value!r}")
    return v


class SettingRange(NamedTuple):
    """A run-time setting's closed range [low, high] and its unit."""

    low: float
    high: float
    unit: str = ""


SETTING_RANGES: dict[str, SettingRange] = {
    "setpoint_timeout": SettingRange(1e-4, 3600.0, "s"),
    "state_timeout": SettingRange(1e-4, 3600.0, "s"),
    "torque_scale": SettingRange(0.0, 2.0),
    "limit_margin": SettingRange(0.0, 1.0),
    "compensation_gravity": SettingRange(0.0, 1.0),
    "compensation_friction": SettingRange(0.0, 1.0),
    "compensation_coriolis": SettingRange(0.0, 1.0),
    "compensation_inertia": SettingRange(0.0, 1.0),
    "friction_band": SettingRange(1e-6, 10.0, "rad/s | m/s"),
    "acceleration_cutoff_hz": SettingRange(0.1, 1000.0, "Hz"),
    "wrench_timeout": SettingRange(1e-3, 60.0, "s"),
    "force_feedback_scale": SettingRange(0.0, 2.0),
    # finite bounds: an infinite one would let any finite wrench through, however absurd
    "max_wrench_force": SettingRange(1e-3, 1e4, "N"),
    "max_wrench_torque": SettingRange(1e-3, 1e4, "N m"),
}
"""Every numeric run-time setting of the cycle (its ROS parameter name) → its range."""


EDGE_REL_TOL = 1e-6
"""A value this close (relative) to a range's edge is in it: rclpy's ``Node.PARAM_REL_TOL``, by which
a descriptor's ``floating_point_range`` takes edge values (so both take the same values)."""


def check_setting(name: str, value: object) -> float:
    """``value`` as a float if it is in the range :data:`SETTING_RANGES` gives setting ``name`` (an
    edge within EDGE_REL_TOL included, as rclpy's descriptors), else ValueError naming it (:func:`check_number`)."""
    low, high, unit = SETTING_RANGES[name]
    if isinstance(value, numbers.Real) and not isinstance(value, bool) and (
            math.isclose(value, low, rel_tol=EDGE_REL_TOL) or math.isclose(value, high, rel_tol=EDGE_REL_TOL)):
        return float(value)
    return check_number(name, value, low, high, unit=unit)


def check_settings_given(**values: object) -> None:
    """:func:`check_setting` of each named value that is not None (None: not being changed); raises
    ValueError naming the first invalid one, in the order given."""
    for name, value in values.items():
        if value is not None:
            check_setting(name, value)

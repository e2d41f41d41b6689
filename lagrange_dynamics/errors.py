"""Exceptions of lagrange_dynamics: one root, one subclass per kind of failure."""

__all__ = ["LagrangeError", "ModelError", "RecordingError", "ReplayError", "SetpointLimitError", "StateError"]


class LagrangeError(Exception):
    """Root of every error this package raises on purpose."""


class ModelError(LagrangeError):
    """A device/arm/link description is invalid; the message names file, arm, link and field."""


class StateError(LagrangeError):
    """A joint state has the wrong shape, non-finite values or unknown joints."""


class SetpointLimitError(StateError):
    """A setpoint outside the model's limits (widened by limit_margin): a trajectory point, or a value
    the sampler reaches between points (a segment). The message names the point or segment, the
    joint, the value and the limit; ``at_s``: where in the trajectory [s from its start], when known.
    A rule that protects the motors: the node reports it as ERROR."""

    def __init__(self, message: str, at_s: float | None = None) -> None:
        super().__init__(message)
        self.at_s = at_s


class RecordingError(LagrangeError):
    """An MCAP log cannot be written or a schema cannot be built."""


class ReplayError(LagrangeError):
    """A bag cannot be replayed: missing, unreadable, truncated, or without the needed topics/joints."""

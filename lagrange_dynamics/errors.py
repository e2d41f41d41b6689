"""Exceptions of lagrange_dynamics: one root, one subclass per kind of failure."""

__all__ = ["LagrangeError", "ModelError", "RecordingError", "ReplayError", "StateError"]


class LagrangeError(Exception):
    """Root of every error this package raises on purpose."""


class ModelError(LagrangeError):
    """A device/arm/link description is invalid; the message names file, arm, link and field."""


class StateError(LagrangeError):
    """A joint state has the wrong shape, non-finite values or unknown joints."""


class RecordingError(LagrangeError):
    """An MCAP log cannot be written or a schema cannot be built."""


class ReplayError(LagrangeError):
    """A bag cannot be replayed: missing, unreadable, truncated, or without the needed topics/joints."""

"""The model's friction, one rule for every form of the dynamics: viscous q̇ + coulomb · s(q̇).

s is the Coulomb term's shape: sign(q̇), or, where a joint's ``coulomb_velocity`` v > 0 (a drive
whose friction turns over smoothly through zero velocity, as real gearboxes do), tanh(q̇ / v).
Used by the Lagrangian form (``lagrange.py``), the regressor (its Coulomb column is s), the
compensation's model friction, and written out by the generated code and the C kernel with the
same formula (``rnea_codegen.py``, ``_rnea.c``; tested equal). Units: q̇ [rad/s | m/s], v as q̇,
coefficients [N m s/rad | N s/m] and [N m | N].
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["coulomb_shape", "coulomb_shape_of", "friction_torque"]


def coulomb_shape(qd: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """s(q̇) (module docstring): qd (..., n), velocity (n,) [0: sign]; same shape as qd."""
    qd = np.asarray(qd, float)
    velocity = np.asarray(velocity, float)
    smooth = velocity > 0.0
    if not smooth.any():
        return np.sign(qd)
    return np.where(smooth, np.tanh(qd / np.where(smooth, velocity, 1.0)), np.sign(qd))


def coulomb_shape_of(x: float, velocity: float) -> float:
    """s(q̇) of one joint on Python floats (the per-cycle forms)."""
    if velocity > 0.0:
        return math.tanh(x / velocity)
    return float((x > 0.0) - (x < 0.0))


def friction_torque(qd: np.ndarray, viscous: np.ndarray, coulomb: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """viscous q̇ + coulomb s(q̇): (..., n) [N m | N]."""
    return np.asarray(viscous) * qd + np.asarray(coulomb) * coulomb_shape(qd, velocity)

"""The Coulomb friction's shape per joint, chosen by the error on data the fit did not see.

A drive's Coulomb friction turns over through zero velocity more or less sharply: the model's
``coulomb_velocity`` v gives coulomb · tanh(q̇ / v), v = 0 the sign (:mod:`lagrange_dynamics.dynamics.friction`).
v is not linear in the torque, so it is not fitted with the base parameters: each candidate is
tried with every joint at it (one fit each, :func:`~.dynamic.fit_dynamics`), each joint takes
the candidate whose fit predicts that joint's torques on data it did not see best (each joint's Coulomb term
acts on its own row, so the choices hardly interact), and the caller fits once more with the
chosen widths. The choice must not see the data that then judge the fit: the identify tool
chooses on the last quarter of the training samples (:func:`choice_split`), fitted on the rest,
and reports the held-out figures of the final fit apart. Arrays as in :func:`~.dynamic.fit_dynamics`: q, q̇, q̈, τ (N, n).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Sequence

import numpy as np

from lagrange_dynamics.model import ArmSpec

__all__ = ["CoulombChoice", "choice_split", "choose_coulomb_velocities", "with_coulomb_velocities"]


@dataclass
class CoulombChoice:
    """candidates (K,) [rad/s | m/s]; held_out_rms (K, n) [N m | N] of each candidate's fit; chosen (n,)."""

    candidates: np.ndarray
    held_out_rms: np.ndarray
    chosen: np.ndarray


def with_coulomb_velocities(spec: ArmSpec, velocities: Sequence[float]) -> ArmSpec:
    """``spec`` with each joint's ``coulomb_velocity`` (n,) set."""
    return replace(spec, links=tuple(replace(link, coulomb_velocity=float(v)) for link, v in zip(spec.links, velocities)))


def choice_split(data: tuple, guard: int, share: float = 0.25) -> tuple[tuple, tuple]:
    """``data`` (q, q̇, q̈, τ), each (N, n) in time order, as (fit on, choose on): the last ``share``
    held out for the choice, ``guard`` samples (a filter's reach) dropped on each side of the cut;
    the caller's own held-out data stay unseen by the choice."""
    count = data[0].shape[0]
    cut = int(round((1.0 - share) * count))
    return tuple(x[:max(cut - guard, 1)] for x in data), tuple(x[min(cut + guard, count - 1):] for x in data)


def choose_coulomb_velocities(spec: ArmSpec, candidates: Sequence[float], training: tuple, held_out: tuple,
                              fit: Callable) -> CoulombChoice:
    """Per joint, the candidate width whose fit predicts the held-out torques best (module docstring).

    Args:
        training, held_out: (q, q̇, q̈, τ), each (N, n) and (M, n). fit: ``fit(spec, q, q̇, q̈, τ)`` →
            a DynamicFit (the caller's options: offsets, correlated samples).
    """
    from lagrange_dynamics.dynamics.chain import Chain
    vq, vqd, vqdd, vtau = held_out
    rms = []
    for v in candidates:
        result = fit(with_coulomb_velocities(spec, [v] * len(spec.links)), *training)
        predicted = Chain(result.spec).inverse_dynamics(vq, vqd, vqdd) + result.offsets
        rms.append(np.sqrt(((predicted - vtau) ** 2).mean(axis=0)))
    table = np.asarray(rms)
    candidates = np.asarray(candidates, float)
    return CoulombChoice(candidates, table, candidates[np.argmin(table, axis=0)])

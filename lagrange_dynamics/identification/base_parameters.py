"""Base parameters: the combinations of an arm's dynamic parameters that its torques can show.

The joint-torque regressor Y (:mod:`lagrange_dynamics.dynamics.regressor`) has fewer independent
columns than parameters on any arm (a first link's mass never shows; a link's inertia about its
own axis only in sums with the next ones, …). Numerically, as Gautier's method: stack Y over many
random states (W, (N n, p)), QR with column pivoting (scipy.linalg.qr) gives the rank r, the
independent columns B (r) and the dependent ones D; with R = [R₁₁ R₁₂] the combinations are

    β = π_B + K π_D,   K = R₁₁⁻¹ R₁₂ (r, p − r),   P = Y_B β,

and every β is named by the parameters it sums (:attr:`BaseParameters.names`). The geometry
fixes B and K; the masses and inertias only β. numpy and scipy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import qr

from lagrange_dynamics.dynamics.regressor import parameter_names, regressor
from lagrange_dynamics.model import ArmSpec

__all__ = ["BaseParameters", "base_parameters"]


@dataclass(frozen=True)
class BaseParameters:
    """An arm's base parameters.

    Attributes:
        independent: (r,) the columns of Y kept (B), in order. dependent: (p − r,) the others (D).
        combination: (r, p − r) K: β = π_B + K π_D. names: (r,) each β as the sum it is.
        rank_tolerance: the relative |R_kk| below which a column counted as dependent.
    """

    independent: np.ndarray
    dependent: np.ndarray
    combination: np.ndarray
    names: list[str]
    rank_tolerance: float

    @property
    def count(self) -> int:
        return int(self.independent.size)

    def of(self, pi: np.ndarray) -> np.ndarray:
        """β (r,) of the full parameters π (p,)."""
        pi = np.asarray(pi, float)
        return pi[self.independent] + self.combination @ pi[self.dependent]

    def regressor(self, y: np.ndarray) -> np.ndarray:
        """Y_B: the independent columns of Y (…, p) → (…, r)."""
        return np.asarray(y)[..., self.independent]


def _describe(name: str, dependent: list[str], weights: np.ndarray, tolerance: float) -> str:
    terms = [name] + [f"{'+' if w > 0 else '-'} {'' if abs(abs(w) - 1.0) < tolerance else f'{abs(w):.4g} '}{other}"
                      for other, w in zip(dependent, weights) if abs(w) > tolerance]
    return " ".join(terms)


def base_parameters(spec: ArmSpec, states: int = 400, seed: int = 0, rank_tolerance: float = 1e-9,
                    speed: float = 2.0) -> BaseParameters:
    """The base parameters of ``spec`` from Y stacked over ``states`` random states (positions
    uniform in the position limits where finite, else ±π rad | ±0.5 m; velocities and
    accelerations ±``speed``), each column scaled to unit norm before the pivoted QR."""
    rng = np.random.default_rng(seed)
    n = len(spec.links)
    lower = np.array([link.position_limits[0] if np.isfinite(link.position_limits[0]) else
                      (-np.pi if link.type == "revolute" else -0.5) for link in spec.links])
    upper = np.array([link.position_limits[1] if np.isfinite(link.position_limits[1]) else
                      (np.pi if link.type == "revolute" else 0.5) for link in spec.links])
    q = lower + (upper - lower) * rng.random((states, n))
    qd, qdd = rng.uniform(-speed, speed, (2, states, n))
    w = regressor(spec, q, qd, qdd).reshape(states * n, -1)
    norms = np.linalg.norm(w, axis=0)
    used = norms > rank_tolerance * norms.max()  # columns that never act (a first link's mass) are dependent
    scale = np.where(used, norms, 1.0)
    _, r, pivots = qr(w / scale, mode="economic", pivoting=True)
    diagonal = np.abs(np.diag(r))
    rank = int((diagonal > rank_tolerance * diagonal[0]).sum())
    independent, dependent = pivots[:rank], pivots[rank:]
    # β = π_B + K π_D in the scaled columns, brought back to the parameters' own units
    k_scaled = np.linalg.solve(r[:rank, :rank], r[:rank, rank:])
    combination = k_scaled * scale[dependent][None, :] / scale[independent][:, None]
    order = np.argsort(independent)  # the base parameters in the regressor's column order
    independent, combination = independent[order], combination[order]
    names_all = parameter_names(spec)
    dependent_names = [names_all[k] for k in dependent]
    names = [_describe(names_all[b], dependent_names, combination[i], 1e-9) for i, b in enumerate(independent)]
    return BaseParameters(independent, dependent, combination, names, rank_tolerance)

"""An arm's dynamic parameters identified from motion with measured torques.

P = Y(q, q̇, q̈) π (:mod:`lagrange_dynamics.dynamics.regressor`), so over N samples the stacked
system W β = τ in the base parameters β (:mod:`.base_parameters`) is solved by weighted least
squares, as Gautier and Khalil do: an ordinary solution first, then each joint's rows weighted by
1/σ_j, σ_j its residual's standard deviation, and solved again. The standard error of each β is
σ̂ √((WᵀW)⁻¹)_kk of the weighted system, times √c where the samples are not independent: data
low-passed at f_c and sampled at f_s (c = f_s / (2 f_c), the samples per independent one, as
Gautier's decimation after filtering keeps), else the errors would be √c too small; its
condition number is reported. The stacked regressor
is never held whole (an hour at 1 kHz of a 6-joint arm would be 12 GB): it is built
``CHUNK`` samples at a time and folded, per joint, into the triangular factor R_j of the QR of
[W_j | τ_j] (Householder, numpy ``qr``): every residual and Gram matrix the fit needs is a
quadratic form of these (‖[W_j τ_j] [β; −1]‖ = ‖R_j [β; −1]‖), so the solution is that of the
whole system, with the conditioning of QR rather than of the normal equations.

Back to a model. β fixes only combinations; the full π is the one closest to the prior model's
(in the parameters' own units) with those combinations: π = π₀ + A⁺ (β − A π₀), A = [E | K]
over (B, D). A rigid body needs a positive definite pseudo-inertia J = [[Σ, h], [hᵀ, m]]
(Σ = ½ tr(I) E − I, h = m c; Wensing et al. 2017): positive mass, and principal moments that
satisfy the triangle inequality. Where that π has a link without, the fit is solved again over
physically consistent parameters only — each link's J = U Uᵀ with U upper triangular and a
positive (exponential) diagonal (the log-Cholesky parametrisation, Rucker and Wensing 2022) —
minimising the same weighted residual plus a small pull towards the prior, from the prior, with
scipy.optimize.least_squares: the nearest consistent solution in that sense (``consistency``
says which way was taken). numpy and scipy only.

Torque offsets (``offsets=True``): a constant o_j per joint, as torque sensors and current-based
estimates have, fitted with the rest — n more columns, 1 on joint j's rows — so that the measured
τ = Y π + o. They are a calibration of the measurement, not a term of the model: the feedforward
never adds them (the motor must produce Y π), the identified model predicts τ − o, and the
figures of the fit (``rms_after``) are those of Y π + o against the measured τ.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from lagrange_dynamics.dynamics.regressor import parameters, regressor, with_inertial_parameters
from lagrange_dynamics.errors import LagrangeError
from lagrange_dynamics.identification.base_parameters import BaseParameters, base_parameters
from lagrange_dynamics.model import ArmSpec

__all__ = ["DynamicFit", "fit_dynamics", "pseudo_inertia", "physically_consistent"]

_UPPER = ((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2))
#: the consistent fit's budget of residual evaluations (the Jacobian is analytic: _unpack_jacobian;
#: with a finite-difference one, on the master arm with noisy data the cost was within 3 % of its
#: value after 3,000, 5 s against 60 s)
MAX_EVALUATIONS = 300
#: a solve that used its whole budget counts as converged when its best cost fell by less than this
#: share over the last fifth of its evaluations (scipy's own tolerances are rarely met along the
#: badly scaled directions of a log-Cholesky fit; a few poor samples still creep 0.6 % there)
SETTLED_FALL = 1e-3
#: samples per regressor block folded into the per-joint QR factors (about 70 MB of regressor on a 6-joint arm)
CHUNK = 20_000


def pseudo_inertia(pi_link: np.ndarray) -> np.ndarray:
    """J (4, 4) of one link's π (10,) (module docstring)."""
    m, h, about = pi_link[0], pi_link[1:4], np.zeros((3, 3))
    for value, (a, b) in zip(pi_link[4:], _UPPER):
        about[a, b] = about[b, a] = value
    sigma = 0.5 * np.trace(about) * np.eye(3) - about
    return np.block([[sigma, h[:, None]], [h[None, :], np.array([[m]])]])


def _from_pseudo_inertia(j: np.ndarray) -> np.ndarray:
    sigma, h, m = j[:3, :3], j[:3, 3], j[3, 3]
    about = np.trace(sigma) * np.eye(3) - sigma
    return np.array([m, *h, *(about[a, b] for a, b in _UPPER)])


def physically_consistent(pi: np.ndarray, n: int, tolerance: float = 1e-9) -> list[int]:
    """The links (indices) whose π is not a rigid body's: J not positive semi-definite (an
    eigenvalue below −``tolerance`` × its largest; point masses and rods are semi-definite)."""
    inertial = np.asarray(pi, float)[:10 * n].reshape(n, 10)
    bad = []
    for i, row in enumerate(inertial):
        values = np.linalg.eigvalsh(pseudo_inertia(row))
        if not (row[0] > 0 and values.min() >= -tolerance * max(values.max(), 1e-300)):
            bad.append(i)
    return bad


@dataclass
class DynamicFit:
    """The result of :func:`fit_dynamics`.

    Attributes:
        spec: the arm with the identified parameters. base: its base parameters (names, K).
        beta, beta_prior: (r,) the identified model's and the prior's base parameters; beta_ls (r,)
            the weighted least-squares solution, standard_error (r,) its standard errors (β = β_ls
            unless the consistent solution had to be found).
        pi: (12 n,) the full parameters written back. condition: of the weighted stacked regressor.
        sigma: (n,) each joint's residual standard deviation [N m | N] (the weights' inverse).
        rms_before, rms_after: (n,) RMS torque error of the prior and identified model on the data.
        consistency: ``"plain"`` (the least-squares solution is physical) or ``"constrained"``.
        converged: False where the constrained solve stopped without converging: the solver failed,
            or its budget of MAX_EVALUATIONS ran out with the cost still falling (more than
            SETTLED_FALL over the last fifth of the evaluations); a note says which, with the figure.
        offsets, offset_standard_error: (n,) the fitted torque offsets and their standard errors
            [N m | N] (zeros without ``offsets``; module docstring).
    """

    spec: ArmSpec
    base: BaseParameters
    beta: np.ndarray
    beta_prior: np.ndarray
    standard_error: np.ndarray
    pi: np.ndarray
    condition: float
    sigma: np.ndarray
    rms_before: np.ndarray
    rms_after: np.ndarray
    consistency: str
    beta_ls: np.ndarray = None
    samples: int = 0
    notes: list[str] = field(default_factory=list)
    converged: bool = True
    offsets: np.ndarray = None
    offset_standard_error: np.ndarray = None


def _with_parameters(spec: ArmSpec, pi: np.ndarray) -> ArmSpec:
    from dataclasses import replace
    n = len(spec.links)
    arm = with_inertial_parameters(spec, pi[:10 * n])
    return replace(arm, links=tuple(replace(link, viscous_friction=float(v), coulomb_friction=float(c))
                                    for link, v, c in zip(arm.links, pi[10 * n:11 * n], pi[11 * n:])))


def fit_dynamics(spec: ArmSpec, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, tau: np.ndarray,
                 base: BaseParameters | None = None, prior_weight: float = 1e-8,
                 progress: Callable[[int], None] | None = None, offsets: bool = False,
                 correlated_samples: float = 1.0) -> DynamicFit:
    """Identify ``spec``'s parameters from N samples: q, q̇, q̈, τ (N, n) [rad, rad/s, rad/s², N m | m …, N].

    Args:
        base: the arm's base parameters (default :func:`~.base_parameters.base_parameters` of ``spec``).
        prior_weight: the pull towards the prior in the constrained fit, relative (module docstring).
        progress: called with the number of samples folded in so far, after each block (a bar), or None.
        offsets: fit a constant torque offset per joint too (module docstring).
        correlated_samples: consecutive samples that count as one independent one, c ≥ 1 (the
            standard errors; module docstring): f_s / (2 f_c) for data low-passed at f_c.
    """
    n = len(spec.links)
    base = base or base_parameters(spec)
    tau = np.asarray(tau, float)
    samples, r_model = tau.shape[0], base.count
    r = r_model + (n if offsets else 0)  # the unknowns: base parameters, then the offsets
    factors = _joint_factors(spec, base, q, qd, qdd, tau, progress, offsets)  # (n, ≤ r + 1, r + 1)
    pi0 = parameters(spec)
    beta0 = np.concatenate([base.of(pi0), np.zeros(r - r_model)])

    def squared_residuals(beta: np.ndarray) -> np.ndarray:  # (n,): Σ_k (τ_kj − W_kj β)²
        return ((factors @ np.append(beta, -1.0)) ** 2).sum(axis=1)

    def solve(blocks: np.ndarray) -> np.ndarray:  # least squares over the stacked factors: that of every sample
        stacked = blocks.reshape(-1, r + 1)
        return np.linalg.lstsq(stacked[:, :r], stacked[:, r], rcond=None)[0]

    beta_ols = solve(factors)
    dof = max(samples - r / n, 1.0)
    sigma = np.maximum(np.sqrt(squared_residuals(beta_ols) / dof), 1e-12 * max(1.0, np.abs(tau).max()))
    weighted_blocks = factors / sigma[:, None, None]  # joint j's rows weighted by 1/σ_j
    weighted_aug = weighted_blocks.reshape(-1, r + 1)
    weighted = weighted_aug[:, :r]  # the same Gram matrix as the whole weighted regressor
    beta = solve(weighted_blocks)
    fitted = weighted_aug @ np.append(beta, -1.0)
    scale = float(np.sqrt((fitted ** 2).sum() / max(samples * n - r, 1)))
    singular = np.linalg.svd(weighted, compute_uv=False)
    condition = float(singular[0] / singular[-1]) if singular[-1] > 0 else float("inf")
    covariance = np.linalg.pinv(weighted.T @ weighted) * scale ** 2 * max(float(correlated_samples), 1.0)
    standard_error = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
    # back to the full parameters, closest to the prior
    p = pi0.size
    a = np.zeros((base.count, p))
    a[np.arange(base.count), base.independent] = 1.0
    a[:, base.dependent] = base.combination
    beta_ls = beta.copy()
    pi = _lift(a, beta[:r_model], pi0)
    consistency, converged = "plain", True
    bad = physically_consistent(pi, n)
    notes = []
    if bad or np.any(pi[10 * n:] < 0):
        consistency = "constrained"
        notes.append("the least-squares solution is not a rigid body for links "
                     f"{[spec.links[i].joint for i in bad]}" + (" or has negative friction" if np.any(pi[10 * n:] < 0) else "")
                     + ": solved again over physically consistent parameters (log-Cholesky)")
        pi, offset_values, result = _constrained(spec, base, weighted, beta, pi0, prior_weight)
        if not (np.isfinite(pi).all() and np.isfinite(offset_values).all()):
            raise LagrangeError("the physically consistent fit diverged (non-finite parameters): the data do not "
                                "determine a rigid-body model (see the condition number); nothing to write")
        beta = np.concatenate([base.of(pi), offset_values])
        fall = result.recent_fall
        if result.status < 0 or (result.status == 0 and not fall < SETTLED_FALL):
            converged = False  # < 0: the solver failed; 0: the budget ran out while the cost still fell
            notes.append(f"the physically consistent fit did not converge ({result.message.rstrip('.')}; "
                         f"{result.nfev} evaluations of at most {MAX_EVALUATIONS}, the cost still falling "
                         f"{fall * 100:.2g} % over the last fifth of them): its parameters are the best found, "
                         "judge them by the held-out error")
        elif result.status == 0:
            notes.append(f"the physically consistent fit used its {MAX_EVALUATIONS} evaluations with the cost "
                         f"settled ({fall * 100:.2g} % fall over the last fifth of them, under "
                         f"{SETTLED_FALL * 100:g} %): taken as converged")
    identified = _with_parameters(spec, pi)
    rms_before = np.sqrt(squared_residuals(beta0) / samples)
    rms_after = np.sqrt(squared_residuals(beta) / samples)
    return DynamicFit(identified, base, beta[:r_model], beta0[:r_model], standard_error[:r_model], pi, condition, sigma,
                      rms_before, rms_after, consistency, beta_ls[:r_model], samples, notes, converged,
                      beta[r_model:] if offsets else np.zeros(n), standard_error[r_model:] if offsets else np.zeros(n))


def _joint_factors(spec: ArmSpec, base: BaseParameters, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray,
                   tau: np.ndarray, progress: Callable[[int], None] | None, offsets: bool = False) -> np.ndarray:
    """Per joint j, R_j of the QR of [W_j | τ_j] over every sample (module docstring): (n, m, r + 1),
    m = min(N, r + 1), built ``CHUNK`` samples at a time; with ``offsets``, W_j has n more columns
    (the offsets': 1 in column j)."""
    n = len(spec.links)
    r = base.count + (n if offsets else 0)
    factors = np.zeros((n, 0, r + 1))
    for start in range(0, tau.shape[0], CHUNK):
        part = slice(start, start + CHUNK)
        y = base.regressor(regressor(spec, q[part], qd[part], qdd[part]))  # (C, n, r)
        if offsets:
            y = np.concatenate([y, np.broadcast_to(np.eye(n), (y.shape[0], n, n))], axis=2)
        block = np.concatenate([y, tau[part, :, None]], axis=2).transpose(1, 0, 2)  # (n, C, r + 1)
        factors = np.linalg.qr(np.concatenate([factors, block], axis=1), mode="r")
        if progress is not None:
            progress(min(start + CHUNK, tau.shape[0]))
    return factors


def _lift(a: np.ndarray, beta: np.ndarray, pi0: np.ndarray) -> np.ndarray:
    """The π with A π = β nearest π₀ relative to each parameter's size (a change in proportion to
    it: a small inertia is not handed a large share of a combination)."""
    scale = np.maximum(np.abs(pi0), 1e-3 * max(np.abs(pi0).max(), 1e-12))
    return pi0 + scale * (np.linalg.pinv(a * scale) @ (beta - a @ pi0))


def _constrained(spec: ArmSpec, base: BaseParameters, weighted: np.ndarray, beta: np.ndarray,
                 pi0: np.ndarray, prior_weight: float) -> np.ndarray:
    """The consistent π nearest the least-squares β in the fit's own metric, ‖R (A π − β)‖ with
    R from the QR of the weighted regressor (the weighted torque residual less a constant), plus
    ``prior_weight`` × the relative distance to the prior for what the data leave free; from the
    prior (its semi-definite pseudo-inertias nudged to definite). Per link U upper triangular with
    a log diagonal, J = U Uᵀ; friction ≥ 0 as a square."""
    n = len(spec.links)
    extra = beta.size - base.count  # the offsets (free, after π), or none
    rows = np.triu_indices(4)
    start = []
    for i in range(n):
        vals, vecs = np.linalg.eigh(pseudo_inertia(pi0[10 * i:10 * i + 10]))
        j = (vecs * np.maximum(vals, 1e-9 * max(vals.max(), 1e-300))) @ vecs.T
        u = np.linalg.cholesky(j[::-1, ::-1])[::-1, ::-1]  # upper triangular, j = u uᵀ
        u[np.diag_indices(4)] = np.log(np.diag(u))
        start.append(u[rows])
    x0 = np.concatenate(start + [np.sqrt(np.clip(pi0[10 * n:], 0.0, None)), beta[base.count:]])
    a = np.zeros((base.count + extra, pi0.size + extra))
    a[np.arange(base.count), base.independent] = 1.0
    a[:base.count, base.dependent] = base.combination
    a[base.count:, pi0.size:] = np.eye(extra)
    r = np.linalg.qr(weighted, mode="r")
    scale = np.maximum(np.abs(pi0), 1e-3 * max(np.abs(pi0).max(), 1e-300))
    size = pi0.size

    def unpack(x: np.ndarray) -> np.ndarray:  # [π; offsets]
        return np.concatenate([_unpack(x[:size], n), x[size:]])

    def residuals(x: np.ndarray) -> np.ndarray:
        full = unpack(x)
        return np.concatenate([r @ (a @ full - beta), prior_weight * (full[:size] - pi0) / scale])

    fitted = r @ a

    def jacobian(x: np.ndarray) -> np.ndarray:
        d = np.zeros((size + extra, x.size))
        d[:size, :size] = _unpack_jacobian(x[:size], n)
        d[size:, size:] = np.eye(extra)
        return np.vstack([fitted @ d, prior_weight * d[:size] / scale[:, None]])

    costs: list[float] = []  # every evaluation's cost: how much the last ones still gained

    def recorded(x: np.ndarray) -> np.ndarray:
        out = residuals(x)
        costs.append(0.5 * float(out @ out))
        return out

    result = least_squares(recorded, x0, jac=jacobian, method="trf", max_nfev=MAX_EVALUATIONS)
    best = np.fmin.accumulate(np.asarray(costs, dtype=float))
    before = best[max(int(0.8 * best.size) - 1, 0)]
    result.recent_fall = float((before - best[-1]) / best[-1]) if best[-1] > 0 else 0.0
    full = unpack(result.x)
    return full[:size], full[size:], result


def _unpack(x: np.ndarray, n: int) -> np.ndarray:
    """π (12 n,) of _constrained's parametrisation x (12 n,): per link J = U Uᵀ, U upper triangular
    from x (its diagonal as logarithms); friction x²."""
    rows = np.triu_indices(4)
    pi = np.empty(x.size)
    for i in range(n):
        u = np.zeros((4, 4))
        u[rows] = x[10 * i:10 * i + 10]
        u[np.diag_indices(4)] = np.exp(np.diag(u))
        pi[10 * i:10 * i + 10] = _from_pseudo_inertia(u @ u.T)
    pi[10 * n:] = x[10 * n:] ** 2
    return pi


def _unpack_jacobian(x: np.ndarray, n: int) -> np.ndarray:
    """dπ/dx of _constrained's parametrisation, (12 n, 12 n): per link J = U Uᵀ with U's upper
    triangle x (its diagonal as logarithms), π linear in J; friction x²."""
    rows, cols = np.triu_indices(4)
    out = np.zeros((12 * n, x.size))
    for i in range(n):
        u = np.zeros((4, 4))
        u[rows, cols] = x[10 * i:10 * i + 10]
        u[np.diag_indices(4)] = np.exp(np.diag(u))
        for k, (p, q) in enumerate(zip(rows, cols)):
            e = np.zeros((4, 4))
            e[p, q] = u[p, q] if p == q else 1.0  # d exp(x)/dx = exp(x) on the diagonal
            out[10 * i:10 * i + 10, 10 * i + k] = _from_pseudo_inertia(e @ u.T + u @ e.T)
    friction = x[10 * n:]
    out[10 * n + np.arange(friction.size), 10 * n + np.arange(friction.size)] = 2.0 * friction
    return out

"""The device's weight identified from static holds, not taken from its drawings.

Convention. At rest an arm's holding torque is its gravity term G(q) = U(q, 0)
(:meth:`~lagrange_dynamics.dynamics.chain.Chain.gravity_forces`). Link i's potential energy is
−m_i gᵀ(p_i + R_i c_i), with p_i, R_i joint i's frame and c_i = −r̄_a,i its COM in that frame
(model.py's convention), so G is linear in each link's first mass moments

    θ_i = (m_i, m_i c_i,x, m_i c_i,y, m_i c_i,z)   [kg, kg m],   G(q) = Y(q) θ,

Y of shape (n, 4n), link by link: the joint-torque regressor's (m, m c) columns at q̇ = q̈ = 0
(:mod:`lagrange_dynamics.dynamics.regressor`, one convention for both). Inertias do not enter G.

Fit (:func:`fit_gravity`): θ = θ₀ + δ with δ the minimum-norm least-squares solution of
Y δ = τ − Y θ₀ stacked over the holds, so that what the poses cannot see (the moments along a
vertical first axis, say; Y has rank < 4n on any arm) keeps the prior model's value. The new
COM is (m c)/m; the link's inertia about its COM and its joint-to-joint vector stay as they were.
numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from lagrange_dynamics.dynamics.chain import Chain, as_states
from lagrange_dynamics.dynamics.regressor import inertial_parameters, regressor, with_inertial_parameters
from lagrange_dynamics.errors import ModelError
from lagrange_dynamics.model import ArmSpec, DeviceSpec

__all__ = ["GravityFit", "first_moments", "fit_device_gravity", "fit_gravity", "gravity_regressor",
           "with_first_moments"]


def first_moments(spec: ArmSpec) -> np.ndarray:
    """θ per link, (n, 4): mass [kg] and mass × COM from joint i in link i's frame [kg m]."""
    return np.array([[link.mass, *(-link.mass * np.asarray(link.r_a, float))] for link in spec.links])


def with_first_moments(spec: ArmSpec, theta: np.ndarray) -> ArmSpec:
    """The arm with each link's mass and COM from ``theta`` (n, 4) (module docstring); the inertia
    about the COM and the joint-to-joint vector stay. The mapping back to the schema is the
    regressor module's (:func:`~lagrange_dynamics.dynamics.regressor.with_inertial_parameters`).

    Raises:
        ModelError: a mass that is not positive, naming the link.
    """
    theta = np.asarray(theta, float).reshape(len(spec.links), 4)
    pi = inertial_parameters(spec)
    for i, (link, (mass, *moment)) in enumerate(zip(spec.links, theta)):
        if not mass > 0.0:
            raise ModelError(f"arm '{spec.name}', link '{link.joint}': identified mass {mass:.6g} kg is not positive")
        com = np.asarray(moment) / mass
        about_joint = np.asarray(link.inertia, float) + mass * (float(com @ com) * np.eye(3) - np.outer(com, com))
        pi[i] = [mass, *moment, *(about_joint[a, b] for a, b in ((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2)))]
    mapped = with_inertial_parameters(spec, pi)  # the inertia about the COM comes back up to rounding: keep it exact
    return replace(mapped, links=tuple(replace(new, inertia=old.inertia) for new, old in zip(mapped.links, spec.links)))


def gravity_regressor(spec: ArmSpec, q: Any) -> np.ndarray:
    """Y(q) with G(q) = Y(q) θ (module docstring): (n, 4n) for q (n,), (N, n, 4n) for q (N, n);
    column 4i + k is θ_i,k's (k: mass, then the moment's x, y, z). The joint-torque regressor's
    (:mod:`lagrange_dynamics.dynamics.regressor`) first four columns per link at q̇ = q̈ = 0."""
    n = len(spec.links)
    qs, single = as_states("q", q, n)
    zeros = np.zeros_like(qs)
    y = regressor(spec, qs, zeros, zeros, columns=[10 * i + k for i in range(n) for k in range(4)])
    return y[0] if single else y


@dataclass(frozen=True)
class GravityFit:
    """An arm's gravity fit: the arm with the identified moments, θ before and after (n, 4), the
    rank of the stacked regressor (of 4n), and the RMS holding-torque residual before and after
    over the holds used, per joint (n,) [N m | N]."""

    spec: ArmSpec
    prior: np.ndarray
    identified: np.ndarray
    rank: int
    residual_before: np.ndarray
    residual_after: np.ndarray


def fit_gravity(spec: ArmSpec, q: Any, effort: Any, rcond: float = 1e-10) -> GravityFit:
    """Identify the arm's first mass moments from holds at rest: positions ``q`` (N, n) [rad | m]
    and the torques that held them ``effort`` (N, n) [N m | N] (module docstring).

    Raises:
        ModelError: shapes that do not match, non-finite data, or an identified mass that is not positive.
    """
    n = len(spec.links)
    qs, _ = as_states("q", q, n)
    tau = np.asarray(effort, float)
    if tau.shape != qs.shape:
        raise ModelError(f"arm '{spec.name}': effort has shape {tau.shape}, q has {qs.shape}")
    if not (np.isfinite(qs).all() and np.isfinite(tau).all()):
        raise ModelError(f"arm '{spec.name}': non-finite positions or efforts in the holds")
    y = gravity_regressor(spec, qs).reshape(-1, 4 * n)  # (N n, 4n)
    prior = first_moments(spec)
    before = tau - Chain(spec).gravity_forces(qs)
    delta, _, rank, _ = np.linalg.lstsq(y, before.reshape(-1), rcond=rcond)
    identified = prior + delta.reshape(n, 4)
    fitted = with_first_moments(spec, identified)
    after = tau - Chain(fitted).gravity_forces(qs)
    rms = lambda r: np.sqrt(np.mean(r ** 2, axis=0))  # noqa: E731
    return GravityFit(fitted, prior, identified, int(rank), rms(before), rms(after))


def fit_device_gravity(spec: DeviceSpec, q: Any, effort: Any) -> tuple[DeviceSpec, dict[str, GravityFit]]:
    """:func:`fit_gravity` for every arm of a device, from (N, n) holds in device joint order."""
    qs = np.asarray(q, float)
    tau = np.asarray(effort, float)
    fits, start = {}, 0
    for arm in spec.arms:
        part = slice(start, start + len(arm.links))
        fits[arm.name] = fit_gravity(arm, qs[:, part], tau[:, part])
        start = part.stop
    return replace(spec, arms=tuple(fits[arm.name].spec for arm in spec.arms)), fits

"""The seed's Lagrangian model, batched over samples: Jacobians A, B, C → M, ∂M/∂q → U.

Conventions (design.md §1; kinematics in :mod:`lagrange_dynamics.dynamics.kinematics`).
Index order everywhere: N samples, i link, j and k joints, s the joint differentiated by,
x/y components. Link i's Jacobians are stored as ``(N, n_links, n_joints, 3)`` arrays, i.e.
column j of the seed's 3 × n matrix is ``[:, i, j, :]``; columns j > i are zero.

    ω_i   = A_i q̇,   A_i = [a_1 … a_i 0],  a_j = S_j W_j                         eqs. (9)–(11)
    v_i   = B_i q̇,   b_ij = a_j × (COM_i − O_j) + (1 − S_j) W_j  (j ≤ i)          eqs. (13)–(16)
    ω̃_i  = C_i q̇,   C_ij = R_iᵀ a_j  (body-frame angular velocity)               eqs. (18)–(20)
    M     = Σ_i m_i B_iᵀ B_i + C_iᵀ J̃_i C_i                                       eqs. (2), (20)
    ∂b_ij/∂q_s = a_min(j,s) × b_i,max(j,s)  (j, s ≤ i)                            eq. (24), closed form
    ∂C_ij/∂q_s = R_iᵀ (a_j × a_s)  (j < s ≤ i), else 0                            eq. (26), closed form
    U     = Ṁ q̇ − ½ [q̇ᵀ (∂M/∂q_k) q̇]_k − Y,  Ṁ = Σ_s (∂M/∂q_s) q̇_s                eq. (3)
    Y     = Σ_i m_i B_iᵀ g − (viscous q̇ + coulomb s(q̇))                           non-drive forces
            (s: sign, or tanh(q̇ / v) for a joint's coulomb_velocity v > 0: dynamics/friction.py)
    P     = M q̈ + U (eq. 5);   q̈ = M⁻¹ (P − U) (eq. 4, a linear solve)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lagrange_dynamics.dynamics.friction import friction_torque
from lagrange_dynamics.dynamics.kinematics import ChainKinematics, cross, forward_kinematics
from lagrange_dynamics.dynamics.parameters import ChainParameters

__all__ = [
    "LagrangeJacobians",
    "bias_forces",
    "forward_dynamics",
    "jacobians",
    "kinetic_energy",
    "mass_matrix",
    "mass_matrix_derivatives",
    "non_drive_forces",
]


@dataclass(frozen=True)
class LagrangeJacobians:
    """The seed's matrices for N samples.

    Attributes:
        kinematics: the link poses they were built from.
        A: (N, n, 3) columns a_j (the same for every link: A_i keeps columns j ≤ i).
        B: (N, n, n, 3) b_ij, COM velocity Jacobians (world frame) [m/rad | 1].
        C: (N, n, n, 3) C_ij, body-frame angular velocity Jacobians.
    """

    kinematics: ChainKinematics
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray


def jacobians(params: ChainParameters, q: np.ndarray) -> LagrangeJacobians:
    """A, B, C of every link for q: (N, n) [rad | m] (eqs. 10, 15, 19)."""
    kin = forward_kinematics(params, q)
    n = params.n
    lower = np.tril(np.ones((n, n)))[None, :, :, None]  # j ≤ i
    a = kin.angular_axis
    lever = kin.com[:, :, None, :] - kin.joint_point[:, None, :, :]  # COM_i − O_j: (N, i, j, 3)
    b = cross(a[:, None, :, :], lever) + ((1.0 - params.revolute)[:, None] * kin.axis[:, :, :])[:, None]
    c = np.einsum("nixy,njx->nijy", kin.rotation, a)
    return LagrangeJacobians(kin, a, b * lower, c * lower)


def mass_matrix(params: ChainParameters, jac: LagrangeJacobians) -> np.ndarray:
    """M = Σ m_i B_iᵀ B_i + C_iᵀ J̃_i C_i: (N, n, n), symmetric positive definite."""
    translational = np.einsum("i,nijx,nikx->njk", params.mass, jac.B, jac.B)
    rotational = np.einsum("nijx,ixy,niky->njk", jac.C, params.inertia, jac.C)
    mass = translational + rotational
    return 0.5 * (mass + mass.transpose(0, 2, 1))  # exactly symmetric, not just to rounding


def mass_matrix_derivatives(params: ChainParameters, jac: LagrangeJacobians) -> np.ndarray:
    """∂M/∂q with the closed-form Jacobian derivatives: (N, n, n, n), index [N, j, k, s]."""
    n = params.n
    j_idx, s_idx = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    lo, hi = np.minimum(j_idx, s_idx), np.maximum(j_idx, s_idx)
    # ∂b_ij/∂q_s = a_lo × b_i,hi; b_i,hi is already 0 for hi > i.            (N, i, j, s, 3)
    d_b = cross(jac.A[:, None, lo, :], jac.B[:, :, hi, :])
    # ∂C_ij/∂q_s = R_iᵀ (a_j × a_s) for j < s ≤ i.
    a_cross = cross(jac.A[:, :, None, :], jac.A[:, None, :, :]) * np.triu(np.ones((n, n)), 1)[None, :, :, None]
    d_c = np.einsum("nixy,njsx->nijsy", jac.kinematics.rotation, a_cross)
    d_c *= np.tril(np.ones((n, n)))[None, :, None, :, None]  # s ≤ i
    half_b = np.einsum("i,nijsx,nikx->njks", params.mass, d_b, jac.B)
    half_c = np.einsum("nijsx,ixy,niky->njks", d_c, params.inertia, jac.C)
    half = half_b + half_c
    return half + half.transpose(0, 2, 1, 3)


def non_drive_forces(params: ChainParameters, jac: LagrangeJacobians, qd: np.ndarray) -> np.ndarray:
    """Y = Σ m_i B_iᵀ g − friction(q̇): (N, n) [N m | N]."""
    gravity = np.einsum("i,nijx,x->nj", params.mass, jac.B, params.gravity)
    return gravity - friction_torque(qd, params.viscous, params.coulomb, params.coulomb_velocity)


def bias_forces(params: ChainParameters, jac: LagrangeJacobians, qd: np.ndarray) -> np.ndarray:
    """U = Ṁ q̇ − ½ q̇ᵀ (∂M/∂q) q̇ − Y (eq. 3, with ∂M/∂q, not the printed ∂M/∂q̇): (N, n)."""
    d_m = mass_matrix_derivatives(params, jac)
    m_dot_qd = np.einsum("njks,ns,nk->nj", d_m, qd, qd)
    half_quadratic = 0.5 * np.einsum("nj,njks,nk->ns", qd, d_m, qd)
    return m_dot_qd - half_quadratic - non_drive_forces(params, jac, qd)


def kinetic_energy(params: ChainParameters, jac: LagrangeJacobians, qd: np.ndarray) -> np.ndarray:
    """Σ_i ½ m_i |v_i|² + ½ ω̃_iᵀ J̃_i ω̃_i, link by link (eq. 20): (N,) [J]."""
    v = np.einsum("nijx,nj->nix", jac.B, qd)
    w = np.einsum("nijx,nj->nix", jac.C, qd)
    return 0.5 * (np.einsum("i,nix,nix->n", params.mass, v, v) + np.einsum("nix,ixy,niy->n", w, params.inertia, w))


def forward_dynamics(mass: np.ndarray, bias: np.ndarray, effort: np.ndarray) -> np.ndarray:
    """q̈ = M⁻¹ (P − U) by a linear solve (eq. 4): M (N, n, n), U and P (N, n) → (N, n)."""
    return np.linalg.solve(mass, (effort - bias)[..., None])[..., 0]

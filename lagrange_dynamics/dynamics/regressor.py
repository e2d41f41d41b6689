"""The joint-torque regressor of a chain: P = Y(q, q̇, q̈) π, linear in its dynamic parameters.

Convention (the library's one; the gravity fit of :mod:`lagrange_dynamics.identification.gravity`
is its q̇ = q̈ = 0 case on each link's first four columns). Per link i, in link i's frame (joint
i's frame after its motion, :mod:`lagrange_dynamics.model`), Pinocchio's dynamic parameters in
Pinocchio's order:

    π_i = (m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz)   [kg, kg m, kg m²]

with c = −r̄_a,i the COM and I the inertia about the frame's origin (joint i), I = J̃ + m (|c|² E −
c cᵀ) by the parallel-axis theorem (J̃: the model's inertia about the COM); then the 2n friction
coefficients, viscous_1 … viscous_n, coulomb_1 … coulomb_n, as the model's friction viscous q̇ +
coulomb s(q̇) has them (s: sign, or tanh(q̇ / v) for a smooth joint, the joint's
coulomb_velocity v: given, not fitted). Y has p = 12 n columns: (n, p) for one state, (N, n, p) for N.

How. The Lagrangian's kinetic and potential energies are linear in π (eq. 5 through the paper's
A, B, C matrices, eqs. 9–20), so P is too. With the compiled kernel (dynamics/_rnea.c,
``regressor``) Y comes from one pass: each link's wrench about its joint point is linear in its
π_i (F = m a + ω̇ × m c + ω × (ω × m c), N = I ω̇ + ω × I ω + m c × a), carried inward to every
joint as the recursion carries forces. The Python path, the reference and the fallback, takes
column k of Y as P(π + e_k) − P(π) of the same generated, Pinocchio-checked recursion, exact up
to rounding (a unit step; the stepped models need not be physical, only computable); the two
agree to 1e-9 (tested), and both with Pinocchio's ``computeJointTorqueRegressor``. The friction
columns are written out. numpy only.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache
from typing import Any

import numpy as np

from lagrange_dynamics.dynamics.friction import coulomb_shape
from lagrange_dynamics.errors import ModelError
from lagrange_dynamics.model import ArmSpec

__all__ = ["INERTIAL_NAMES", "inertial_parameters", "parameter_names", "parameters", "regressor",
           "compiled_regressor", "stepped_regressor", "with_inertial_parameters"]

INERTIAL_NAMES = ("m", "mx", "my", "mz", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
_UPPER = ((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2))  # I_xx, I_xy, I_yy, I_xz, I_yz, I_zz


def _skew_sq(c: np.ndarray) -> np.ndarray:
    return float(c @ c) * np.eye(3) - np.outer(c, c)


def inertial_parameters(spec: ArmSpec) -> np.ndarray:
    """π of each link, (n, 10) (module docstring)."""
    rows = []
    for link in spec.links:
        c = -np.asarray(link.r_a, float)
        about_joint = np.asarray(link.inertia, float) + link.mass * _skew_sq(c)
        rows.append([link.mass, *(link.mass * c), *(about_joint[a, b] for a, b in _UPPER)])
    return np.array(rows)


def parameters(spec: ArmSpec) -> np.ndarray:
    """The whole π of the arm, (12 n,): the links' inertial parameters, then viscous, then Coulomb."""
    return np.concatenate([inertial_parameters(spec).ravel(),
                           [link.viscous_friction for link in spec.links],
                           [link.coulomb_friction for link in spec.links]])


def parameter_names(spec: ArmSpec) -> list[str]:
    """Y's column names, ``<joint>.<m|mx|…|Izz|viscous|coulomb>``."""
    names = [f"{link.joint}.{name}" for link in spec.links for name in INERTIAL_NAMES]
    return names + [f"{link.joint}.viscous" for link in spec.links] + [f"{link.joint}.coulomb" for link in spec.links]


def with_inertial_parameters(spec: ArmSpec, pi: Any, *, check: bool = True) -> ArmSpec:
    """The arm with each link's mass, COM and inertia from ``pi`` (n, 10) — the mapping back to the
    schema in one place: c = (m c)/m, J̃ = I − m (|c|² E − c cᵀ); the joint-to-joint vector stays.

    Raises:
        ModelError: (``check``) a mass that is not positive, naming the link.
    """
    pi = np.asarray(pi, float).reshape(len(spec.links), 10)
    links = []
    for link, row in zip(spec.links, pi):
        mass = float(row[0])
        if check and not mass > 0.0:
            raise ModelError(f"arm '{spec.name}', link '{link.joint}': mass {mass:.6g} kg is not positive")
        c = row[1:4] / mass
        about_joint = np.zeros((3, 3))
        for value, (a, b) in zip(row[4:], _UPPER):
            about_joint[a, b] = about_joint[b, a] = value
        about_com = about_joint - mass * _skew_sq(c)
        joint_to_joint = np.asarray(link.r_e, float) - np.asarray(link.r_a, float)
        links.append(replace(link, mass=mass, r_a=tuple((-c).tolist()), r_e=tuple((joint_to_joint - c).tolist()),
                             inertia=tuple(tuple(r) for r in about_com.tolist())))
    return replace(spec, links=tuple(links))


@lru_cache(maxsize=32)
def _compiled_chain(spec: ArmSpec):
    """The compiled kernel's dynamics of the chain (geometry and axes are all Y needs), or None."""
    from lagrange_dynamics.dynamics.chain import Chain
    chain = Chain(spec)
    return chain.dynamics if hasattr(chain.dynamics, "regressor_batch") else None


@lru_cache(maxsize=32)
def _stepped_chains(spec: ArmSpec, columns: tuple[int, ...]):
    """The chain and, for each inertial column, the chain with that parameter one unit larger
    (friction off in all: its columns are written out), on the generated Python backend: this path
    is the reference the compiled regressor is tested against, and needs nothing compiled."""
    from lagrange_dynamics.dynamics.chain import Chain
    frictionless = replace(spec, links=tuple(replace(link, viscous_friction=0.0, coulomb_friction=0.0)
                                             for link in spec.links))
    pi = inertial_parameters(frictionless)
    stepped = []
    for column in columns:
        bumped = pi.copy()
        bumped.flat[column] += 1.0
        stepped.append(Chain(with_inertial_parameters(frictionless, bumped, check=False), backend="python"))
    return Chain(frictionless, backend="python"), stepped


def regressor(spec: ArmSpec, q: Any, qd: Any, qdd: Any, columns: Any = None) -> np.ndarray:
    """Y(q, q̇, q̈) with P = Y π (module docstring): (n, p) for states (n,), (N, n, p) for (N, n).

    Args:
        columns: the columns wanted (indices into the 12 n; None: all), in that order. The chains
            they need are built once per arm and column set and kept (``functools.lru_cache``).
    """
    compiled = _compiled_chain(spec)
    out = compiled_regressor(compiled, q, qd, qdd) if compiled is not None else None
    if out is None:
        return stepped_regressor(spec, q, qd, qdd, columns)
    return out if columns is None else out[..., [int(c) for c in columns]]


def compiled_regressor(dynamics, q: Any, qd: Any, qdd: Any) -> np.ndarray | None:
    """Y by the compiled kernel's ``dynamics`` (a chain's CompiledDynamics) for states (n,) or
    (N, n) of one shape, else None (the caller takes the Python path, which names what is wrong)."""
    shape = np.shape(q)
    if not (len(shape) in (1, 2) and shape[-1] == dynamics.n and shape == np.shape(qd) == np.shape(qdd)):
        return None
    out = dynamics.regressor_batch(*(np.atleast_2d(np.asarray(v, float)) for v in (q, qd, qdd)))
    return out[0] if len(shape) == 1 else out


def stepped_regressor(spec: ArmSpec, q: Any, qd: Any, qdd: Any, columns: Any = None) -> np.ndarray:
    """:func:`regressor` by the Python path, P(π + e_k) − P(π) column by column (module docstring):
    the reference and the fallback."""
    n = len(spec.links)
    columns = tuple(range(12 * n)) if columns is None else tuple(int(c) for c in columns)
    inertial = tuple(c for c in columns if c < 10 * n)
    base, stepped = _stepped_chains(spec, inertial)
    single = np.ndim(q) == 1
    qs, qds, qdds = (np.atleast_2d(np.asarray(v, float)) for v in (q, qd, qdd))
    p0 = base.inverse_dynamics(qs, qds, qdds)
    out = np.zeros(qs.shape + (len(columns),))
    by_column = dict(zip(inertial, stepped))
    for k, column in enumerate(columns):
        if column < 10 * n:
            out[..., k] = by_column[column].inverse_dynamics(qs, qds, qdds) - p0
        elif column < 11 * n:  # viscous of joint j: q̇_j on row j
            j = column - 10 * n
            out[:, j, k] = qds[:, j]
        else:  # Coulomb of joint j: s(q̇_j) on row j (sign, or its tanh: dynamics/friction.py)
            j = column - 11 * n
            out[:, j, k] = coulomb_shape(qds[:, j], spec.links[j].coulomb_velocity)
    return out[0] if single else out

"""Inverse dynamics P = M q̈ + U as straight-line code generated for one chain at load time.

The seed's closing remark is "a program that builds the model": here the program is a recursive
Newton–Euler pass (the same P as eq. 5, proven equal to M q̈ + U in the tests), written out for
the configured chain with every constant folded and every zero term dropped, then compiled.
Two backends share one generated text: ``math`` on Python floats for a single state (fast: no
numpy call per operation), and ``numpy`` on (N,) columns for a trajectory (fast: one array
operation per term for all samples).

Recursion, in link frames (frame i = link i's orientation R_i; kinematics convention in
:mod:`lagrange_dynamics.dynamics.kinematics`). E_i = origin_i Rot(u_i, S_i q_i); a vector in frame
i−1 is E_iᵀ v in frame i; u_i has the same coordinates in both. The base accelerates by −g.

    forward  ω_i = E_iᵀ ω_{i−1} + S_i q̇_i u_i
             ω̇_i = E_iᵀ ω̇_{i−1} + S_i (q̈_i u_i + (E_iᵀ ω_{i−1}) × q̇_i u_i)
             a(O_i) = E_iᵀ a(P_i) + (1 − S_i)(ω̇_i × d + ω_i × (ω_i × d) + 2 ω_i × ḋ + d̈),  d = q_i u_i
             a(COM_i) = a(O_i) + ω̇_i × (−r̄_a) + ω_i × (ω_i × (−r̄_a))
             a(P_{i+1}) = a(COM_i) + ω̇_i × r̄_e + ω_i × (ω_i × r̄_e)
    backward f_i = m_i a(COM_i) + E_{i+1} f_{i+1}
             n_i = J̃_i ω̇_i + ω_i × J̃_i ω_i − r̄_a × f_i + E_{i+1} n_{i+1} + (r̄_e + d_{i+1}) × E_{i+1} f_{i+1}
             P_i = S_i u_i·n_i + (1 − S_i) u_i·f_i + viscous q̇_i + coulomb s(q̇_i)   (s: friction.py)
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

from lagrange_dynamics.dynamics.parameters import ChainParameters

__all__ = ["GeneratedDynamics", "generate_rnea_source"]

# A linear combination of monomials: {sorted factor names: coefficient}; () is the constant.
Lin = dict[tuple[str, ...], float]
Vec = list[Lin]
_SNAP = 1e-15  # |constant| below this (e.g. cos(pi/2) noise from rpy) is folded to 0


def _const(value: float) -> Lin:
    value = float(value)
    return {(): value} if abs(value) > _SNAP else {}


def _var(name: str) -> Lin:
    return {(name,): 1.0}


def _add(*terms: Lin) -> Lin:
    out: Lin = {}
    for term in terms:
        for key, coef in term.items():
            out[key] = out.get(key, 0.0) + coef
    return {k: v for k, v in out.items() if v != 0.0}


def _scale(term: Lin, factor: float) -> Lin:
    factor = float(factor)
    if abs(factor) <= _SNAP:
        return {}
    return {k: v * factor for k, v in term.items()}


def _mul(a: Lin, b: Lin) -> Lin:
    out: Lin = {}
    for ka, va in a.items():
        for kb, vb in b.items():
            key = tuple(sorted(ka + kb))
            out[key] = out.get(key, 0.0) + va * vb
    return {k: v for k, v in out.items() if v != 0.0}


class _Writer:
    """Collects assignment lines; every vector operation materialises its components."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self._count = 0

    def value(self, term: Lin) -> Lin:
        """Emit ``tK = <term>`` unless the term is already a constant or a bare name."""
        if not term or (len(term) == 1 and (() in term or next(iter(term.values())) == 1.0)
                        and len(next(iter(term))) <= 1):
            return term
        name = f"t{self._count}"
        self._count += 1
        self.lines.append(f"{name} = {format_lin(term)}")
        return _var(name)

    def vec(self, terms: Sequence[Lin]) -> Vec:
        return [self.value(t) for t in terms]

    def assign(self, name: str, term: Lin) -> Lin:
        self.lines.append(f"{name} = {format_lin(term)}")
        return _var(name)


def format_lin(term: Lin) -> str:
    """Python text of a linear combination (``0.0`` when empty)."""
    if not term:
        return "0.0"
    parts = []
    for key, coef in sorted(term.items()):
        if not key:
            parts.append(repr(float(coef)))
        elif coef == 1.0:
            parts.append("*".join(key))
        elif coef == -1.0:
            parts.append("-" + "*".join(key))
        else:
            parts.append(repr(float(coef)) + "*" + "*".join(key))
    return " + ".join(parts).replace("+ -", "- ")


def _cross(w: _Writer, a: Vec, b: Vec) -> Vec:
    return w.vec([
        _add(_mul(a[1], b[2]), _scale(_mul(a[2], b[1]), -1.0)),
        _add(_mul(a[2], b[0]), _scale(_mul(a[0], b[2]), -1.0)),
        _add(_mul(a[0], b[1]), _scale(_mul(a[1], b[0]), -1.0)),
    ])


def _vadd(w: _Writer, *vectors: Vec) -> Vec:
    return w.vec([_add(*(v[k] for v in vectors)) for k in range(3)])


def _matvec(w: _Writer, matrix: list[list[Lin]], v: Vec, transpose: bool = False) -> Vec:
    if transpose:
        return w.vec([_add(*(_mul(matrix[j][k], v[j]) for j in range(3))) for k in range(3)])
    return w.vec([_add(*(_mul(matrix[j][k], v[k]) for k in range(3))) for j in range(3)])


def _const_vec(values: Sequence[float]) -> Vec:
    return [_const(v) for v in values]


def _scaled_vec(values: Sequence[float], name_term: Lin) -> Vec:
    return [_scale(name_term, v) for v in values]


def generate_rnea_source(params: ChainParameters, *, with_velocity: bool = True,
                         with_acceleration: bool = True, with_gravity: bool = True, name: str = "rnea") -> str:
    """Python source of ``name(q, qd, qdd)`` (or fewer arguments) returning P as a list.

    Args:
        params: the chain.
        with_velocity: False folds q̇ = 0 (e.g. for gravity torques U(q, 0)).
        with_acceleration: False folds q̈ = 0.
        with_gravity: False folds g = 0 and drops friction (with q̇ = 0 too: M(q) q̈ alone).
        name: the function name.
    """
    n = params.n
    w = _Writer()
    args = ["q"] + (["qd"] if with_velocity else []) + (["qdd"] if with_acceleration else [])
    header = [f"def {name}({', '.join(args)}):"]
    unpack = [f"({', '.join(f'q{i}' for i in range(n))},) = q"]
    if with_velocity:
        unpack.append(f"({', '.join(f'qd{i}' for i in range(n))},) = qd")
    if with_acceleration:
        unpack.append(f"({', '.join(f'qdd{i}' for i in range(n))},) = qdd")
    w.lines.extend(unpack)
    k0, kc, ks = params.joint_rotation_terms()
    q = [_var(f"q{i}") for i in range(n)]
    qd = [_var(f"qd{i}") if with_velocity else {} for i in range(n)]
    qdd = [_var(f"qdd{i}") if with_acceleration else {} for i in range(n)]
    rotations: list[list[list[Lin]]] = []
    for i in range(n):
        if params.revolute[i]:
            c, s = w.assign(f"c{i}", _var(f"cos(q{i})")), w.assign(f"s{i}", _var(f"sin(q{i})"))
        else:
            c = s = {}
        rotations.append([[_add(_const(k0[i][a][b]), _scale(c, kc[i][a][b]), _scale(s, ks[i][a][b]))
                           for b in range(3)] for a in range(3)])
    # Forward pass.
    omega: Vec = [{}, {}, {}]
    omega_dot: Vec = [{}, {}, {}]
    accel_point = _const_vec(-(params.base_rotation.T @ params.gravity) if with_gravity else np.zeros(3))
    forces, moments, offsets = [], [], []
    for i in range(n):
        u = params.axis[i]
        E = rotations[i]
        omega_in = _matvec(w, E, omega, transpose=True)
        omega_dot_in = _matvec(w, E, omega_dot, transpose=True)
        accel_in = _matvec(w, E, accel_point, transpose=True)
        if params.revolute[i]:
            spin = _scaled_vec(u, qd[i])
            omega = _vadd(w, omega_in, spin)
            omega_dot = _vadd(w, omega_dot_in, _scaled_vec(u, qdd[i]), _cross(w, omega_in, spin))
            accel_origin = accel_in
            offsets.append(None)
        else:
            omega, omega_dot = omega_in, omega_dot_in
            d = _scaled_vec(u, q[i])
            d_dot = _scaled_vec(u, qd[i])
            twice_coriolis = [_scale(t, 2.0) for t in _cross(w, omega, d_dot)]
            accel_origin = _vadd(w, accel_in, _cross(w, omega_dot, d), _cross(w, omega, _cross(w, omega, d)),
                                 twice_coriolis, _scaled_vec(u, qdd[i]))
            offsets.append(d)
        to_com = _const_vec(-params.r_a[i])
        accel_com = _vadd(w, accel_origin, _cross(w, omega_dot, to_com),
                          _cross(w, omega, _cross(w, omega, to_com)))
        inertia = [[_const(params.inertia[i][a][b]) for b in range(3)] for a in range(3)]
        forces.append(w.vec([_scale(t, params.mass[i]) for t in accel_com]))
        moments.append(_vadd(w, _matvec(w, inertia, omega_dot),
                             _cross(w, omega, _matvec(w, inertia, omega))))
        if i + 1 < n:
            to_next = _const_vec(params.r_e[i])
            accel_point = _vadd(w, accel_com, _cross(w, omega_dot, to_next),
                                _cross(w, omega, _cross(w, omega, to_next)))
    # Backward pass.
    torques: list[Lin] = [{}] * n
    f_child: Vec | None = None
    n_child: Vec | None = None
    for i in reversed(range(n)):
        u = params.axis[i]
        f_i, n_i = forces[i], _vadd(w, moments[i])
        if f_child is not None and n_child is not None:
            E = rotations[i + 1]
            f_in = _matvec(w, E, f_child)
            n_in = _matvec(w, E, n_child)
            lever = _const_vec(params.r_e[i])
            if offsets[i + 1] is not None:  # prismatic child: its joint point slides along its axis
                lever = _vadd(w, lever, _matvec(w, [[_const(v) for v in row] for row in params.origin[i + 1]],
                                                offsets[i + 1]))
            f_i = _vadd(w, f_i, f_in)
            n_i = _vadd(w, n_i, n_in, _cross(w, lever, f_in))
        n_i = _vadd(w, n_i, [_scale(t, -1.0) for t in _cross(w, _const_vec(params.r_a[i]), f_i)])
        drive = n_i if params.revolute[i] else f_i
        torque = _add(*(_scale(drive[k], u[k]) for k in range(3)))
        if with_velocity and params.viscous[i]:
            torque = _add(torque, _scale(qd[i], params.viscous[i]))
        if with_velocity and params.coulomb[i]:  # s(q̇): sign, or tanh(q̇ / v) (dynamics/friction.py)
            velocity = float(params.coulomb_velocity[i])
            shape = f"tanh(qd{i} / {velocity!r})" if velocity > 0.0 else f"sign(qd{i})"  # as _rnea.c (1/v: inf for a subnormal v)
            sign = w.assign(f"sg{i}", _var(shape))
            torque = _add(torque, _scale(sign, params.coulomb[i]))
        torques[i] = torque
        f_child, n_child = f_i, n_i
    body = w.lines + [f"return [{', '.join(format_lin(t) for t in torques)}]"]
    return "\n".join(header + ["    " + line for line in body]) + "\n"


def _scalar_sign(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def _rows(array: np.ndarray) -> np.ndarray:
    """(N, n) → contiguous (n, N): each joint's column becomes one fast, unstrided row."""
    return np.ascontiguousarray(array.T)


def _compile(source: str, name: str, namespace: dict) -> Callable:
    code = compile(source, f"<generated {name}>", "exec")
    exec(code, namespace)  # noqa: S102 - the text is generated from validated numbers only
    return namespace[name]


class GeneratedDynamics:
    """Compiled inverse dynamics of one chain: single-state (floats) and batched (numpy).

    Attributes:
        n: number of joints.
        source: the generated Python text of the full P(q, q̇, q̈) function.
    """

    def __init__(self, params: ChainParameters) -> None:
        self.n = params.n
        self.source = generate_rnea_source(params, name="rnea")
        gravity_source = generate_rnea_source(params, with_velocity=False, with_acceleration=False,
                                              name="gravity")
        scalar_ns = {"cos": math.cos, "sin": math.sin, "sign": _scalar_sign, "tanh": math.tanh}
        array_ns = {"cos": np.cos, "sin": np.sin, "sign": np.sign, "tanh": np.tanh}
        self._rnea_scalar = _compile(self.source, "rnea", dict(scalar_ns))
        self._rnea_array = _compile(self.source, "rnea", dict(array_ns))
        self._gravity_scalar = _compile(gravity_source, "gravity", dict(scalar_ns))
        self._gravity_array = _compile(gravity_source, "gravity", dict(array_ns))
        inertial_source = generate_rnea_source(params, with_velocity=False, with_gravity=False, name="inertial")
        self._inertial_scalar = _compile(inertial_source, "inertial", dict(scalar_ns))
        self._unit = [[1.0 if j == k else 0.0 for j in range(self.n)] for k in range(self.n)]

    def inverse_dynamics_list(self, q: list[float], qd: list[float], qdd: list[float]) -> list[float]:
        """P for one state given as Python float lists (the fastest call)."""
        return self._rnea_scalar(q, qd, qdd)

    def gravity_list(self, q: list[float]) -> list[float]:
        """U(q, 0) for one state given as a Python float list."""
        return self._gravity_scalar(q)

    def mass_matrix_list(self, q: list[float]) -> list[list[float]]:
        """M(q) for one state, column k = M(q) e_k from the recursion with g = q̇ = 0 (rows = columns: M is symmetric)."""
        inertial = self._inertial_scalar
        return [inertial(q, unit) for unit in self._unit]

    def inverse_dynamics_batch(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """P for (N, n) arrays → (N, n)."""
        return self._columns(self._rnea_array(_rows(q), _rows(qd), _rows(qdd)), q.shape[0])

    def gravity_batch(self, q: np.ndarray) -> np.ndarray:
        """U(q, 0) for (N, n) → (N, n)."""
        return self._columns(self._gravity_array(_rows(q)), q.shape[0])

    def _columns(self, columns: list, count: int) -> np.ndarray:
        out = np.empty((count, self.n))
        for k, column in enumerate(columns):
            out[:, k] = column
        return out

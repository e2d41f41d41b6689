"""One serial arm: the public dynamics API (Pinocchio-style: plain arrays in, arrays out).

Every method takes one state ``(n,)`` or a trajectory ``(N, n)`` and returns the same leading
shape: ``mass_matrix`` → ``(n, n)`` / ``(N, n, n)``; the others → ``(n,)`` / ``(N, n)``. Units:
q [rad | m], q̇ [rad/s | m/s], q̈ [rad/s² | m/s²], P and U [N m | N]. Formulas: design.md §1 and
:mod:`lagrange_dynamics.dynamics.lagrange`; the fast path: :mod:`~.rnea_codegen`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from lagrange_dynamics.dynamics import lagrange
from lagrange_dynamics.dynamics.kinematics import cross, forward_kinematics
from lagrange_dynamics.dynamics.parameters import ChainParameters
from lagrange_dynamics.dynamics.compiled import MAX_JOINTS, CompiledDynamics, backend_notice, compiled_backend
from lagrange_dynamics.dynamics.rnea_codegen import GeneratedDynamics
from lagrange_dynamics.dynamics.wrench_torques import WrenchTorques
from lagrange_dynamics.errors import StateError
from lagrange_dynamics.model import ArmSpec, arm_from_dict

__all__ = ["Chain", "as_states"]

_LAGRANGE_CHUNK = 512  # samples per block for the (N, n, n, n, 3) intermediates of ∂M/∂q
_RNEA_CHUNK = 8192  # samples per block of the generated batched recursion (stays in cache)


def as_states(name: str, value: Any, n: int) -> tuple[np.ndarray, bool]:
    """Validate one state (n,) or a trajectory (N, n) → ((N, n) float64, was_single).

    Raises:
        StateError: wrong shape, non-numeric or non-finite entries (naming ``name``).
    """
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise StateError(f"{name}: expected numbers, got {type(value).__name__}") from None
    single = array.ndim == 1
    if single:
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] != n:
        raise StateError(f"{name}: expected shape ({n},) or (N, {n}), got {np.shape(value)}")
    if not np.isfinite(array).all():
        bad = np.argwhere(~np.isfinite(array))[0]
        raise StateError(f"{name}: non-finite value at sample {bad[0]}, joint {bad[1]}")
    return array, single


def _single_list(name: str, value: Any, n: int) -> list[float]:
    """Fast validation of one state → list of n floats."""
    if isinstance(value, np.ndarray) and value.shape == (n,):
        values = value.tolist()
    else:
        array, single = as_states(name, value, n)
        if not single:
            raise StateError(f"{name}: expected one state of shape ({n},)")
        return array[0].tolist()
    if not all(map(math.isfinite, values)):
        raise StateError(f"{name}: non-finite value in {values}")
    return values


class Chain:
    """Dynamics of one serial arm built from a validated :class:`ArmSpec`.

    Attributes:
        spec: the description. params: its numeric constants. name, n, joint_names.
        effort_limit: (n,) [N m | N]; inf where none is configured.
    """

    def __init__(self, spec: ArmSpec, backend: str | None = None) -> None:
        """``backend``: ``"compiled"``, ``"python"`` (the generated reference), or None for the
        fastest available (:func:`~.compiled.compiled_backend`). Asking for ``"compiled"`` where it
        is not available raises ValueError, naming why."""
        if backend not in (None, "compiled", "python"):
            raise ValueError(f"backend: {backend!r} is not one of compiled, python")
        self.spec = spec
        self.params = ChainParameters.from_spec(spec)
        self.name = spec.name
        self.n = len(spec.links)
        self.joint_names = spec.joint_names
        self.effort_limit = self.params.effort_limit
        self.generated = GeneratedDynamics(self.params)  # the reference, and the fallback
        kernels = compiled_backend() if backend != "python" and self.n <= MAX_JOINTS else None
        if backend == "compiled" and kernels is None:
            why = backend_notice() or f"{self.n} joints, more than the kernel's {MAX_JOINTS}"
            raise ValueError(f"backend: the compiled one is not available: {why}")
        #: the recursion every fast path calls: the compiled kernel where it was built, else
        #: the generated Python (the same interface and results; :mod:`~.compiled`)
        self.dynamics = CompiledDynamics(self.params, kernels) if kernels else self.generated
        self.backend = "compiled" if kernels else "python"
        self._compiled = kernels is not None
        self._wrench_torques = WrenchTorques(self.params, spec.tool_xyz, spec.tool_matrix, spec.base_frame_matrix)

    @classmethod
    def from_dict(cls, arm: Mapping[str, Any], gravity: Sequence[float] = (0.0, 0.0, -9.81)) -> "Chain":
        """Build from one arm mapping (the YAML schema of one entry of ``arms``)."""
        return cls(arm_from_dict(arm, gravity))

    @classmethod
    def from_urdf(cls, text_or_path: str | Path, base_link: str, tip_link: str,
                  gravity: Sequence[float] = (0.0, 0.0, -9.81)) -> "Chain":
        """The serial chain from ``base_link`` to ``tip_link`` of a URDF: a ``str`` is URDF text, a file is
        a ``Path`` (as Pinocchio's buildModelFromXML / buildModelFromUrdf; see :mod:`lagrange_dynamics.urdf`)."""
        from lagrange_dynamics.urdf import arm_from_urdf
        return cls(arm_from_urdf(text_or_path, base_link, tip_link, gravity=gravity))

    def __repr__(self) -> str:
        return f"Chain({self.name!r}, n={self.n}, joints={list(self.joint_names)})"

    # --- kinematics at the tool point ---------------------------------------------------------
    def _tool(self, q: Any) -> tuple[np.ndarray, np.ndarray, Any, bool]:
        """(tool position (N, 3) relative to the base origin, tool rotation (N, 3, 3), kinematics, single)."""
        qs, single = as_states("q", q, self.n)
        kin = forward_kinematics(self.params, qs)
        r_n = kin.rotation[:, -1]
        offset = self.params.r_e[-1] + np.asarray(self.spec.tool_xyz, float)
        point = kin.com[:, -1] + r_n @ offset
        return point, r_n @ self.spec.tool_matrix, kin, single

    def tool_pose(self, q: Any, frame: str = "world") -> np.ndarray:
        """The tool frame: (4, 4) or (N, 4, 4) homogeneous [m], in the device frame (``world``) or
        in the arm's base frame (``base``).

        The tool point is the last link's end point (COM_n + R_n r̄_e,n) plus the model's
        ``tool.xyz`` in the last link's frame; its axes are R_n · ``tool.rpy`` (URDF: the tip link).
        """
        if frame not in ("world", "base"):
            raise ValueError(f"frame: {frame!r} is not one of world, base")
        point, rotation, _, single = self._tool(q)
        pose = np.zeros((point.shape[0], 4, 4))
        pose[:, :3, :3] = rotation
        pose[:, :3, 3] = point + np.asarray(self.spec.base_xyz, float)
        pose[:, 3, 3] = 1.0
        if frame == "base":
            pose = np.linalg.inv(self.spec.base_frame_pose) @ pose
        return pose[0] if single else pose

    def jacobian(self, q: Any, frame: str = "world") -> np.ndarray:
        """The tool point's geometric Jacobian: (6, n) or (N, 6, n); rows 0–2 map q̇ to the tool
        point's linear velocity [m/s], rows 3–5 to the tool frame's angular velocity [rad/s].

        Args:
            frame: the axes both are expressed in — ``world`` (the device frame; Pinocchio's
                LOCAL_WORLD_ALIGNED), ``base`` (the arm's base frame) or ``tool`` (the tool frame;
                Pinocchio's LOCAL).

        Column i: revolute [W_i × (p − O_i); W_i], prismatic [W_i; 0] (W_i the joint axis, O_i a
        point on it, p the tool point; :mod:`~.kinematics`).
        """
        if frame not in ("world", "base", "tool"):
            raise ValueError(f"frame: {frame!r} is not one of world, base, tool")
        point, rotation, kin, single = self._tool(q)
        revolute = self.params.revolute[None, :, None]
        lever = point[:, None, :] - kin.joint_point  # (N, n, 3)
        linear = revolute * cross(kin.axis, lever) + (1.0 - revolute) * kin.axis
        angular = revolute * kin.axis
        jac = np.concatenate([linear, angular], axis=2).transpose(0, 2, 1)  # (N, 6, n)
        if frame != "world":
            axes = rotation if frame == "tool" else np.broadcast_to(self.spec.base_frame_matrix, rotation.shape)
            into = np.swapaxes(axes, 1, 2)  # world → frame
            jac = np.concatenate([into @ jac[:, :3], into @ jac[:, 3:]], axis=1)
        return jac[0] if single else jac

    def wrench_torques(self, q: Any, wrench: Any, frame: str = "world") -> np.ndarray:
        """J(q)ᵀ w: the joint torques (n,) or (N, n) [N m | N] that a wrench w (6,) = force [N],
        torque [N m] at the tool point, in ``frame``'s axes (as :meth:`jacobian`), transmits. One
        state on Python floats (:mod:`~.wrench_torques`: no numpy call), a trajectory batched."""
        if frame not in ("world", "base", "tool"):
            raise ValueError(f"frame: {frame!r} is not one of world, base, tool")
        w = np.asarray(wrench, float)
        if w.shape != (6,):
            raise ValueError(f"wrench: expected shape (6,), got {w.shape}")
        if np.ndim(q) == 1:
            return np.asarray(self.wrench_torques_list(_single_list("q", q, self.n), w.tolist(), frame))
        return np.einsum("...rn,r->...n", self.jacobian(q, frame), w)

    def wrench_torques_list(self, q: Sequence[float], wrench: Sequence[float], frame: str,
                            scale: float = 1.0) -> list[float]:
        """``scale`` · J(q)ᵀ w for one state, lists in and out, unchecked (the node's cycle: its
        inputs were checked when taken)."""
        return self._wrench_torques.torques(q, wrench, frame, scale)

    # --- the seed's construction -------------------------------------------------------------
    def _blocks(self, *arrays: np.ndarray, chunk: int):
        count = arrays[0].shape[0]
        for start in range(0, count, chunk):
            yield tuple(a[start:start + chunk] for a in arrays)

    def _stack(self, parts: list[np.ndarray], *shape: int) -> np.ndarray:
        """Concatenate per-block results; an empty trajectory gives an empty (0, …) array."""
        return np.concatenate(parts) if parts else np.empty((0, *shape))

    def mass_matrix(self, q: Any) -> np.ndarray:
        """M(q) = Σ m_i B_iᵀ B_i + C_iᵀ J̃_i C_i: (n, n) or (N, n, n), symmetric positive definite."""
        q, single = as_states("q", q, self.n)
        out = self._stack([lagrange.mass_matrix(self.params, lagrange.jacobians(self.params, qb))
                           for (qb,) in self._blocks(q, chunk=_LAGRANGE_CHUNK)], self.n, self.n)
        return out[0] if single else out

    def mass_matrix_derivatives(self, q: Any) -> np.ndarray:
        """∂M/∂q: (n, n, n) or (N, n, n, n), index [j, k, s] = ∂M_jk/∂q_s."""
        q, single = as_states("q", q, self.n)
        out = self._stack([lagrange.mass_matrix_derivatives(self.params, lagrange.jacobians(self.params, qb))
                           for (qb,) in self._blocks(q, chunk=_LAGRANGE_CHUNK)], self.n, self.n, self.n)
        return out[0] if single else out

    def bias_forces(self, q: Any, qd: Any) -> np.ndarray:
        """U(q, q̇) = Ṁ q̇ − ½ q̇ᵀ (∂M/∂q) q̇ − Y (eq. 3): (n,) or (N, n) [N m | N]."""
        q, single = as_states("q", q, self.n)
        qd, _ = as_states("qd", qd, self.n)
        self._same_length(q, qd)
        out = self._stack([lagrange.bias_forces(self.params, lagrange.jacobians(self.params, qb), qdb)
                           for qb, qdb in self._blocks(q, qd, chunk=_LAGRANGE_CHUNK)], self.n)
        return out[0] if single else out

    def kinetic_energy(self, q: Any, qd: Any) -> np.ndarray | float:
        """Σ_i ½ m_i |v_i|² + ½ ω̃_iᵀ J̃_i ω̃_i [J]: a float or (N,)."""
        q, single = as_states("q", q, self.n)
        qd, _ = as_states("qd", qd, self.n)
        self._same_length(q, qd)
        out = lagrange.kinetic_energy(self.params, lagrange.jacobians(self.params, q), qd)
        return float(out[0]) if single else out

    # --- the generated recursion (exactly M q̈ + U; proven so in the tests) ----------------------
    def inverse_dynamics(self, q: Any, qd: Any, qdd: Any) -> np.ndarray:
        """P = M(q) q̈ + U(q, q̇) (eq. 5): (n,) or (N, n) [N m | N]."""
        if self._compiled:
            out = self.dynamics.inverse_dynamics_one(q, qd, qdd)
            if out is not None:
                return out  # else: a non-finite input, named below
        if np.ndim(q) == 1:
            return np.array(self.dynamics.inverse_dynamics_list(
                _single_list("q", q, self.n), _single_list("qd", qd, self.n), _single_list("qdd", qdd, self.n)))
        q, _ = as_states("q", q, self.n)
        qd, _ = as_states("qd", qd, self.n)
        qdd, _ = as_states("qdd", qdd, self.n)
        self._same_length(q, qd, qdd)
        if self._compiled:  # one call: the kernel streams through any N
            return self.dynamics.inverse_dynamics_batch(q, qd, qdd)
        return self._stack([self.dynamics.inverse_dynamics_batch(*block)
                            for block in self._blocks(q, qd, qdd, chunk=_RNEA_CHUNK)], self.n)

    def regressor(self, q: Any, qd: Any, qdd: Any) -> np.ndarray:
        """Y(q, q̇, q̈) with P = Y π, π the arm's 12 n dynamic parameters: (n, 12 n) or (N, n, 12 n)
        (:mod:`lagrange_dynamics.dynamics.regressor`: the convention, names, the mapping back)."""
        from lagrange_dynamics.dynamics.regressor import compiled_regressor, stepped_regressor
        out = compiled_regressor(self.dynamics, q, qd, qdd) if self._compiled else None
        return out if out is not None else stepped_regressor(self.spec, q, qd, qdd)

    def gravity_forces(self, q: Any) -> np.ndarray:
        """U(q, 0) = −Y(q, 0): the torque that holds the arm still, (n,) or (N, n) [N m | N]."""
        if self._compiled:
            out = self.dynamics.gravity_one(q)
            if out is not None:
                return out
        if np.ndim(q) == 1:
            return np.array(self.dynamics.gravity_list(_single_list("q", q, self.n)))
        q, _ = as_states("q", q, self.n)
        if self._compiled:
            return self.dynamics.gravity_batch(q)
        return self._stack([self.dynamics.gravity_batch(qb) for (qb,) in self._blocks(q, chunk=_RNEA_CHUNK)], self.n)

    def forward_dynamics(self, q: Any, qd: Any, effort: Any) -> np.ndarray:
        """q̈ = M⁻¹ (P − U) by a linear solve (eq. 4): (n,) or (N, n) [rad/s² | m/s²].

        The compiled backend solves with the recursion's M (column k = M e_k) and U (= P(q, q̇, 0))
        for one state and a trajectory alike. The Python one does so for one state (~15× faster than
        the A/B/C construction and equal to it, tested) and uses the A/B/C mass matrix, batched, for a
        trajectory.
        """
        if self._compiled:
            out = self.dynamics.forward_dynamics_one(q, qd, effort)
            if out is not None:
                return out
        if self._compiled:
            qs, single = as_states("q", q, self.n)
            qds, _ = as_states("qd", qd, self.n)
            efforts, _ = as_states("effort", effort, self.n)
            self._same_length(qs, qds, efforts)
            out = self.dynamics.forward_dynamics_batch(qs, qds, efforts)
            return out[0] if single else out
        if np.ndim(q) == 1:
            ql, qdl = _single_list("q", q, self.n), _single_list("qd", qd, self.n)
            effort_list = _single_list("effort", effort, self.n)
            mass = np.array(self.generated.mass_matrix_list(ql))
            bias = self.generated.inverse_dynamics_list(ql, qdl, [0.0] * self.n)
            return np.linalg.solve(mass, np.subtract(effort_list, bias))
        q, single = as_states("q", q, self.n)
        qd, _ = as_states("qd", qd, self.n)
        effort, _ = as_states("effort", effort, self.n)
        self._same_length(q, qd, effort)
        bias = self.inverse_dynamics(q, qd, np.zeros_like(q))  # U = P(q, q̇, 0)
        out = lagrange.forward_dynamics(self.mass_matrix(q), bias, effort)
        return out[0] if single else out

    @staticmethod
    def _same_length(*arrays: np.ndarray) -> None:
        lengths = {a.shape[0] for a in arrays}
        if len(lengths) > 1:
            raise StateError(f"inputs have different numbers of samples: {sorted(lengths)}")

"""A device of one or more arms: joints in arm order, then link order."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from lagrange_dynamics.dynamics.chain import Chain, _single_list, as_states
from lagrange_dynamics.dynamics.compiled import compiled_backend, pack_device
from lagrange_dynamics.model import DeviceSpec
from lagrange_dynamics.model_files import read_device_file

__all__ = ["Device", "load_device"]


class Device:
    """All arms of a device.

    Attributes:
        spec: the description. arms: ordered ``{name: Chain}``. joint_names: every joint,
        arm order then link order. n: total joint count. effort_limit: (n,). revolute: (n,) bool
        (False: prismatic).
        position_limits: (n, 2) lower, upper [rad | m]; velocity_limit, acceleration_limit: (n,)
        (±inf / inf where the model sets none: the plausibility bounds of the cycle policy).
        slices: ``{arm name: slice}`` into the device joint vector.
    """

    def __init__(self, spec: DeviceSpec, backend: str | None = None) -> None:
        """``backend``: as :class:`Chain`'s (None: the fastest available)."""
        self.spec = spec
        self.name = spec.name
        self.arms: dict[str, Chain] = {arm.name: Chain(arm, backend) for arm in spec.arms}
        self.joint_names: tuple[str, ...] = tuple(j for c in self.arms.values() for j in c.joint_names)
        self.n = len(self.joint_names)
        self.slices: dict[str, slice] = {}
        start = 0
        for name, chain in self.arms.items():
            self.slices[name] = slice(start, start + chain.n)
            start += chain.n
        self.effort_limit = np.concatenate([c.effort_limit for c in self.arms.values()])
        self.revolute = np.concatenate([c.params.revolute > 0 for c in self.arms.values()])  # (n,) bool
        links = [link for arm in spec.arms for link in arm.links]
        self.position_limits = np.array([link.position_limits for link in links], float).reshape(self.n, 2)
        self.velocity_limit = np.array([link.velocity_limit for link in links], float)
        self.acceleration_limit = np.array([link.acceleration_limit for link in links], float)
        self._parts = [(self.slices[name], chain.dynamics) for name, chain in self.arms.items()]
        kernels = compiled_backend() if all(c.backend == "compiled" for c in self.arms.values()) else None
        self.backend = "compiled" if kernels else "python"
        self._packed = pack_device([chain.params for chain in self.arms.values()]) if kernels else None
        self._kernels = kernels

    def _compiled_one(self, kernel: str, *values: Any) -> np.ndarray | None:
        """One state through a compiled device kernel; None where there is none, or the input is not
        (n,) float64 C arrays of finite numbers (the general path converts or names it)."""
        if self._packed is None:
            return None
        out = np.empty(self.n)
        try:
            return out if getattr(self._kernels, kernel)(*values, self._packed, out) == 0 else None
        except TypeError:
            return None

    def units(self, order: int) -> list[str]:
        """Per joint, the unit of a position (order 0), velocity (1), acceleration (2) or effort (-1)."""
        table = {0: ("rad", "m"), 1: ("rad/s", "m/s"), 2: ("rad/s²", "m/s²"), -1: ("N m", "N")}[order]
        return [table[0] if r else table[1] for r in self.revolute]

    def __repr__(self) -> str:
        return f"Device({self.name!r}, arms={list(self.arms)}, n={self.n})"

    def inverse_dynamics(self, q: Any, qd: Any, qdd: Any) -> np.ndarray:
        """P = M q̈ + U for every joint: (n,) or (N, n) in ``joint_names`` order [N m | N]."""
        out = self._compiled_one("device_inverse_dynamics", q, qd, qdd)
        if out is not None:
            return out
        if np.ndim(q) == 1:
            ql, qdl, qddl = (_single_list(k, v, self.n) for k, v in (("q", q), ("qd", qd), ("qdd", qdd)))
            out: list[float] = []
            for part, gen in self._parts:
                out += gen.inverse_dynamics_list(ql[part], qdl[part], qddl[part])
            return np.array(out)
        q, _ = as_states("q", q, self.n)
        qd, _ = as_states("qd", qd, self.n)
        qdd, _ = as_states("qdd", qdd, self.n)
        return np.concatenate([chain.inverse_dynamics(q[:, s], qd[:, s], qdd[:, s])
                               for s, chain in zip(self.slices.values(), self.arms.values())], axis=1)

    def gravity_forces(self, q: Any) -> np.ndarray:
        """U(q, 0) for every joint: (n,) or (N, n) [N m | N]."""
        out = self._compiled_one("device_gravity", q)
        if out is not None:
            return out
        if np.ndim(q) == 1:
            ql = _single_list("q", q, self.n)
            out: list[float] = []
            for part, gen in self._parts:
                out += gen.gravity_list(ql[part])
            return np.array(out)
        q, _ = as_states("q", q, self.n)
        return np.concatenate([chain.gravity_forces(q[:, s])
                               for s, chain in zip(self.slices.values(), self.arms.values())], axis=1)

    def forward_dynamics(self, q: Any, qd: Any, effort: Any) -> np.ndarray:
        """q̈ = M⁻¹ (P − U) per arm: (n,) or (N, n)."""
        out = self._compiled_one("device_forward_dynamics", q, qd, effort)
        if out is not None:
            return out
        parts = [chain.forward_dynamics(np.asarray(q)[..., s], np.asarray(qd)[..., s], np.asarray(effort)[..., s])
                 for s, chain in zip(self.slices.values(), self.arms.values())]
        return np.concatenate(parts, axis=-1)


def load_device(path: str | Path) -> Device:
    """Load and validate a device model file (YAML; see README "Model file").

    Raises:
        ModelError: naming the file, arm, link and field of the first problem.
    """
    return Device(read_device_file(path))

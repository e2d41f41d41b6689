"""The recursion of :mod:`~.rnea_codegen` as one compiled kernel for every chain (a C extension).

Why this technique (issue 20). The generated straight-line Python folds each chain's constants,
which pays on the default device (axes x/y/z, diagonal inertias) but not on general chains, and its
interpreter cost bounds one state at several µs. ``_rnea.c`` is one generic recursive Newton–Euler
pass, the same formulas and frames (the equations are in :mod:`~.rnea_codegen`'s docstring), over a
chain's constants packed into one array (:func:`pack`), built once when the package is installed:

* nothing is generated or compiled per chain or at run time: a URDF on a topic needs no compiler,
  nothing compiles inside a control cycle, and importing it costs what loading a small shared
  library costs (the start-up figures: ``benchmarks/dynamics.py --startup``);
* the call goes through the buffer protocol and ``METH_FASTCALL`` (public CPython API), so its
  overhead from Python is a fraction of a µs; numba was tried first (same kernel) and dropped: its
  import and cache load added 1.4–1.7 s to every process on this machine (each node, each test);
* installing needs a C compiler (gcc; any ROS machine has one, as has this one); a pip user without
  one gets the package all the same (the extension is optional in ``setup.py``), and then, as with
  ``LAGRANGE_DYNAMICS_BACKEND=python``, :func:`compiled_backend` says so once and the generated
  Python runs, with the same results (tested to 1e-12);
* ``git clone`` + pytest from the source tree: ``test/conftest.py`` builds it in place first.

Entry points: P, gravity, M (its columns by the recursion), forward dynamics, and the regressor Y
(one pass, :mod:`~.regressor`'s convention). Arrays: q, q̇, q̈ (n,) or (N, n) float64,
C-contiguous; P out the same shape [N m | N], M (N, n, n), Y (N, n, 12 n).
"""

from __future__ import annotations

import os
import sys

import numpy as np

from lagrange_dynamics.dynamics.parameters import ChainParameters

__all__ = ["CompiledDynamics", "compiled_backend", "backend_notice", "pack", "pack_device", "BACKEND_VARIABLE"]

#: the environment variable that forces a backend: ``python`` (the generated code) or ``compiled``
BACKEND_VARIABLE = "LAGRANGE_DYNAMICS_BACKEND"
#: numbers per joint of :func:`pack`'s layout, which the kernel must read the same way (_rnea.c's PER_JOINT)
PER_JOINT = 59


def pack(params: ChainParameters) -> np.ndarray:
    """One chain's constants as the kernel reads them: a flat (59 n + 3,) array in the order of
    ``_rnea.c``'s ``unpack`` (E_i = k0 + cos q_i kc + sin q_i ks; a0 = −R_0ᵀ g the base's acceleration)."""
    k0, kc, ks = params.joint_rotation_terms()
    parts = (k0, kc, ks, params.axis, params.revolute, params.mass, params.inertia, params.r_a, params.r_e,
             params.origin, params.viscous, params.coulomb, params.coulomb_velocity,
             -(params.base_rotation.T @ params.gravity))
    packed = np.concatenate([np.asarray(part, dtype=np.float64).ravel() for part in parts])
    assert packed.size == PER_JOINT * params.n + 3  # _rnea.c's PER_JOINT
    return packed


def pack_device(chains: list[ChainParameters]) -> np.ndarray:
    """Several chains (a device's arms, in its joint order) as one flat array: their count, each n,
    then each :func:`pack`."""
    return np.concatenate([[float(len(chains))], [float(c.n) for c in chains]] + [pack(c) for c in chains])


_KERNELS = None
_NOTICE: list[str] = []
#: the extension's limit on joints per arm (stack work arrays): longer chains use the Python path
MAX_JOINTS = 64


def compiled_backend():
    """The compiled kernel module, or None (then the generated Python): not built, or
    ``LAGRANGE_DYNAMICS_BACKEND=python``. The reason is printed once to stderr where it was not asked for."""
    global _KERNELS
    if _KERNELS is not None or _NOTICE:
        return _KERNELS
    if os.environ.get(BACKEND_VARIABLE, "compiled") == "python":
        _NOTICE.append(f"{BACKEND_VARIABLE}=python: the generated Python dynamics")
        return None
    try:
        from lagrange_dynamics.dynamics import _rnea
    except ImportError as exc:
        _NOTICE.append(f"the compiled dynamics kernel is not built ({exc}; it needs a C compiler when the package "
                       "is installed): the generated Python dynamics, the same results, slower")
        print(f"lagrange_dynamics: {_NOTICE[0]}", file=sys.stderr)
        return None
    built = getattr(_rnea, "PER_JOINT", None)
    if built != PER_JOINT:  # an extension built from an older _rnea.c (a source tree not rebuilt): never used
        _NOTICE.append(f"the compiled dynamics kernel {_rnea.__file__} reads {built} numbers per joint where this "
                       f"version packs {PER_JOINT} (built from an older source: reinstall the package): the "
                       "generated Python dynamics, the same results, slower")
        print(f"lagrange_dynamics: {_NOTICE[0]}", file=sys.stderr)
        return None
    _KERNELS = _rnea
    return _KERNELS


def backend_notice() -> str:
    """Why the Python backend is in use, or "" when the compiled one is."""
    return _NOTICE[0] if _NOTICE else ""


class CompiledDynamics:
    """The :class:`~.rnea_codegen.GeneratedDynamics` interface on the compiled kernel: lists in and
    out for one state (as the node's cycle calls it), (N, n) arrays for a trajectory. The ``*_one``
    methods take one state as (n,) float64 C arrays and return None for anything else (another
    shape or type, a non-finite value): the caller's general path then converts it or names it."""

    def __init__(self, params: ChainParameters, kernels) -> None:
        self.n = params.n
        self.packed = pack(params)
        self._k = kernels

    def inverse_dynamics_one(self, q, qd, qdd) -> np.ndarray | None:
        out = np.empty(self.n)
        try:
            return out if self._k.inverse_dynamics(q, qd, qdd, self.packed, out) == 0 else None
        except TypeError:  # not float64 C buffers
            return None

    def gravity_one(self, q) -> np.ndarray | None:
        out = np.empty(self.n)
        try:
            return out if self._k.gravity(q, self.packed, out) == 0 else None
        except TypeError:
            return None

    def forward_dynamics_one(self, q, qd, effort) -> np.ndarray | None:
        out = np.empty(self.n)
        try:
            return out if self._k.forward_dynamics(q, qd, effort, self.packed, out) == 0 else None
        except TypeError:
            return None

    def inverse_dynamics_list(self, q, qd, qdd) -> list[float]:
        out = np.empty(self.n)
        _check(self._k.inverse_dynamics(_v(q), _v(qd), _v(qdd), self.packed, out))
        return out.tolist()

    def gravity_list(self, q) -> list[float]:
        out = np.empty(self.n)
        _check(self._k.gravity(_v(q), self.packed, out))
        return out.tolist()

    def mass_matrix_list(self, q) -> list[list[float]]:
        out = np.empty((self.n, self.n))
        _check(self._k.mass_matrix(_v(q), self.packed, out))
        return out.tolist()

    def inverse_dynamics_batch(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        out = np.empty(np.shape(q))
        _check(self._k.inverse_dynamics(_c(q), _c(qd), _c(qdd), self.packed, out))
        return out

    def gravity_batch(self, q: np.ndarray) -> np.ndarray:
        out = np.empty(np.shape(q))
        _check(self._k.gravity(_c(q), self.packed, out))
        return out

    def mass_matrix_batch(self, q: np.ndarray) -> np.ndarray:
        out = np.empty((np.shape(q)[0], self.n, self.n))
        _check(self._k.mass_matrix(_c(q), self.packed, out))
        return out

    def regressor_batch(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Y (N, n, 12 n) for states (N, n) (dynamics/regressor.py's convention)."""
        out = np.empty(np.shape(q) + (12 * self.n,))
        _check(self._k.regressor(_c(q), _c(qd), _c(qdd), self.packed, out))
        return out

    def forward_dynamics_batch(self, q: np.ndarray, qd: np.ndarray, effort: np.ndarray) -> np.ndarray:
        out = np.empty(np.shape(q))
        _check(self._k.forward_dynamics(_c(q), _c(qd), _c(effort), self.packed, out))
        return out


def _v(values) -> np.ndarray:
    return np.array(values, dtype=np.float64)


def _check(status: int) -> None:
    """A shape the callers should have checked is a bug, said so. A non-finite input is not an
    error here: P is NaN as on the Python path, and the cycle's finiteness rule zeroes it (forward
    dynamics is the exception: the callers have refused non-finite input before)."""
    if status == 1:
        raise ValueError("compiled dynamics: an array of another shape than the chain's")


def _c(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)

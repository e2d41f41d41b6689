"""J(q)ᵀ w for one state on Python floats: the force feedback of the node's cycle.

The batched form is :meth:`~lagrange_dynamics.dynamics.chain.Chain.jacobian` (numpy, (N, 6, n));
for one state its numpy calls cost ~300 µs per arm (measured: 671 µs per 1 kHz cycle of the two
arms with a wrench each, 29 µs without; the node then answered 750 of 1000 states a second,
issue 27). Here the same forward kinematics (:mod:`~.kinematics`, its convention) runs on Python
floats with the chain's constants unpacked once, as the generated dynamics do
(:mod:`~.rnea_codegen`, ``math`` backend). Equal to the numpy form to rounding
(``test/test_wrench_torques.py``, against Pinocchio through the Jacobian's own tests).

The wrench w = (f, m) [N, N m] acts at the tool point with its axes those of ``frame`` (``base``:
the arm's base frame, ``tool``: the tool frame, ``world``: the device frame); in world axes
(f_w, m_w) = (A f, A m) with A that frame's rotation, and the torque of joint i is
``linear_i · f_w + angular_i · m_w`` with the Jacobian's columns (revolute: W_i × (p − O_i), W_i;
prismatic: W_i, 0).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from lagrange_dynamics.dynamics.parameters import ChainParameters

__all__ = ["WrenchTorques"]

Mat = tuple[float, ...]  # a 3×3 matrix, row-major, 9 floats
Vec = tuple[float, float, float]


def _mat(m) -> Mat:
    return tuple(float(v) for v in np.asarray(m, float).reshape(9))


def _vec(v) -> Vec:
    a = np.asarray(v, float).reshape(3)
    return float(a[0]), float(a[1]), float(a[2])


def _mm(a: Mat, b: Mat) -> Mat:
    return (a[0] * b[0] + a[1] * b[3] + a[2] * b[6], a[0] * b[1] + a[1] * b[4] + a[2] * b[7],
            a[0] * b[2] + a[1] * b[5] + a[2] * b[8],
            a[3] * b[0] + a[4] * b[3] + a[5] * b[6], a[3] * b[1] + a[4] * b[4] + a[5] * b[7],
            a[3] * b[2] + a[4] * b[5] + a[5] * b[8],
            a[6] * b[0] + a[7] * b[3] + a[8] * b[6], a[6] * b[1] + a[7] * b[4] + a[8] * b[7],
            a[6] * b[2] + a[7] * b[5] + a[8] * b[8])


def _mv(a: Mat, v: Sequence[float]) -> Vec:
    return (a[0] * v[0] + a[1] * v[1] + a[2] * v[2], a[3] * v[0] + a[4] * v[1] + a[5] * v[2],
            a[6] * v[0] + a[7] * v[1] + a[8] * v[2])


class WrenchTorques:
    """J(q)ᵀ w of one chain for one state (module docstring).

    Args:
        params: the chain's parameters. tool_offset: (3,) the tool point from the last link's end
            point, in the last link's frame [m]. tool_matrix: (3, 3) the tool axes in the last
            link's frame. base_matrix: (3, 3) the base frame's axes in the device frame.
    """

    def __init__(self, params: ChainParameters, tool_offset, tool_matrix, base_matrix) -> None:
        k0, kc, ks = params.joint_rotation_terms()
        self.n = params.n
        self._joints = [(_mat(k0[i]), _mat(kc[i]), _mat(ks[i]), _vec(params.origin[i] @ params.axis[i]),
                         float(params.revolute[i]), _vec(params.r_a[i]), _vec(params.r_e[i])) for i in range(self.n)]
        self._base_rotation = _mat(params.base_rotation)
        self._tool_offset = _vec(np.asarray(params.r_e[-1], float) + np.asarray(tool_offset, float))
        self._tool_matrix = _mat(tool_matrix)
        self._base_matrix = _mat(base_matrix)

    def torques(self, q: Sequence[float], wrench: Sequence[float], frame: str, scale: float = 1.0) -> list[float]:
        """``scale`` · J(q)ᵀ w: (n,) [N m | N] for q (n,) [rad | m], w (6,) = force [N], torque [N m]
        in ``frame``'s axes (``base``, ``tool`` or ``world``)."""
        r_prev = self._base_rotation
        nx = ny = nz = cx = cy = cz = 0.0  # COM_{i−1} + R_{i−1} r̄_e,{i−1}: the base origin for i = 1
        axes, points = [], []
        for (k0, kc, ks, u, revolute, r_a, r_e), q_i in zip(self._joints, q):
            c, s = math.cos(q_i), math.sin(q_i)
            joint = tuple(a + c * b + s * d for a, b, d in zip(k0, kc, ks))
            w = _mv(r_prev, u)
            r_i = _mm(r_prev, joint)
            slide = (1.0 - revolute) * q_i
            ox, oy, oz = nx + slide * w[0], ny + slide * w[1], nz + slide * w[2]
            ra = _mv(r_i, r_a)
            cx, cy, cz = ox - ra[0], oy - ra[1], oz - ra[2]
            re = _mv(r_i, r_e)
            nx, ny, nz = cx + re[0], cy + re[1], cz + re[2]
            axes.append((w, revolute))
            points.append((ox, oy, oz))
            r_prev = r_i
        off = _mv(r_prev, self._tool_offset)  # the tool point: COM_n + R_n (r̄_e,n + tool offset)
        px, py, pz = cx + off[0], cy + off[1], cz + off[2]
        if frame == "tool":
            rotation = _mm(r_prev, self._tool_matrix)
        elif frame == "base":
            rotation = self._base_matrix
        elif frame == "world":
            rotation = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
        else:
            raise ValueError(f"frame: {frame!r} is not one of world, base, tool")
        fx, fy, fz = _mv(rotation, wrench[0:3])
        mx, my, mz = _mv(rotation, wrench[3:6])
        out = []
        for ((wx, wy, wz), revolute), (ox, oy, oz) in zip(axes, points):
            if revolute:
                lx, ly, lz = px - ox, py - oy, pz - oz
                linear = (wy * lz - wz * ly) * fx + (wz * lx - wx * lz) * fy + (wx * ly - wy * lx) * fz
                out.append(scale * (linear + wx * mx + wy * my + wz * mz))
            else:
                out.append(scale * (wx * fx + wy * fy + wz * fz))
        return out

"""Forward kinematics of a serial chain, batched over samples (design.md §1).

Convention, written once: the world frame is the device frame; R_0 is the arm's base rotation.
For joint i (1-based in the seed, 0-based in code):

    E_i   = origin_i · Rot(u_i, S_i q_i)            joint rotation (eq. 8, corrected: S_i)
    R_i   = R_{i−1} E_i                             link orientation (eq. 7)
    W_i   = R_{i−1} origin_i u_i                    world joint axis; a_i = S_i W_i (eq. 10)
    O_i   = COM_{i−1} + R_{i−1} r̄_e,{i−1} + (1 − S_i) q_i W_i      (O_1 = (1 − S_1) q_1 W_1)
    COM_i = O_i − R_i r̄_a,i                                         (eq. 12, corrected)

Shapes: q is (N, n); outputs carry a leading N. The base position only shifts every point and
does not enter the dynamics, so points are relative to the arm's base origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lagrange_dynamics.dynamics.parameters import ChainParameters

__all__ = ["ChainKinematics", "cross", "forward_kinematics"]


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (size 3), broadcasting; cheaper than ``np.cross``."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


@dataclass(frozen=True)
class ChainKinematics:
    """Poses of every link for N samples.

    Attributes:
        rotation: (N, n, 3, 3) R_i.  axis: (N, n, 3) W_i.  angular_axis: (N, n, 3) a_i = S_i W_i.
        joint_point: (N, n, 3) O_i [m].  com: (N, n, 3) COM_i [m].
    """

    rotation: np.ndarray
    axis: np.ndarray
    angular_axis: np.ndarray
    joint_point: np.ndarray
    com: np.ndarray


def forward_kinematics(params: ChainParameters, q: np.ndarray) -> ChainKinematics:
    """Link orientations, joint axes, joint points and COMs for q: (N, n) [rad | m]."""
    N, n = q.shape
    k0, kc, ks = params.joint_rotation_terms()
    cos, sin = np.cos(q), np.sin(q)
    rotation = np.empty((N, n, 3, 3))
    axis = np.empty((N, n, 3))
    joint_point = np.empty((N, n, 3))
    com = np.empty((N, n, 3))
    r_prev = np.broadcast_to(params.base_rotation, (N, 3, 3))
    next_point = np.zeros((N, 3))  # COM_{i−1} + R_{i−1} r̄_e,{i−1}; the base origin for i = 1
    for i in range(n):
        joint = k0[i] + cos[:, i, None, None] * kc[i] + sin[:, i, None, None] * ks[i]
        w_i = r_prev @ (params.origin[i] @ params.axis[i])
        r_i = r_prev @ joint
        o_i = next_point + ((1.0 - params.revolute[i]) * q[:, i])[:, None] * w_i
        c_i = o_i - r_i @ params.r_a[i]
        rotation[:, i], axis[:, i], joint_point[:, i], com[:, i] = r_i, w_i, o_i, c_i
        next_point = c_i + r_i @ params.r_e[i]
        r_prev = r_i
    return ChainKinematics(rotation, axis, axis * params.revolute[None, :, None], joint_point, com)

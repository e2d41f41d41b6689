"""Numeric chain parameters: an :class:`~lagrange_dynamics.model.ArmSpec` as stacked arrays.

Shapes: n = number of joints. Everything is float64 and read-only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lagrange_dynamics.errors import ModelError
from lagrange_dynamics.model import ArmSpec

__all__ = ["ChainParameters"]


def _frozen(array: np.ndarray) -> np.ndarray:
    array = np.ascontiguousarray(array, dtype=float)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class ChainParameters:
    """The constants of one serial chain, in the seed's symbols.

    Attributes:
        revolute: (n,) the seed's S_i: 1.0 revolute, 0.0 prismatic.
        axis: (n, 3) unit joint axis u_i in the frame of link i−1 (after ``origin``).
        origin: (n, 3, 3) fixed rotation of joint i's frame relative to link i−1.
        mass: (n,) m_i [kg].
        inertia: (n, 3, 3) J̃_i about the COM in the link frame [kg m²].
        r_a: (n, 3) link frame, COM → joint i [m].  r_e: (n, 3) link frame, COM → joint i+1 [m].
        base_rotation: (3, 3) R_0, the arm base orientation in the device frame.
        gravity: (3,) gravity acceleration in the device frame [m/s²].
        viscous, coulomb: (n,) friction coefficients; coulomb_velocity: (n,) the Coulomb term's tanh
            width [rad/s | m/s], 0 = sign (dynamics/friction.py). effort_limit: (n,) [N m | N], inf = none.
    """

    revolute: np.ndarray
    axis: np.ndarray
    origin: np.ndarray
    mass: np.ndarray
    inertia: np.ndarray
    r_a: np.ndarray
    r_e: np.ndarray
    base_rotation: np.ndarray
    gravity: np.ndarray
    viscous: np.ndarray
    coulomb: np.ndarray
    effort_limit: np.ndarray
    coulomb_velocity: np.ndarray = None  # (n,); from_spec always sets it

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.mass.shape[0])

    @classmethod
    def from_spec(cls, spec: ArmSpec) -> "ChainParameters":
        """Stack the validated link descriptions of one arm.

        Raises:
            ModelError: a number the dynamics use is not finite (a spec built by hand, not read from a
                file): naming the arm, link and field. Nothing non-finite reaches the generated code.
        """
        links = spec.links
        for field_name in ("axis", "mass", "inertia", "r_a", "r_e", "viscous_friction", "coulomb_friction",
                           "coulomb_velocity"):
            for link in links:
                if not np.isfinite(np.asarray(getattr(link, field_name), float)).all():
                    raise ModelError(f"arm '{spec.name}': link {link.joint}: field '{field_name}' is not finite")
        for link in links:
            if not np.isfinite(link.origin_matrix).all():
                raise ModelError(f"arm '{spec.name}': link {link.joint}: field 'origin' is not finite")
        for field_name, value in (("base", spec.base_matrix), ("gravity", spec.gravity)):
            if not np.isfinite(np.asarray(value, float)).all():
                raise ModelError(f"arm '{spec.name}': field '{field_name}' is not finite")
        return cls(
            revolute=_frozen([1.0 if link.is_revolute else 0.0 for link in links]),
            axis=_frozen([link.axis for link in links]),
            origin=_frozen([link.origin_matrix for link in links]),
            mass=_frozen([link.mass for link in links]),
            inertia=_frozen([link.inertia for link in links]),
            r_a=_frozen([link.r_a for link in links]),
            r_e=_frozen([link.r_e for link in links]),
            base_rotation=_frozen(spec.base_matrix),
            gravity=_frozen(spec.gravity),
            viscous=_frozen([link.viscous_friction for link in links]),
            coulomb=_frozen([link.coulomb_friction for link in links]),
            effort_limit=_frozen([link.effort_limit for link in links]),
            coulomb_velocity=_frozen([link.coulomb_velocity for link in links]),
        )

    def joint_rotation_terms(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Split each joint rotation E_i = origin_i · Rot(u_i, S_i q_i) as K0 + cos(q) Kc + sin(q) Ks.

        Rodrigues: Rot(u, θ) = u uᵀ + cos θ (I − u uᵀ) + sin θ [u]×. For a prismatic joint
        E_i = origin_i (K0 = origin, Kc = Ks = 0): it does not rotate the frame.

        Returns:
            K0, Kc, Ks: each (n, 3, 3).
        """
        u = self.axis
        outer = np.einsum("ni,nj->nij", u, u)
        skew = np.zeros((self.n, 3, 3))
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -u[:, 2], u[:, 1], -u[:, 0]
        skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = u[:, 2], -u[:, 1], u[:, 0]
        s = self.revolute[:, None, None]
        k0 = self.origin @ (s * outer + (1.0 - s) * np.eye(3))
        kc = self.origin @ (s * (np.eye(3) - outer))
        ks = self.origin @ (s * skew)
        return k0, kc, ks

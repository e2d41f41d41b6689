"""The simulated device's own model: the controller's model with honest errors.

A real device never matches its model. :func:`perturbed_spec` scales every link's mass and
inertia and adds a payload (a point mass) on each arm's end link; COM, ``r_a``/``r_e`` and the
inertia tensor are recombined exactly (parallel-axis theorem).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np

from lagrange_dynamics.model import DeviceSpec, LinkSpec

__all__ = ["perturbed_spec", "with_point_mass"]


def with_point_mass(link: LinkSpec, mass: float, offset: Sequence[float]) -> LinkSpec:
    """The link with a point mass [kg] added at ``offset`` [m] from its COM (link frame)."""
    if mass <= 0.0:
        return link
    r = np.asarray(offset, float)
    total = link.mass + mass
    shift = mass * r / total  # old COM → new COM
    def parallel(m: float, d: np.ndarray) -> np.ndarray:
        return m * (d @ d * np.eye(3) - np.outer(d, d))
    inertia = np.asarray(link.inertia) + parallel(link.mass, shift) + parallel(mass, r - shift)
    return replace(link, mass=total, inertia=tuple(tuple(row) for row in inertia.tolist()),
                   r_a=tuple((np.asarray(link.r_a) - shift).tolist()),
                   r_e=tuple((np.asarray(link.r_e) - shift).tolist()))


def perturbed_spec(spec: DeviceSpec, mass_error: float = 0.1, payload_kg: float = 0.2,
                   payload_offset: Sequence[float] = (0.0, 0.0, 0.05)) -> DeviceSpec:
    """The device with masses and inertias scaled by (1 + mass_error) and a payload on every end link."""
    arms = []
    for arm in spec.arms:
        links = [replace(link, mass=link.mass * (1.0 + mass_error),
                         inertia=tuple(tuple(v * (1.0 + mass_error) for v in row) for row in link.inertia))
                 for link in arm.links]
        links[-1] = with_point_mass(links[-1], payload_kg, payload_offset)
        arms.append(replace(arm, links=tuple(links)))
    return DeviceSpec(spec.name + "_plant", tuple(arms), spec.gravity, spec.source)

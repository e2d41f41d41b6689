"""lagrange_dynamics: the seed's Lagrangian inverse dynamics for serial arms, with ROS 2 around it.

The dynamics (``Chain``, ``Device``, ``load_device``) use numpy only; ROS lives in
``lagrange_dynamics.ros`` and is imported only by the node and its tools.
"""

from lagrange_dynamics.dynamics import Chain, Device, load_device
from lagrange_dynamics.errors import LagrangeError, ModelError, StateError
from lagrange_dynamics.model import ArmSpec, DeviceSpec, LinkSpec
from lagrange_dynamics.resources import default_model_path

__all__ = [
    "ArmSpec",
    "Chain",
    "Device",
    "DeviceSpec",
    "LagrangeError",
    "LinkSpec",
    "ModelError",
    "StateError",
    "default_model_path",
    "load_device",
]

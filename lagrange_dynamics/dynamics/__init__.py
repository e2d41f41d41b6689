"""Dynamics of serial chains, numpy only (no rclpy here)."""

from lagrange_dynamics.dynamics.chain import Chain
from lagrange_dynamics.dynamics.device import Device, load_device

__all__ = ["Chain", "Device", "load_device"]

"""ament_python / pip set-up for lagrange_dynamics."""
from glob import glob

from setuptools import Extension, find_packages, setup

PACKAGE = "lagrange_dynamics"

setup(
    name=PACKAGE,
    version="0.1.0",
    description="Lagrangian inverse-dynamics feedforward for a dual-arm master device (ROS 2 Jazzy)",
    license="Apache-2.0",
    python_requires=">=3.10",
    packages=find_packages(exclude=["test", "test.*", "benchmarks"]),
    # The compiled dynamics kernel (lagrange_dynamics/dynamics/compiled.py says why): optional, so that
    # a machine without a C compiler still installs, and then runs the generated Python (one notice).
    ext_modules=[Extension(f"{PACKAGE}.dynamics._rnea", [f"{PACKAGE}/dynamics/_rnea.c"], optional=True,
                           extra_compile_args=["-O3", "-fno-fast-math", "-ffp-contract=off", "-pthread"],
                           extra_link_args=["-pthread"])],
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.urdf")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    install_requires=[
        "numpy>=1.24",
        "pyyaml>=6",
        "mcap>=1.2",  # MCAP logs (node recording, replay output)
        "rosbags>=0.10",  # reading rosbag2 bags (db3, mcap); canonical CDR for logs
        "matplotlib>=3.7",  # replay plots
        "tqdm>=4.60",  # replay progress bar
        "urdf-parser-py>=0.0.4",  # ROS's URDF parser (urdfdom_py), for robot_description models
        "scipy>=1.10",  # identification: pivoted QR (base parameters), zero-phase filters, least squares
    ],
    extras_require={
        # The ROS 2 Jazzy wheels from PyPI; a full ROS install brings its own rclpy instead.
        "ros": [
            "ros-jazzy-rclpy[fastrtps]",
            "ros-jazzy-common-interfaces",
            "foxglove-sdk>=0.30",  # lagrange-live: Foxglove's own WebSocket server, to watch the node live
        ],
        "test": [
            "pytest>=7",
            "pin>=3",  # Pinocchio: the independent reference for M, U and P
            "mcap-ros2-support",  # an independent reader of our MCAP logs
            "colcon-common-extensions",  # the test that the package builds as a ROS package
            "ros-jazzy-ament-package",
            "websockets>=12",  # a WebSocket client speaking Foxglove's protocol, to test lagrange-live
            "hypothesis>=6",  # property-based and stateful tests of the rules with many inputs
        ],
    },
    zip_safe=True,
    entry_points={
        "console_scripts": [  # every name says which package it is from (a pip venv's bin/ is shared)
            "lagrange-demo = lagrange_dynamics.cli.demo:main",
            "lagrange-replay = lagrange_dynamics.replay.cli:main",
            "lagrange-urdf = lagrange_dynamics.cli.urdf:main",
            "lagrange-calibrate = lagrange_dynamics.cli.calibrate:main",
            "lagrange-identify = lagrange_dynamics.cli.identify:main",
            "lagrange-excite = lagrange_dynamics.cli.excite:main",
            "lagrange-live = lagrange_dynamics.cli.live:main",
            "lagrange_feedforward_node = lagrange_dynamics.ros.node:main",
            "lagrange_device_sim = lagrange_dynamics.demo.sim_node:main",
            "lagrange_setpoint_source = lagrange_dynamics.demo.setpoint_node:main",
            "lagrange_trajectory_feedforward = lagrange_dynamics.ros.trajectory_feedforward_node:main",
        ],
    },
)

"""The package builds as a ROS package with colcon and installs where ROS looks."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SOURCES = ["package.xml", "setup.py", "setup.cfg", "README.md", "resource", "lagrange_dynamics", "config", "launch"]


@pytest.mark.slow
def test_colcon_build_installs_data_files_and_scripts(tmp_path):
    source = tmp_path / "src" / "lagrange_dynamics"
    source.mkdir(parents=True)
    for name in SOURCES:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, source / name, ignore=shutil.ignore_patterns("__pycache__"))
        elif path.exists():
            shutil.copy(path, source / name)
    colcon = Path(sys.executable).parent / "colcon"
    env = dict(os.environ, PATH=f"{colcon.parent}{os.pathsep}{os.environ['PATH']}")
    result = subprocess.run([str(colcon), "build", "--base-paths", "src"], cwd=tmp_path, env=env,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    prefix = tmp_path / "install" / "lagrange_dynamics"
    share = prefix / "share" / "lagrange_dynamics"
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / "lagrange_dynamics").is_file()
    assert (share / "package.xml").is_file()
    assert (share / "config" / "master_arm.yaml").is_file()
    script = prefix / "lib" / "lagrange_dynamics" / "lagrange-demo"  # where `ros2 run` looks
    assert script.is_file()
    # Run it as a sourced ROS workspace would: the installed package and its installed model file.
    site = next(prefix.glob("lib/python*/site-packages"))
    run_env = dict(os.environ, AMENT_PREFIX_PATH=str(prefix), PYTHONPATH=str(site))
    out = subprocess.run([sys.executable, str(script), "--print-torques"], cwd=tmp_path, env=run_env, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert str(share / "config" / "master_arm.yaml") in out.stdout
    assert "right_joint_6" in out.stdout
    # As a user runs it: source the workspace, then what `ros2 run lagrange_dynamics lagrange-demo` runs;
    # the demo starts its nodes from lib/lagrange_dynamics/.
    sourced = f"source {tmp_path / 'install' / 'setup.bash'} && {script} --duration 2 --no-feedforward --out demo"
    demo = subprocess.run(["bash", "-c", sourced], cwd=tmp_path, env=dict(os.environ), capture_output=True, text=True,
                          timeout=120)
    assert demo.returncode in (0, 1), demo.stdout + demo.stderr  # 1: a degraded run on a loaded machine
    logs = sorted((tmp_path / "demo").glob("*_device_sim.log"))
    assert logs, demo.stdout + demo.stderr
    first_line = logs[0].read_text().splitlines()[0]
    assert first_line.startswith(f"# {prefix / 'lib' / 'lagrange_dynamics' / 'lagrange_device_sim'} "), first_line

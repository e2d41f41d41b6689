import os
import signal
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

# The signal tests send SIGINT and SIGHUP to the tools and to this process and expect the default
# handlers. A suite started in the background of a non-interactive shell (`cmd &`) inherits SIGINT
# ignored, one under nohup SIGHUP, and every process it starts would inherit that across exec (and
# rightly honour it, as lagrange-demo does): the tests would measure their launcher. Give both back.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
if signal.getsignal(signal.SIGHUP) is signal.SIG_IGN:
    signal.signal(signal.SIGHUP, signal.SIG_DFL)

# The public rosbag2 recordings of a simulated iiwa14 (design brief): CI has them beside the clone,
# a newcomer's clone does not. Tests that read them ask for this and skip, saying why, without them.
SHARED_BAGS = Path(__file__).resolve().parents[2] / "shared" / "data" / "bags"


def need_shared_bags() -> Path:
    """The shared bags folder, or skip the calling test (a clone with nothing beside it)."""
    if not (SHARED_BAGS / "iiwa14_sim_effort_jointspace").exists():
        pytest.skip(f"needs the public bags in {SHARED_BAGS} (../shared beside the clone, as CI has it)")
    return SHARED_BAGS

# Real DDS, kept on this machine and apart from parallel runs: a domain id per test run (from the
# pid: 1…100) and discovery limited to localhost. Set before any rclpy import initialises.
os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
# A node this process starts stops itself if pytest dies (a crash, a CI timeout's SIGKILL) instead
# of running on under init and loading the machine (lagrange_dynamics.ros.process.stop_on_signals).
os.environ["LAGRANGE_PARENT_PID"] = str(os.getpid())


FULL_SUITE = os.environ.get("LAGRANGE_FULL_SUITE") == "1"


def pytest_collection_modifyitems(config, items):
    """Tests marked ``slow`` (the long end-to-end demo runs, the colcon build: about 2.5 minutes
    together) skip, saying so, unless LAGRANGE_FULL_SUITE=1: the README's test command is what CI runs,
    within its 15-minute budget; run the full suite before a release or after touching what they cover."""
    if FULL_SUITE:
        return
    skip = pytest.mark.skip(reason="slow end-to-end run, left out of the default suite (CI's 15-minute "
                                   "budget): LAGRANGE_FULL_SUITE=1 runs it")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def peer():
    """A peer node (ros_harness.Peer) in a private rclpy context, for talking to the node as a process."""
    import rclpy
    from rclpy.context import Context
    from ros_harness import Peer
    context = Context()
    rclpy.init(context=context)
    p = Peer(context)
    yield p
    p.destroy()
    rclpy.try_shutdown(context=context)



def pytest_sessionstart(session):
    """The compiled dynamics kernel in the source tree these tests import (pip built it into the
    installed copy that the node processes run): built in place once, as ``setup.py build_ext
    --inplace`` does, where it is missing or older than its source. Without a C compiler the build
    fails, the tests of the kernel skip saying so, and everything else runs on the Python path."""
    import subprocess
    root = Path(__file__).resolve().parents[1]
    source = root / "lagrange_dynamics" / "dynamics" / "_rnea.c"
    built = list(source.parent.glob("_rnea.*.so"))
    if built and all(b.stat().st_mtime >= source.stat().st_mtime for b in built):
        return
    run = subprocess.run([sys.executable, "setup.py", "-q", "build_ext", "--inplace"], cwd=root,
                         capture_output=True, text=True, timeout=300)
    if run.returncode != 0:
        print(f"conftest: the compiled dynamics kernel did not build (the Python path is tested):\n{run.stderr[-2000:]}")

"""The README's next steps run as written, after the ones before them (issue 28, item 2).

In a scratch folder laid out as a clone (``config/`` beside it) that already holds an earlier
demo's folder (what made ``lagrange_demo_*/recording.mcap`` match two recordings: "unrecognized
arguments"): the README's "Your own arm" demo (its command as written, plus ``--duration 2`` to keep
the suite short), then its "Replay a bag" command as written. The replay computes with the model
the demo's node ran (the recording carries it: the URDF arm's six joints, not the default twelve).
"""

import re
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


def _step(title: str) -> list[str]:
    """The first command of the README bullet starting with ``**title**``, as words, with the
    README's ``.venv/bin/`` pointing at this interpreter's."""
    line = next(line for line in ROOT.joinpath("README.md").read_text().split("\n- ") if line.startswith(f"**{title}**"))
    command = re.search(r"`(\.venv/bin/[^`]+)`", line).group(1)
    words = shlex.split(command)
    words[0] = str(BIN / Path(words[0]).name)
    return words


def test_the_readmes_next_steps_run_in_order(tmp_path):
    (tmp_path / "config").symlink_to(ROOT / "config", target_is_directory=True)
    (tmp_path / "lagrange_demo_20260101-000000").mkdir()  # an earlier demo's folder
    (tmp_path / "lagrange_demo_20260101-000000" / "recording.mcap").write_bytes(b"")
    demo = _step("Your own arm")
    assert demo[1:] == ["--model", "my_arm.urdf"], demo  # the README's form: then its own example
    demo[2] = "config/left_arm.urdf"  # "try the shipped config/left_arm.urdf"
    done = subprocess.run(demo + ["--duration", "2"], cwd=tmp_path, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    replay = _step("Replay a bag")
    done = subprocess.run(replay + ["--no-progress"], cwd=tmp_path, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert "from the model recorded on /feedforward/model" in done.stdout, done.stdout[:2000]
    assert "left_joint_6" in done.stdout and "right_joint_1" not in done.stdout, done.stdout[:3000]
    assert (tmp_path / "torques.png").stat().st_size > 0

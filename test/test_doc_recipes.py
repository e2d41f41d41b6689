"""Doc recipes run as written (issue 18 point 4): the commands are taken from the pages
themselves, with only ``.venv/bin/`` pointed at this interpreter's bin folder and output paths
moved into the test's folder."""

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from rclpy.parameter_client import AsyncParameterClient
from test_safety_process import running_node

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


def code_after(page: str, marker: str) -> str:
    """The first code block after ``marker`` in doc/<page> (fenced, or indented by four spaces)."""
    text = (ROOT / "doc" / page).read_text().split(marker, 1)[1]
    fenced = re.match(r"\s*```\w*\n(.*?)```", text, flags=re.S)
    if fenced:
        return fenced.group(1)
    lines = text.split("\n\n    ", 1)[1].split("\n\n")[0]
    return "    " + lines


def as_here(command: str) -> str:
    return command.replace(".venv/bin/", f"{BIN}/")


def test_the_pip_only_parameter_set_changes_the_running_node(tmp_path, peer):
    script = as_here(code_after("nodes.md", "<!-- tested: set-parameters -->"))
    assert "mode:=compensation compensation_friction:=0.5" in script
    with running_node(tmp_path, peer, "state_timeout: 1.0"):
        done = subprocess.run(["bash", "-c", script], capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert done.returncode == 0 and done.stdout.strip() == "set", done.stdout + done.stderr
        client = AsyncParameterClient(peer.node, "feedforward")
        assert client.wait_for_services(timeout_sec=10.0)
        future = client.get_parameters(["mode", "compensation_friction"])
        assert peer.spin_until(future.done, timeout=10)
        values = [v.string_value or v.double_value for v in future.result().values]
        assert values == ["compensation", 0.5]
        bad = subprocess.run(["bash", "-c", script.replace("compensation_friction:=0.5", "compensation_friction:=7.0")],
                             capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert bad.stdout.startswith("refused:") and "compensation_friction" in bad.stdout, bad.stdout + bad.stderr
        assert "WARN" not in done.stderr + bad.stderr, done.stderr


def test_running_the_pieces_separately_as_written(tmp_path):
    """doc/demo.md "Run the pieces separately": the three commands, as written (the recording into
    the test's folder); each logs its start line and, stopped, the rate it achieved."""
    block = code_after("demo.md", "Run the pieces separately")
    commands = [c.replace("\\\n", " ") for c in re.split(r"\n(?=    \.venv)", block.strip("\n"))]
    assert len(commands) == 3 and "thread_priority:=30" in commands[0]
    record = tmp_path / "run.mcap"
    pieces = []
    for command in commands:
        command = as_here(command.strip()).replace("record_path:=run.mcap", f"record_path:={record}")
        pieces.append(subprocess.Popen(["bash", "-c", f"exec {command}"], cwd=ROOT, stdout=subprocess.PIPE,
                                       stderr=subprocess.STDOUT, text=True))
    time.sleep(8.0)
    logs = []
    for piece in pieces:
        piece.send_signal(signal.SIGINT)
        out, _ = piece.communicate(timeout=20)
        logs.append(out)
        assert piece.returncode == 0 and "Traceback" not in out, out
    sim, source, node = logs
    print(sim, source, node, sep="\n")
    assert "simulating 12 joints at 1000 Hz" in sim and "states/s of 1000 Hz" in sim
    assert "real-time: SCHED_FIFO priority 30" in sim or "real-time refused by the OS" in sim
    assert "setpoint windows at 20 Hz" in source and "windows/s of 20 Hz" in source
    assert "from" in node and re.search(r"stopped: \d+ cycles \(\d+ Hz over", node), node
    assert int(re.search(r"stopped: (\d+) cycles", node).group(1)) > 100  # it ran on the simulator's states
    assert record.exists() and record.stat().st_size > 10_000

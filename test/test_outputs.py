"""One rule for existing outputs, in every tool (issue 28 point 7): refused before any work, naming
the option and the file, exit 2; ``--force`` overwrites; an output that is an input never."""

from pathlib import Path

import pytest

from lagrange_dynamics.cli.calibrate import main as calibrate_main
from lagrange_dynamics.cli.demo import main as demo_main
from lagrange_dynamics.cli.excite import main as excite_main
from lagrange_dynamics.cli.identify import main as identify_main
from lagrange_dynamics.cli.live import main as live_main
from lagrange_dynamics.outputs import claim_outputs
from lagrange_dynamics.replay.cli import main as replay_main


def _existing(tmp_path, name: str, folder: bool = False) -> Path:
    path = tmp_path / name
    if folder:
        path.mkdir()
        (path / "kept.txt").write_text("keep")
    else:
        path.write_text("keep")
    return path


TOOLS = [
    ("replay --plot", lambda t: replay_main([str(t / "missing.mcap"), "--plot", str(_existing(t, "torques.png"))])),
    ("replay --csv", lambda t: replay_main([str(t / "missing.mcap"), "--csv", str(_existing(t, "t.csv"))])),
    ("replay --mcap", lambda t: replay_main([str(t / "missing.mcap"), "--mcap", str(_existing(t, "t.mcap"))])),
    ("replay --recover", lambda t: replay_main([str(t / "missing.mcap"), "--recover", str(_existing(t, "r.mcap"))])),
    ("identify --out", lambda t: identify_main([str(t / "missing.mcap"), "--out", str(_existing(t, "m.yaml"))])),
    ("calibrate --out", lambda t: calibrate_main([str(t / "missing.mcap"), "--out", str(_existing(t, "m.yaml"))])),
    ("excite --out", lambda t: excite_main(["--out", str(_existing(t, "exc", folder=True))])),
    ("live --layout", lambda t: live_main(["--layout", str(_existing(t, "layout.json"))])),
    ("demo --out", lambda t: demo_main(["--out", str(_existing(t, "demo", folder=True))])),
]


@pytest.mark.parametrize("name, run", TOOLS, ids=[name for name, _ in TOOLS])
def test_every_tool_refuses_an_existing_output_before_any_work(tmp_path, capsys, name, run):
    assert run(tmp_path) == 2
    err = capsys.readouterr().err
    assert f"{name.split()[1]} " in err and "exists already: not overwritten" in err and "--force" in err, err
    for path in tmp_path.iterdir():  # nothing touched
        kept = path / "kept.txt" if path.is_dir() else path
        assert kept.read_text() == "keep"


def test_force_removes_the_existing_outputs_and_never_an_input(tmp_path):
    old = _existing(tmp_path, "old.png")
    folder = _existing(tmp_path, "folder", folder=True)
    assert claim_outputs([("--plot", old), ("--out", folder), ("--csv", None)], force=False) is not None
    assert old.exists() and folder.exists()
    assert claim_outputs([("--plot", old), ("--out", folder), ("--csv", None)], force=True, folders=True) is None
    assert not old.exists() and not folder.exists()  # (folders: the tools whose outputs are folders)
    bag = _existing(tmp_path, "bag.mcap")
    refusal = claim_outputs([("--mcap", bag)], force=True, inputs=[bag])
    assert refusal is not None and "input" in refusal and bag.read_text() == "keep"
    inside = _existing(tmp_path, "bagdir", folder=True)
    assert "input" in claim_outputs([("--out", inside)], force=True, inputs=[inside / "kept.txt"])
    assert (inside / "kept.txt").exists()


def test_a_hand_run_too_short_for_its_scoring_windows_is_refused_naming_the_minimum(tmp_path, capsys):
    """Issue 28 point 4: --duration 3 ended in a traceback (a reduction over an empty window)."""
    from lagrange_dynamics.demo.hand_run import MIN_WINDOW_S, minimum_duration, scoring_windows
    assert demo_main(["--scenario", "hand", "--duration", "3", "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    assert "--duration 3" in err and f"{minimum_duration():.2f} s" in err and not (tmp_path / "d").exists()
    windows = scoring_windows(minimum_duration(), minimum_duration() * 0.6, ["left", "right"])
    assert min(b - a for a, b in windows.values()) >= MIN_WINDOW_S - 1e-12


def test_force_removes_nothing_when_the_run_is_refused_and_never_a_folder_or_the_model(tmp_path, capsys):
    """The review's cases: --force used to remove the outputs before the run was validated, rmtree a
    folder named as a file output, and take --model's file for an output."""
    kept = _existing(tmp_path, "keep.csv")
    assert replay_main([str(tmp_path / "missing.mcap"), "--csv", str(kept), "--force"]) == 2  # no bag
    assert kept.read_text() == "keep"
    assert replay_main([str(tmp_path / "missing.mcap"), "--csv", str(kept), "--chunk", "0", "--force"]) == 2
    assert kept.read_text() == "keep"
    model = _existing(tmp_path, "my_arm.yaml")
    assert replay_main([str(tmp_path / "missing.mcap"), "--model", str(model), "--csv", str(model), "--force"]) == 2
    assert model.read_text() == "keep" and "is an input" in capsys.readouterr().err
    folder = _existing(tmp_path, "results", folder=True)
    refusal = claim_outputs([("--csv", folder)], force=True)
    assert refusal is not None and "is a folder" in refusal and (folder / "kept.txt").exists()

"""The hand scenario's verdicts (issue 28 point 4): what is printed is what is judged, a missed target
fails the run (exit 1) unless the run says why it is expected, and only an uncalibrated model on a
plant unlike it has an excuse. The runs themselves are in test_demo.py (slow)."""

from pathlib import Path

import pytest

from lagrange_dynamics.cli.demo import main as demo_main
from lagrange_dynamics.demo.hand_run import (TARGET_CONTACT_PERCENT, TARGET_FACTOR, HandOptions,
                                             expected_failure, hand_report, score_runs)


def _summary(right_rms: float, contact_percent: float, calibrated: bool, excuse: str | None) -> dict:
    forces = lambda left, right: {"left": {"rms_n": left, "peak_n": 2 * left},  # noqa: E731
                                  "right": {"rms_n": right, "peak_n": 2 * right}}
    contact = {"commanded_n": 10.0, "felt_n": 10.0 * (1 + contact_percent / 100), "error_percent": contact_percent}
    runs = {"none": {"forces": forces(21.0, 21.0)},
            "gravity": {"forces": forces(3.0, right_rms), "contact": dict(contact)},
            "dynamic": {"forces": forces(2.0, 2.0), "contact": dict(contact)}}
    summary = {"runs": runs, "duration_s": 8.0, "mass_error": 0.05, "payload_kg": 0.02,
               "calibration": {"holds": 40, "model_file": "m.yaml", "arms": {}} if calibrated else None,
               "scoring_windows_s": {"left": [1.0, 3.8], "right": [1.0, 8.0], "contact": [7.0, 8.0]}}
    summary["unexpected_failures"] = score_runs(runs, excuse)
    return summary


def test_a_factor_just_under_the_target_prints_as_under_it_and_fails_the_run():
    """4.962 printed as "5.0x FAIL (>= 5x)"; the run exited 0."""
    summary = _summary(21.0 / 4.962, 1.0, calibrated=True, excuse=None)
    assert summary["runs"]["gravity"]["factor"]["right"] == pytest.approx(4.962)
    assert summary["unexpected_failures"] == ["gravity factor_right"]
    report = hand_report(summary)
    assert "4.96x  FAIL (>= 5x)" in report and "5.0x" not in report
    assert "verdict: targets missed: gravity factor_right (exit 1)" in report


def test_an_uncalibrated_model_on_an_unlike_plant_has_its_misses_marked_expected_and_named():
    options = HandOptions("m.yaml", Path("out"), mass_error=0.05, payload_kg=0.02, calibrate=False)
    excuse = expected_failure(options, calibrated=False)
    assert excuse is not None and "+5 %" in excuse and "20 g" in excuse and "--no-calibrate" in excuse
    summary = _summary(21.0 / 4.9, TARGET_CONTACT_PERCENT + 3.0, calibrated=False, excuse=excuse)
    assert summary["unexpected_failures"] == []
    assert set(summary["runs"]["gravity"]["expected_failures"]) == {"factor_right", "contact"}
    report = hand_report(summary)
    assert "FAIL (<= 5 %; expected)" in report and f"FAIL {excuse}" in report
    assert "verdict: every miss expected (exit 0)" in report


@pytest.mark.parametrize("calibrated, mass_error, payload", [(True, 0.05, 0.02), (False, 0.0, 0.0)])
def test_a_calibrated_model_or_an_exact_plant_has_no_excuse(calibrated, mass_error, payload):
    options = HandOptions("m.yaml", Path("out"), mass_error=mass_error, payload_kg=payload, calibrate=calibrated)
    assert expected_failure(options, calibrated) is None
    summary = _summary(21.0 / (TARGET_FACTOR + 1), TARGET_CONTACT_PERCENT + 1.0, calibrated, None)
    assert summary["unexpected_failures"] == ["gravity contact", "dynamic contact"]


def test_every_target_met_says_so():
    report = hand_report(_summary(3.0, 1.0, calibrated=True, excuse=None))
    assert "FAIL" not in report and "verdict: every target met" in report


def test_calibration_options_are_refused_outside_the_hand_scenario(tmp_path, capsys):
    for flag in ("--calibrate", "--no-calibrate"):
        assert demo_main([flag, "--out", str(tmp_path / "d")]) == 2
        assert "are for --scenario hand" in capsys.readouterr().err and not (tmp_path / "d").exists()

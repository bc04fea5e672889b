"""A short contact-mode run that learns, its files, and its documented stops."""
import csv
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from diagrams.config import DobConfig, ScenarioConfig, config_to_dict
from diagrams.results.report import CONTACT_FIGURES, JOINT_FIGURES, write_report
from diagrams.run.scenario import run_scenario
from systems.contact_learning import ContactConfig

FIGURES = CONTACT_FIGURES + JOINT_FIGURES
ROOT = Path(__file__).resolve().parents[1]


def reproduce_contact(config: ScenarioConfig, out, contact: ContactConfig) -> dict:
    """The one pipeline in contact mode on ``config`` with its ``contact`` section replaced."""
    return write_report(run_scenario(dataclasses.replace(config, contact=contact), mode="contact"), out)

CSV_COLUMNS = ("t, Ce_x, Ke_x, Ce_y, Ke_y, x_x, x_y, sigma_x, sigma_y, xr_x, xr_y, fe_x, fe_y, fe_measured_x, "
               "fe_measured_y, K1_x, K2_x, K1_y, K2_y, K1_oracle_x, K2_oracle_x, K1_oracle_y, K2_oracle_y, e1, e2")
# design bounds given (no PD calibration run: keeps the test short)
SHORT = ScenarioConfig(duration=8.0, dob=DobConfig(wbar=0.7, dbar=0.6))


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("contact")
    metrics = reproduce_contact(SHORT, out, contact=ContactConfig(warmup_steps=200))
    return out, metrics


def test_short_contact_run_learns_the_oracle_policy(short_run):
    out, metrics = short_run
    with open(out / "contact.csv", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    assert tuple(rows[0]) == tuple(name.strip() for name in CSV_COLUMNS.split(","))
    table = np.array(rows[1:], dtype=float)
    assert table.shape == (800, 25) and np.all(np.isfinite(table))
    column = {name: i for i, name in enumerate(rows[0])}
    # independent of the run's metrics: the learned gain against the oracle columns, last 2 s
    for axis in ("x", "y"):
        K = table[-200:, [column[f"K1_{axis}"], column[f"K2_{axis}"]]]
        K_star = table[-200:, [column[f"K1_oracle_{axis}"], column[f"K2_oracle_{axis}"]]]
        assert np.max(np.linalg.norm(K - K_star, axis=1) / np.linalg.norm(K_star, axis=1)) < 0.01
        entry = metrics["contact"][axis]
        assert entry["max_reference_step_m"] <= 0.003
        assert entry["cost_ratio_vs_oracle"] == pytest.approx(1.0, abs=0.01)
        # the tip presses into the environment near the oracle's set point compromise
        assert 0.04 < table[-1, column[f"x_{axis}"]] < 0.055
    assert not metrics["joint"]["saturation_after_1s"]


def test_short_contact_run_writes_every_file_and_the_cost_settings(short_run):
    out, _ = short_run
    for name in FIGURES + ("contact.csv", "metrics.json"):
        assert (out / name).stat().st_size > 0, name
    data = json.loads((out / "metrics.json").read_text())
    for key in ("T", "gamma", "S", "R", "contact"):
        assert key in data["config"]
    for axis in ("x", "y"):
        assert {"policy_rel_error_median", "policy_rel_error_max", "cost_ratio_vs_oracle",
                "max_reference_step_m"} <= set(data["contact"][axis])
    assert "rms_error_after_5s" in data["joint"]


CERTIFICATE_FIELDS = ("certified", "bounds_source", "initial_state_in_ellipsoid", "entry_time_s", "unmatched_F_max")


def _assert_verdict_has_reasons(joint: dict) -> None:
    """The certificate fields of the cascade, and a reason (with numbers) for every 'not certified'."""
    for key in CERTIFICATE_FIELDS:
        assert key in joint, key
    assert isinstance(joint["certified"], bool)
    if joint["certified"]:
        assert "certificate_reasons" not in joint
        record = joint["certificate"]
        assert record["max_error_after_entry"] <= joint["certified_bound"]
        assert record["max_level_after_entry"] <= 1.0
    else:
        reasons = joint["certificate_reasons"]
        assert reasons and all(isinstance(r, str) and any(c.isdigit() for c in r) for r in reasons)
        assert joint["certified_bound"] is None


def test_short_contact_run_checks_the_certificate_hypotheses(short_run):
    out, metrics = short_run
    joint = json.loads((out / "metrics.json").read_text())["joint"]
    _assert_verdict_has_reasons(joint)
    assert joint["bounds_source"].startswith("a-priori")
    assert joint["calibration"]["source"] == "config" and joint["calibration"]["iterations"] == []
    # the check used the configured bounds, and (a) agrees with the recorded level V(0)
    record = joint["certificate"]
    assert record["wbar_design"] == pytest.approx(0.7) and record["dbar_design"] == pytest.approx(0.6)
    assert joint["initial_state_in_ellipsoid"] == (record["initial_level"] <= 1.0)


def test_calibrated_contact_run_measures_the_bounds_on_another_episode(tmp_path):
    """No bounds given: PD and DOB runs of the episode with the next exploration seed fix them."""
    config = ScenarioConfig(duration=3.0)
    metrics = reproduce_contact(config, tmp_path,
                                contact=ContactConfig(warmup_steps=100, include_oracle=False, exploration_seed=4))
    joint = metrics["joint"]
    _assert_verdict_has_reasons(joint)
    calibration = joint["calibration"]
    assert calibration["source"] == "calibration"
    assert calibration["calibration_episode"] == {"contact_exploration_seed": 5}
    assert "seed 5" in joint["bounds_source"] and "seed 4" in joint["bounds_source"]
    runs = [step["run"] for step in calibration["iterations"]]
    assert runs[0] == "pd_calibration" and calibration["iterations"][0]["duration_s"] == pytest.approx(3.0)
    assert "dob_calibration_0" in runs
    # the design used the bounds the loop settled on
    assert joint["certificate"]["wbar_design"] == pytest.approx(calibration["wbar"])
    assert joint["certificate"]["dbar_design"] == pytest.approx(calibration["dbar"])


def test_exploration_above_nyquist_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises(ValueError, match=r"contact\.exploration_f_max_hz.*Nyquist"):
        ScenarioConfig(T=0.05, duration=1.0, dob=DobConfig(wbar=0.7, dbar=0.6))   # the scenario's own section
    config = ScenarioConfig(duration=1.0, dob=DobConfig(wbar=0.7, dbar=0.6))
    with pytest.raises(ValueError, match=r"contact\.exploration_f_max_hz.*Nyquist"):
        reproduce_contact(config, tmp_path / "out", contact=ContactConfig(exploration_f_max_hz=60.0))
    assert not (tmp_path / "out").exists()


def test_a_diverging_learner_stops_the_run_with_a_documented_error(tmp_path):
    """max_state below the set point: the learned loop 'leaves' its sane region once it presses in."""
    config = ScenarioConfig(duration=6.0, dob=DobConfig(wbar=0.7, dbar=0.6),
                            contact=ContactConfig(warmup_steps=100, max_state=0.02, include_oracle=False))
    (tmp_path / "config.json").write_text(json.dumps(config_to_dict(config)))
    process = subprocess.run([sys.executable, str(ROOT / "scripts" / "reproduce_paper.py"), "--mode", "contact",
                              "--config", str(tmp_path / "config.json"), "--out", str(tmp_path / "out"), "--quiet"],
                             cwd=ROOT, timeout=600, capture_output=True, text=True)
    assert process.returncode == 2 and "stopped with LearnerDivergedError" in process.stderr, process.stderr
    assert "max_state" in process.stderr
    error = json.loads((tmp_path / "out" / "metrics.json").read_text())["error"]
    assert error["type"] == "LearnerDivergedError" and "max_state" in error["message"]
    assert not (tmp_path / "out" / "contact.csv").exists()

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

from scipy_oracles import LOGGED_GAIN_RTOL, contact_oracle_gain

CSV_COLUMNS = ("t, Ce_x, Ke_x, Ce_y, Ke_y, x_x, x_y, sigma_x, sigma_y, xr_x, xr_y, fe_x, fe_y, fe_measured_x, "
               "fe_measured_y, K1_x, K2_x, K1_y, K2_y, K1_oracle_x, K2_oracle_x, K1_oracle_y, K2_oracle_y, e1, e2")
# design bounds given (no PD calibration run: keeps the test short); rbar bounds the reference's unmatched
# part r, hypothesis (b) (measured on this episode: max |r| 4.4e-3 rad; without rbar the design does not model
# it and (b) fails at its start: min per-step slack -0.072)
SHORT = ScenarioConfig(duration=8.0, dob=DobConfig(wbar=0.7, dbar=0.6, rbar=6e-3))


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
        # the tip presses into the environment at the cost's compromise, derived here from the CSV's
        # sigma, Ke and the scenario's S, R: at rest (fe = -Ke x) S (x - sigma)^2 + R Ke^2 x^2 is least at
        # x_static = S sigma / (S + R Ke^2); the discounted optimum's fixed point (independent scipy
        # oracle of tests/scipy_oracles.py) x_fp = K2 sigma / (1 - K1) sits below it (moving costs force
        # through Ce). The mean over the last 2 s (200 samples of 2.3 mm RMS exploration motion: standard
        # error ~0.16 mm uncorrelated) must be within 0.5 mm (3 standard errors) of x_fp, and x_fp
        # within 1 mm of x_static (measured: x_static 48.45 mm, x_fp 47.88 mm, means 48.02 / 47.87 mm)
        x = table[-200:, column[f"x_{axis}"]]
        sigma, Ke, Ce = (table[-1, column[f"{name}_{axis}"]] for name in ("sigma", "Ke", "Ce"))
        learner = SHORT.learner
        x_static = learner.S * sigma / (learner.S + learner.R * Ke ** 2)
        K1, K2 = contact_oracle_gain(Ce, Ke, SHORT.T, learner.S, learner.R, learner.gamma,
                                     SHORT.exosystem.Wd_matrix, SHORT.exosystem.Ud_matrix)
        x_fp = K2 * sigma / (1.0 - K1)
        assert abs(np.mean(x) - x_fp) < 0.5e-3, (np.mean(x), x_fp)
        assert 0.0 < x_static - x_fp < 1e-3, (x_static, x_fp)
    assert not metrics["joint"]["saturation_after_1s"]


def test_logged_oracle_gains_equal_an_independent_scipy_oracle(short_run):
    """The oracle columns of contact.csv against the sampled-contact LQR with its cross term built
    in tests/scipy_oracles.py from Ce, Ke (the CSV's), T, S, R, gamma (scipy's DARE with s=N).
    Tolerance LOGGED_GAIN_RTOL (1e-8 relative): the CSV's 10 significant digits on Ce, Ke and the gains
    (measured 5.5e-10); the production solver clips its reduced weight by 1e-12 (gain change ~1e-12)."""
    out, _ = short_run
    with open(out / "contact.csv", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    column = {name: i for i, name in enumerate(rows[0])}
    table = np.array(rows[1:], dtype=float)
    learner, exosystem = SHORT.learner, SHORT.exosystem
    for k in (0, 1, 100, 399, 600, len(table) - 1):
        for axis in ("x", "y"):
            Ce, Ke = table[k, column[f"Ce_{axis}"]], table[k, column[f"Ke_{axis}"]]
            expected = contact_oracle_gain(Ce, Ke, SHORT.T, learner.S, learner.R, learner.gamma,
                                           exosystem.Wd_matrix, exosystem.Ud_matrix)
            logged = table[k, [column[f"K1_oracle_{axis}"], column[f"K2_oracle_{axis}"]]]
            np.testing.assert_allclose(logged, expected, rtol=LOGGED_GAIN_RTOL, atol=0, err_msg=f"k={k} {axis}")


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


def _assert_certified(joint: dict, table: np.ndarray | None = None, column: dict | None = None) -> dict:
    """The verdict these runs must have: certified, every hypothesis met with the record's own
    numbers, and (with the run's contact.csv) the largest |e| = |q - q_r| from the entry sample on,
    recomputed from the CSV's e1, e2 columns, equal to the record's and inside the certified bound
    (tolerance 1e-8 relative: the CSV's 10 significant digits)."""
    for key in CERTIFICATE_FIELDS:
        assert key in joint, key
    record = joint["certificate"]
    assert joint["certified"] is True and record["reasons"] == [], joint.get("certificate_reasons")
    assert "certificate_reasons" not in joint
    assert joint["initial_state_in_ellipsoid"] is True and record["entry_sample"] == 0
    assert record["initial_level"] <= record["max_level_after_entry"] <= 1.0                  # (a), (d)
    assert record["wbar_after_entry"] <= record["wbar_design"]                                 # (c)
    assert record["dbar_after_entry"] <= record["dbar_design"]
    assert record["max_error_after_entry"] <= joint["certified_bound"]                         # (d)
    if table is not None:
        K = len(table) - 2                                  # the transitions the check sees
        error = np.hypot(table[:K, column["e1"]], table[:K, column["e2"]])
        assert np.max(error[record["entry_sample"]:]) == pytest.approx(record["max_error_after_entry"], rel=1e-8)
    return record


def test_short_contact_run_checks_the_certificate_hypotheses(short_run):
    out, metrics = short_run
    joint = json.loads((out / "metrics.json").read_text())["joint"]
    with open(out / "contact.csv", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    record = _assert_certified(joint, np.array(rows[1:], dtype=float), {name: i for i, name in enumerate(rows[0])})
    # bounds given, so the design has no e input (ebar 0) and takes r as its input (rbar given): (b) holds
    # by the per-step condition with the run's own |w|, |delta| (measured: min slack 0.040, max |e| 1.3e-5;
    # e's Pbar-level is above 0.5 x the slack left at the bounds, so the fraction route does not apply)
    assert record["ebar_design"] == 0.0
    assert record["unmatched_check"] == "per-step condition with the run's own |w|, |delta|"
    assert record["unmatched_level_max"] > record["unmatched_fraction_allowed"] * record["unmatched_tolerance"]
    assert record["min_step_slack"] > 0.0
    assert joint["bounds_source"].startswith("a-priori")
    assert joint["calibration"]["source"] == "config" and joint["calibration"]["iterations"] == []
    # the check used the configured bounds, and (a) agrees with the recorded level V(0)
    record = joint["certificate"]
    assert record["wbar_design"] == pytest.approx(0.7) and record["dbar_design"] == pytest.approx(0.6)
    assert joint["initial_state_in_ellipsoid"] == (record["initial_level"] <= 1.0)


def test_calibrated_contact_run_measures_the_bounds_on_another_episode(tmp_path):
    """No bounds given: PD and DOB runs of the episode with the next exploration seed fix them. The
    calibration's one DOB run stays within the first design's bounds (max |delta| 0.5378 against 0.5401
    N m: no redesign), the certified run does not (0.628 after entry): (c) fails, and the verdict says
    what the calibration covered and that a design at dob.margin x the run's bounds exists. (Before the
    design modelled the reference's unmatched part r, the first DOB run measured 0.555, a redesign at
    0.694 N m followed and this run was certified.)"""
    config = ScenarioConfig(duration=3.0)
    metrics = reproduce_contact(config, tmp_path,
                                contact=ContactConfig(warmup_steps=100, include_oracle=False, exploration_seed=4))
    joint = metrics["joint"]
    record = joint["certificate"]
    assert joint["certified"] is False and joint["certified_bound"] is None
    reasons = joint["certificate_reasons"]
    assert reasons[0].startswith("(c)") and record["dbar_after_entry"] > record["dbar_design"]
    assert record["wbar_after_entry"] <= record["wbar_design"]
    assert "the calibration episode covered 3 s of the 3 s run" in reasons[1]
    assert reasons[2].startswith("(c) the LMI is feasible for")
    # the calibrated design takes e and the reference's r as its own inputs: (b) by max |e| <= ebar, |r| <= rbar
    assert record["unmatched_check"] == "design inputs: max |e| <= ebar, max |r| <= rbar"
    assert 0.0 < record["unmatched_F_max"] <= record["ebar_design"]
    assert 0.0 < record["reference_unmatched_max"] <= record["rbar_design"]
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


@pytest.mark.parametrize("filters", [False, True], ids=["defaults", "filters"])
def test_the_two_link_contact_diagram_wires_the_contact_filters_when_set(filters):
    """``contact.reference_filter_hz`` and ``contact.feedforward_filter_hz`` are one wiring for every arm
    (``diagrams.wiring.contact``): on the two-link arm the IK's reference inputs come from the smoother and
    the interaction torque's force from the low-pass when they are set; by default (None) from the policy
    and the sensor, as before."""
    from diagrams.wiring.contact import build_contact_diagram
    from diagrams.wiring.full import nominal_model

    contact = ContactConfig(reference_filter_hz=5.0, feedforward_filter_hz=2.0) if filters else ContactConfig()
    diagram, _ = build_contact_diagram(SHORT, contact, None, nominal_model(SHORT), controller="pd",
                                       include_oracle=False)
    sources = {(sink.get_name(), sink.get_input_port(port).get_name()): source.get_name()
               for (sink, port), (source, _) in diagram.connection_map().items()}
    expected = {("joint_reference_learned", "position"): "reference_smoother_learned" if filters else "policy_learned",
                ("joint_reference_learned", "next_position"):
                    "reference_smoother_learned" if filters else "policy_learned",
                ("interaction_torque_learned", "interaction_force"):
                    "feedforward_filter_learned" if filters else "force_sensor_learned"}
    assert {key: sources[key] for key in expected} == expected

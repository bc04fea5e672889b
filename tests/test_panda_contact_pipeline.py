"""``--robot panda --mode contact`` through the one pipeline (scripts/reproduce_paper.py ->
run_scenario -> write_report): files, contact.csv columns for 3 axes and 7 joints, metrics keys, the
policy error against an oracle built here with SciPy's DARE (tests/scipy_oracles.py) from the logged
Ce, Ke and the run's T, S, R, gamma, the sector certificate re-checked with numpy from
dob_design.json, the verdict with its reasons; and the bad inputs of issue 17 (exit 2, one
``error:`` line, nothing written).

The run is 5 s with a-priori DOB bounds (the Panda cascade's design bounds, so no calibration
episodes: ~20 s of wall time); the learner's warm-up is shortened to 2 s so that it learns in the
evaluation window (the second half). Not a performance test (the 251.4 s run in the README is).
"""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from certificate_check import recheck_exported
from scipy_oracles import LOGGED_GAIN_RTOL, contact_oracle_gain
from tests.robots import needs_panda

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "reproduce_paper.py"
AXES = ("x", "y", "z")
N_JOINTS = 7
#: a-priori bounds [N m]: the Panda cascade's calibrated design bounds (docs/contact.md)
RUN_CONFIG = {"dob": {"wbar": 8.53, "dbar": 0.395}, "contact": {"warmup_steps": 200}}
DURATION_S = 5.0


def _run(tmp_path: Path, config: dict, *args: str) -> subprocess.CompletedProcess:
    (tmp_path / "config.json").write_text(json.dumps(config))
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run([sys.executable, str(SCRIPT), "--robot", "panda", "--mode", "contact", "--config",
                           "config.json", "--out", "out", "--quiet", *args], cwd=tmp_path, capture_output=True,
                          text=True, timeout=600, env=env)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("panda_contact")
    process = _run(tmp_path, RUN_CONFIG, "--duration", f"{DURATION_S:g}")
    assert process.returncode == 0, process.stderr
    out = tmp_path / "out"
    with open(out / "contact.csv", newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    header, table = rows[0], np.array(rows[1:], dtype=float)
    metrics = json.loads((out / "metrics.json").read_text())
    return {"out": out, "stdout": process.stdout, "header": header,
            "columns": {name: table[:, i] for i, name in enumerate(header)}, "metrics": metrics}


@needs_panda
def test_files_and_contact_csv_columns_for_three_axes_and_seven_joints(run):
    files = {p.name for p in run["out"].iterdir()}
    expected = {"contact.csv", "fig_contact_policy.png", "fig_contact_force.png", "fig6_joint_positions.png",
                "fig7_joint_errors.png", "joint.csv", "dob_design.json", "metrics.json"}
    assert expected <= files, expected - files
    assert "cartesian.csv" not in files
    header = ["t"] + [f"{p}_{a}" for a in AXES for p in ("Ce", "Ke")]
    header += [f"{p}_{a}" for p in ("x", "sigma", "xr", "fe", "fe_measured") for a in AXES]
    header += [f"K{j}_{a}" for a in AXES for j in (1, 2)] + [f"K{j}_oracle_{a}" for a in AXES for j in (1, 2)]
    header += [f"e{j}" for j in range(1, N_JOINTS + 1)]
    assert run["header"] == header
    assert len(run["columns"]["t"]) == round(DURATION_S / 0.01)
    joint_header = (run["out"] / "joint.csv").read_text().splitlines()[0].split(",")
    assert [f"q{j}" for j in range(1, N_JOINTS + 1)] == joint_header[1:1 + N_JOINTS]
    assert json.loads((run["out"] / "dob_design.json").read_text())["certificate"] == "sector"


@needs_panda
def test_metrics_keys_per_axis_and_summary(run):
    metrics = run["metrics"]
    contact = metrics["contact"]
    keys = {"policy_rel_error_median", "policy_rel_error_max", "cost_ratio_vs_oracle", "max_reference_step_m",
            "force_mean_N", "force_abs_mean_N", "force_offset_seen_N", "best_constant_K",
            "best_constant_cost_ratio_vs_oracle", "best_constant_oracle_cost_ratio", "mean_damping_K",
            "mean_damping_cost_ratio_vs_oracle", "mean_damping_oracle_cost_ratio"}
    for axis in AXES:
        assert keys <= set(contact[axis]), keys - set(contact[axis])
        entry = contact[axis]
        # the oracle criterion of a constant K is never below the oracle's (by construction; solver slack 1e-6)
        assert entry["best_constant_oracle_cost_ratio"] >= 1.0 - 1e-6
        assert entry["mean_damping_oracle_cost_ratio"] >= entry["best_constant_oracle_cost_ratio"] - 1e-6
    # the Panda's joint-torque estimate (default) sees its model error as an offset: about -11 N in z (docs/contact.md)
    assert metrics["config"]["contact"]["force_source"] == "joint_torque"
    assert contact["z"]["force_offset_seen_N"] < -5.0
    assert metrics["lmi"]["certificate"] == "sector"
    assert metrics["robot"]["n_joints"] == N_JOINTS
    lines = run["stdout"].splitlines()
    assert [line.split(":")[0] for line in lines[:3]] == [f"[panda contact] contact {a}" for a in AXES]
    assert lines[-1] == "wrote out/"


@needs_panda
def test_policy_error_against_scipy_oracle(run):
    """The logged oracle gains and the reported policy errors against SciPy's DARE on the logged Ce, Ke.
    Tolerances: LOGGED_GAIN_RTOL (1e-8 relative) on K*, the CSV's 10 significant digits (5e-10 relative)
    and the DARE (1e-12 measured at Ke = 500 N/m; measured 9.1e-10 in all); 1e-6 absolute on the errors
    (fractions)."""
    columns, metrics = run["columns"], run["metrics"]
    config = metrics["config"]
    T, S, R, gamma = config["T"], config["learner"]["S"], config["learner"]["R"], config["learner"]["gamma"]
    start, stop = metrics["contact"]["evaluation_window_samples"]
    for axis in AXES:
        Ce, Ke = columns[f"Ce_{axis}"], columns[f"Ke_{axis}"]
        assert np.all((Ke == 500.0) & (Ce >= 2.0 - 1e-9) & (Ce <= 18.0 + 1e-9))   # the physical-scale medium
        window = range(start, stop)
        oracle = np.array([contact_oracle_gain(Ce[k], Ke[k], T, S, R, gamma) for k in window])
        logged = np.stack([columns[f"K1_oracle_{axis}"], columns[f"K2_oracle_{axis}"]], axis=1)[start:stop]
        np.testing.assert_allclose(logged, oracle, rtol=LOGGED_GAIN_RTOL, atol=0)
        K = np.stack([columns[f"K1_{axis}"], columns[f"K2_{axis}"]], axis=1)[start:stop]
        error = np.linalg.norm(K - oracle, axis=1) / np.linalg.norm(oracle, axis=1)
        entry = metrics["contact"][axis]
        assert abs(entry["policy_rel_error_median"] - np.median(error)) < 1e-6
        assert abs(entry["policy_rel_error_max"] - np.max(error)) < 1e-6
        assert np.all(np.isfinite(error))


@needs_panda
def test_certificate_reexported_and_verdict_with_reasons(run):
    """The exported sector design re-checks with numpy (tests/certificate_check.py, region condition
    included); the verdict is true exactly when no hypothesis failed, and (c) is named exactly when the
    run's lumped disturbance after entry left the design bounds."""
    design = json.loads((run["out"] / "dob_design.json").read_text())
    assert recheck_exported(design) == []
    joint = run["metrics"]["joint"]
    reasons = joint.get("certificate_reasons", [])
    assert joint["certified"] is (not reasons)
    record = joint["certificate"]
    assert (record["wbar_design"], record["dbar_design"]) == (design["wbar"], design["dbar"])
    outside = record["wbar_after_entry"] > design["wbar"] or record["dbar_after_entry"] > design["dbar"]
    assert any(reason.startswith("(c)") for reason in reasons) is outside
    if not joint["certified"]:
        assert joint["certified_bound"] is None
    # issue 17: with the robot contact defaults (force fed forward through its low-pass, the reference
    # smoother, the claim from dob.certify_from_s) the run is certified at these a-priori bounds
    assert joint["certified"] is True, reasons
    claim = run["metrics"]["config"]["dob"]["certify_from_s"]
    assert claim == 1.0 and record["claim_start_s"] == claim and record["entry_time_s"] >= claim
    assert record["max_error_after_entry"] <= design["bound"] and record["max_level_after_entry"] <= 1.0


@pytest.mark.parametrize("config, expected", [
    ({"contact": {"axes": ["x", "w"]}}, "contact.axes"),
    ({"contact": {"frame": "no_such_frame"}}, "contact.frame"),
    ({"environment": {"Ke": 0.0}}, "environment.Ke"),
    ({"environment": {"Ce_offset": -1.0, "Ce_amplitude": 0.0}}, "environment.Ce_offset"),
    ({"contact": {"force_source": "strain_gauge"}}, "contact.force_source"),
], ids=["axis", "frame", "Ke", "Ce", "force_source"])
@needs_panda
def test_bad_robot_contact_input_is_one_error_line_and_nothing_written(tmp_path, config, expected):
    process = _run(tmp_path, config)
    lines = process.stderr.splitlines()
    assert process.returncode == 2, process.stderr
    assert "Traceback" not in process.stderr
    assert len(lines) == 1 and lines[0].startswith("error: config.json: ") and expected in lines[0], process.stderr
    assert process.stdout == ""
    assert not (tmp_path / "out").exists()


def test_speed_limit_reads_plants_only_not_an_integrated_force():
    """The divergence monitor's joint-speed limit applies to plants' velocities: a block integrating a
    force (the joint-torque estimate's state: 14 N of offset integrated for 7 s is 100 N s, which
    stopped every Panda contact run at t = 7.0 s) is no joint speed. A plant with one prismatic
    joint and an integrator holding 200, checked by the monitor at 100 rad/s."""
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.tree import PrismaticJoint, SpatialInertia
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource, Integrator

    from diagrams.run.monitor import DivergenceMonitor

    builder = DiagramBuilder()
    plant = builder.AddSystem(MultibodyPlant(0.0))
    body = plant.AddRigidBody("body", SpatialInertia.SolidSphereWithMass(1.0, 0.1))
    plant.AddJoint(PrismaticJoint("slide", plant.world_frame(), body.body_frame(), [1.0, 0.0, 0.0]))
    plant.Finalize()
    builder.Connect(builder.AddSystem(ConstantVectorSource([0.0])).get_output_port(),
                    plant.get_applied_generalized_force_input_port())
    integrator = builder.AddSystem(Integrator(1))
    builder.Connect(builder.AddSystem(ConstantVectorSource([0.0])).get_output_port(), integrator.get_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    integrator.set_integral_value(integrator.GetMyMutableContextFromRoot(context), [200.0])
    monitor = DivergenceMonitor(diagram, max_joint_speed=100.0)
    monitor.check(context)
    assert monitor.failure is None, monitor.failure          # before the fix: "joint speed v[0] = 200"
    plant.SetVelocities(plant.GetMyMutableContextFromRoot(context), [150.0])
    monitor.check(context)
    assert monitor.failure is not None and "v[0] = 150" in monitor.failure[2]   # a fast plant still stops

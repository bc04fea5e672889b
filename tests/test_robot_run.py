"""The whole controller on the 7-joint Panda (needs example-robot-data; skips without it).

A short run (6 s, bounds given so no calibration run): files with n = 7 joints and 3 axes, the
exported sector certificate re-checked here from the JSON with numpy alone, the DOB against both
baselines. The long run (130 s, the issue's targets) is ``scripts``-level, not a test.
"""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from scipy_oracles import LOGGED_GAIN_RTOL, cartesian_lqr_gain
from tests.robots import needs_panda


def _sector_certificate_min_eig(d: dict) -> float:
    """Min eigenvalue of the Jacobi-scaled W - M' blkdiag(P1, P2) M, built from the exported data."""
    A = {k: np.array(d[k], dtype=float) for k in ("Phi", "Gamma", "Wf", "Uf", "K1", "K2", "K3", "G", "Ssec", "P1", "P2")}
    N, m = A["Gamma"].shape
    r = A["Uf"].shape[1]
    Y2 = A["Gamma"] @ A["K2"] @ A["Uf"]
    M = np.block([[A["Phi"] + A["Gamma"] @ A["K1"], Y2, Y2 + A["Uf"], np.zeros((N, r)), -A["Gamma"]],
                  [np.zeros((r, N)), A["Wf"] + A["K3"] @ A["Uf"], np.zeros((r, r)), -np.eye(r), np.zeros((r, m))]])
    S = A["Ssec"]
    sizes = [N, r, r, r, m]
    W = np.zeros((sum(sizes), sum(sizes)))
    blocks = [d["lam"] * A["P1"], d["lam"] * A["P2"], d["mu_w"] * np.eye(r), d["mu_d"] * np.eye(r), 2 * S]
    k = 0
    for block in blocks:
        W[k:k + len(block), k:k + len(block)] = block
        k += len(block)
    W[-m:, :N] = -S @ A["G"]
    W[:N, -m:] = -(S @ A["G"]).T
    Pbar = np.block([[A["P1"], np.zeros((N, r))], [np.zeros((r, N)), A["P2"]]])
    L = W - M.T @ Pbar @ M
    L = 0.5 * (L + L.T)
    scale = np.sqrt(np.abs(np.diag(L)))
    return float(np.linalg.eigvalsh(L / np.outer(scale, scale))[0])


# wbar, dbar [N m]: dob.margin 1.25 x the lumped disturbance the 130 s PD run of the calibration
# episode measured (6.83 and 0.316 N m, docs/robots.md); given so the test skips the calibration runs
PANDA_BOUNDS = {"wbar": 1.25 * 6.83, "dbar": 1.25 * 0.316}


@pytest.fixture(scope="module")
def panda_run(tmp_path_factory):
    """One short Panda run (6 s, bounds given) and its output directory, shared by the tests below."""
    from diagrams.results.report import write_report
    from diagrams.run.robot_run import robot_scenario
    from diagrams.run.scenario import run_scenario

    out = tmp_path_factory.mktemp("panda")
    config = robot_scenario("panda", duration=6.0, overrides={"dob": dict(PANDA_BOUNDS)})
    return config, out, write_report(run_scenario(config, quiet=True), out, meshcat=True)


@needs_panda
def test_short_panda_run_writes_seven_joints_three_axes_and_a_sector_certificate(panda_run):
    config, tmp_path, sections = panda_run
    html = (tmp_path / "animation.html").read_text()
    assert len(html) > 1_000_000 and "<script src=\"http" not in html   # the Panda's meshes are embedded
    with open(tmp_path / "joint.csv") as handle:
        header = next(csv.reader(handle))
    for column in ("q7", "qr7", "e7", "tau7", "e7_nodob", "e7_pd", "sat7"):
        assert column in header
    with open(tmp_path / "cartesian.csv") as handle:
        header = next(csv.reader(handle))
    for column in ("x_z", "fe_z", "L1_lqr_z", "Ce_z"):
        assert column in header
    design = json.loads((tmp_path / "dob_design.json").read_text())
    assert design["certificate"] == "sector"
    assert design["rbar"] == 0.0 and design["ebar"] == 0.0     # a-priori bounds without dob.rbar: no r column
    assert _sector_certificate_min_eig(design) > 0
    assert 1.0 - design["lam"] - design["wbar"] ** 2 * design["mu_w"] - design["dbar"] ** 2 * design["mu_d"] >= -1e-9
    np.testing.assert_allclose(np.array(design["V1"]), np.array(design["K1"]) - np.array(design["G"]))
    joint = sections["joint"]
    rms = joint["rms_error_after_5s"]
    assert rms["dob"] <= rms["no_dob"] / 2.5
    assert rms["dob"] < rms["pd"]
    assert max(joint["saturation_fraction_after_1s"].values()) == 0.0
    # the four hypotheses, checked on this run's own signals (docs/certificate.md)
    record = joint["certificate"]
    assert record["reasons"] == [] and joint["certified"] is True
    assert record["entry_sample"] is not None and record["max_level_after_entry"] <= 1.0
    # (c) against the bounds the exported design was solved for, which are the configured ones
    assert (design["wbar"], design["dbar"]) == pytest.approx((config.dob.wbar, config.dob.dbar), rel=1e-12)
    assert record["wbar_design"] == design["wbar"] and record["dbar_design"] == design["dbar"]
    assert record["wbar_after_entry"] <= design["wbar"] and record["dbar_after_entry"] <= design["dbar"]
    assert record["max_error_after_entry"] <= design["bound"]
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["robot"]["n_joints"] == 7 and metrics["lmi"]["certificate"] == "sector"
    assert set(metrics["cartesian"]) == {"x", "y", "z"}


@needs_panda
def test_the_panda_target_designs_with_rbar_and_its_sector_certificate_counts_it():
    """The URDF arm's calibration target passes rbar (the reference's unmatched part, here 2.65e-4: 1.25 x
    the 130 s run's calibration, 2.12e-4) to the 7-joint sector design and takes no ebar; the exported
    certificate with the r column re-checks with numpy (tests/certificate_check.py), a 3 x rbar fails it."""
    from certificate_check import recheck_exported
    from diagrams.run.robot_run import robot_scenario, robot_target
    from systems.nominal_model import nominal_model_from_robot
    from systems.robot import load_robot

    config = robot_scenario("panda", duration=6.0)
    robot = load_robot(config.robot)
    target = robot_target(config, robot, nominal_model_from_robot(robot, config.T))
    assert target.unmatched_inputs == ("r",)
    design = target.design(PANDA_BOUNDS["wbar"], PANDA_BOUNDS["dbar"], 0.0, rbar=2.65e-4)
    data = json.loads(json.dumps(design.to_json_dict()))
    assert data["certificate"] == "sector" and data["rbar"] == 2.65e-4 and data["mu_r"] > 0 and data["ebar"] == 0.0
    assert recheck_exported(data) == []
    assert any("budget" in failure for failure in recheck_exported(dict(data, rbar=3 * data["rbar"])))


@needs_panda
def test_panda_lqr_gain_equals_an_independent_discounted_dare_per_axis(panda_run):
    """The LQR twin's logged gain (cartesian.csv, L*_lqr_<axis>) at a few samples against SciPy's DARE
    of (sqrt(gamma) A, sqrt(gamma) B) built in tests/scipy_oracles.py from the logged Ce, Ke and the
    run's T, gamma, S, R (metrics.json). Tolerance LOGGED_GAIN_RTOL (1e-8 relative): the CSV's 10
    significant digits on Ce, Ke and the gain (the production closed form agrees with a DARE to 1e-10, test_speed_invariance)."""
    config, out, _ = panda_run
    settings = json.loads((out / "metrics.json").read_text())["config"]
    T, learner = settings["T"], settings["learner"]
    with open(out / "cartesian.csv") as handle:
        rows = list(csv.reader(handle))
    column = {name: i for i, name in enumerate(rows[0])}
    table = np.array(rows[1:], dtype=float)
    eta_size = 1 + config.exosystem.m
    checked = 0
    for k in (0, 1, 250, len(table) // 2, len(table) - 1):
        for axis in ("x", "y", "z"):
            Ce, Ke = table[k, column[f"Ce_{axis}"]], table[k, column[f"Ke_{axis}"]]
            expected = cartesian_lqr_gain(Ce, Ke, T, learner["S"], learner["R"], learner["gamma"],
                                          config.exosystem.Wd_matrix, config.exosystem.Ud_matrix)
            logged = table[k, [column[f"L{j + 1}_lqr_{axis}"] for j in range(eta_size)]]
            np.testing.assert_allclose(logged, expected, rtol=LOGGED_GAIN_RTOL, atol=0, err_msg=f"k={k} {axis}")
            checked += 1
    assert checked == 15


@needs_panda
def test_differential_ik_reaches_the_target_and_holds_the_orientation():
    from systems.robot import RobotConfig, load_robot
    from systems.task_space import DifferentialIkReference

    robot = load_robot(RobotConfig(preset="panda"))
    pose0 = robot.end_effector_pose(robot.q0)
    block = DifferentialIkReference(robot.nominal_plant, robot.end_effector_frame, robot.q0,
                                    pose0.translation(), 0.01, posture_gain=0.0)
    q = robot.q0
    for step in range(1, 21):                         # 5 cm along (1, 1, 1) / sqrt(3) in 20 samples
        x = 0.05 * step / 20 * np.ones(3) / np.sqrt(3)
        q = block.solve(x, q)
        pose = robot.end_effector_pose(q)
        np.testing.assert_allclose(pose.translation(), pose0.translation() + x, atol=1e-9)
        np.testing.assert_allclose(pose.rotation().matrix(), pose0.rotation().matrix(), atol=1e-9)
    from systems.arm import UnreachableError

    with pytest.raises(UnreachableError, match="next_position"):
        block.solve(np.array([2.0, 0.0, 0.0]), q)     # 2 m away: outside the Panda's reach

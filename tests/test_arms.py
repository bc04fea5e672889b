"""The arms of docs/scenarios/ (the Unitree Z1 and the UFactory xArm7 of example-robot-data, the
optional ``[robots]`` extra like the Panda: :data:`tests.robots.needs_panda`), loaded from their
scenario files as a user would (no base link, no PD gains in the files).

References independent of the loader: the URDF's text read here with ElementTree (joints, effort
limits, link masses), numpy's eigenvalues of the sampled PD loop, the exported DOB design
re-checked from its JSON alone (tests/certificate_check.py).
"""
from __future__ import annotations

import json
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np
import pytest

from diagrams.config import ScenarioConfig, load_config
from diagrams.wiring.robot import design_tau_max, robot_pd_gains
from systems.nominal_model import nominal_model_from_robot
from systems.pd_gains import GAIN_MARGIN
from systems.robot import example_robot_data_root, load_robot
from tests.robots import needs_panda

SCENARIOS = Path(__file__).resolve().parents[1] / "docs" / "scenarios"
ARMS = {"z1": "robots/z1_description/urdf/z1.urdf", "xarm7": "robots/xarm_description/urdf/xarm7.urdf"}


def _file_joints(path: Path, welded: tuple) -> dict:
    """The moving joints of the URDF (direct children of <robot>) and their <limit effort>, in file order."""
    root = ElementTree.parse(path).getroot()
    return {joint.get("name"): float(joint.find("limit").get("effort")) for joint in root.findall("joint")
            if joint.get("type") in ("revolute", "continuous", "prismatic") and joint.get("name") not in welded}


def _link_masses(path: Path) -> dict:
    root = ElementTree.parse(path).getroot()
    return {link.get("name"): float(link.find("inertial/mass").get("value")) for link in root.findall("link")
            if link.find("inertial") is not None}


def _radius(Phi, Gamma, Kp, Kd) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(Phi - Gamma @ np.hstack([np.diag(Kp), np.diag(Kd)])))))


@pytest.fixture(scope="module", params=sorted(ARMS))
def arm(request):
    name = request.param
    config = load_config(ScenarioConfig, SCENARIOS / f"{name}.json")
    robot = load_robot(config.robot)
    return name, config, robot, nominal_model_from_robot(robot, config.T)


@needs_panda
def test_the_scenario_file_names_the_arm_portably_and_its_limits_are_the_files(arm):
    name, config, robot, _ = arm
    data = json.loads((SCENARIOS / f"{name}.json").read_text())["robot"]
    assert data["path"] == f"package://example-robot-data/{ARMS[name]}"
    assert not {"base_link", "pd_Kp", "pd_Kd", "tau_max"} & set(data)          # the file decides those
    path = example_robot_data_root() / ARMS[name]
    limits = _file_joints(path, config.robot.welded_joints or ())
    assert robot.joint_names == tuple(limits)
    np.testing.assert_array_equal(robot.tau_limits, list(limits.values()))
    np.testing.assert_array_equal(design_tau_max(config, robot), list(limits.values()))
    assert robot.tau_limits_source == "the file's <limit effort>"
    masses = _link_masses(path)
    total = [p.CalcTotalMass(p.CreateDefaultContext()) for p in (robot.nominal_plant, robot.true_plant)]
    extra = (config.robot.mass_scale - 1.0) * sum(masses[link] for link in config.robot.scaled_links)
    assert total[1] - total[0] == pytest.approx(extra + config.robot.payload_mass, rel=1e-9)
    assert total[0] == pytest.approx(sum(masses.values()), rel=1e-9)           # the whole file, base included


@needs_panda
def test_the_default_pd_gains_are_adapted_to_a_sampled_loop_stable_with_the_margin(arm, capsys):
    _, config, robot, model = arm
    d = np.diag(robot.mass_matrix(robot.q0))
    assert _radius(model.Phi, model.Gamma, d * 400.0, 2 * 0.7 * 20.0 * d) > 1.0    # the 20 rad/s rule: unstable
    gains = robot_pd_gains(robot, model)
    assert gains.adapted and gains.bandwidth_rad_s < 20.0
    assert _radius(model.Phi, model.Gamma, gains.Kp, gains.Kd) < 1.0
    assert _radius(model.Phi, model.Gamma, GAIN_MARGIN * gains.Kp, GAIN_MARGIN * gains.Kd) < 1.0
    np.testing.assert_allclose(gains.Kp, d * gains.bandwidth_rad_s ** 2, rtol=1e-12)


@needs_panda
def test_the_z1_runs_from_its_scenario_file_with_notes_only_and_an_exported_certificate(tmp_path):
    """``reproduce_paper.py --config docs/scenarios/z1.json`` (1 s): every stderr line under ``--quiet`` is a
    note, the parser's friction warning once (six joints, three plants before this change: 18 raw
    ``WARNING:drake:`` lines and more per joint loop), the PD rule's adaptation once; the design uses
    the file's limits and its certificate re-checks from dob_design.json alone."""
    import os
    import subprocess
    import sys

    from tests.certificate_check import recheck_exported

    out = tmp_path / "out"
    process = subprocess.run([sys.executable, str(SCENARIOS.parents[1] / "scripts" / "reproduce_paper.py"),
                              "--config", str(SCENARIOS / "z1.json"), "--duration", "1", "--seed", "0",
                              "--out", str(out), "--quiet"], capture_output=True, text=True, timeout=300,
                             env=dict(os.environ, MPLBACKEND="Agg"))
    assert process.returncode == 0, process.stderr[-3000:]
    lines = process.stderr.splitlines()
    assert lines and all(line.startswith("note: ") for line in lines), lines
    assert [line for line in lines if "'friction'" in line] == [
        "note: drake: z1.urdf (6 times): A joint has specified a non-zero value for the 'friction' attribute of a "
        "joint/dynamics tag. MultibodyPlant does not currently support non-zero joint friction."]
    assert len([line for line in lines if line.startswith("note: PD baseline: ")]) == 1, lines
    metrics = json.loads((out / "metrics.json").read_text())
    limits = list(_file_joints(example_robot_data_root() / ARMS["z1"], ("jointGripper",)).values())
    assert metrics["robot"]["tau_limits_source"] == "the file's <limit effort>"
    assert metrics["lmi"]["tau_max"] == limits and metrics["robot"]["pd_bandwidth_rad_s"] < 20.0
    exported = json.loads((out / "dob_design.json").read_text())
    assert exported["tau_max"] == limits and recheck_exported(exported) == []


@needs_panda
def test_the_xarm7_design_at_its_calibrated_bounds_rechecks_from_its_export():
    """The sector design of the xArm7 at the bounds its 130 s run calibrated (8.0, 0.47 N m, seed 0,
    docs/robots.md), with the file's limits as tau_max, re-checked from its JSON alone."""
    from diagrams.run.robot_run import design_robot_controller
    from tests.certificate_check import recheck_exported

    config = load_config(ScenarioConfig, SCENARIOS / "xarm7.json")
    robot = load_robot(config.robot)
    design = design_robot_controller(config, robot, nominal_model_from_robot(robot, config.T), 8.0, 0.47)
    exported = json.loads(json.dumps(design.to_json_dict()))
    limits = list(_file_joints(example_robot_data_root() / ARMS["xarm7"], ()).values())
    assert exported["certificate"] == "sector" and exported["tau_max"] == limits
    assert recheck_exported(exported) == []


EVERY_ARM = {   # robot sections of the arms of example-robot-data that the project runs (docs/robots.md)
    "panda": {"preset": "panda"},
    "z1": json.loads((SCENARIOS / "z1.json").read_text())["robot"],
    "xarm7": json.loads((SCENARIOS / "xarm7.json").read_text())["robot"],
    "ur5": {"preset": "file", "path": "package://example-robot-data/robots/ur_description/urdf/ur5_robot.urdf",
            "end_effector_frame": "tool0", "q0": [0.0, -1.2, 1.5, -1.9, -1.57, 0.0]},
}


@needs_panda
@pytest.mark.parametrize("name", sorted(EVERY_ARM))
def test_the_default_pd_gains_are_stable_when_sampled_on_every_arm(name):
    """The rule's gains on each arm, checked with numpy's eigenvalues (not the library's radius): the
    sampled loop is stable as given and with both gains x1.5; the Panda and the UR5 keep 20 rad/s."""
    from diagrams.config import config_from_dict

    config = config_from_dict(ScenarioConfig, {"robot": EVERY_ARM[name]})
    robot = load_robot(config.robot)
    model = nominal_model_from_robot(robot, config.T)
    gains = robot_pd_gains(robot, model)
    for factor in (1.0, GAIN_MARGIN):
        assert _radius(model.Phi, model.Gamma, factor * gains.Kp, factor * gains.Kd) < 1.0
    assert (gains.bandwidth_rad_s == 20.0) == (name in ("panda", "ur5"))

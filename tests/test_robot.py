"""Robot loading from URDF (systems.robot): dynamics against independent references, bad input.

The 2-link URDF is written here by hand from Table 2 (no systems/arm.py code): its plant's mass
matrix and gravity must equal Spong's closed form (tests/reference_dynamics.py) and the code-built
arm's. The Panda tests need the optional ``example-robot-data`` package and skip without it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from systems.robot import RobotConfig, RobotLoadError, load_robot
from tests.reference_dynamics import gravity_vector_2link, mass_matrix_2link
from tests.robots import needs_panda


@dataclass
class Table2:
    masses = (1.0, 1.0)
    lengths = (0.2, 0.2)
    com_distances = (0.1, 0.1)
    inertias = (0.003, 0.003)
    gravity = (0.0, -9.81, 0.0)


def _link(name: str, mass: float, com: float, izz: float) -> str:
    return (f'<link name="{name}"><inertial><origin xyz="{com} 0 0"/><mass value="{mass}"/>'
            f'<inertia ixx="{izz * 1e-3}" ixy="0" ixz="0" iyy="{izz}" iyz="0" izz="{izz}"/></inertial></link>')


TWO_LINK_URDF = f"""<?xml version="1.0"?>
<robot name="two_link">
  <link name="base"/>
  {_link("link1", 1.0, 0.1, 0.003)}
  {_link("link2", 1.0, 0.1, 0.003)}
  <link name="hand"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="link1"/><axis xyz="0 0 1"/>
    <limit effort="7" lower="-10" upper="10" velocity="10"/></joint>
  <joint name="j2" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="0.2 0 0"/>
    <axis xyz="0 0 1"/><limit effort="3" lower="-10" upper="10" velocity="10"/></joint>
  <joint name="tool" type="fixed"><parent link="link2"/><child link="hand"/><origin xyz="0.2 0 0"/></joint>
</robot>
"""


@pytest.fixture()
def two_link_urdf(tmp_path):
    path = tmp_path / "two_link.urdf"
    path.write_text(TWO_LINK_URDF)
    return path


def _file_config(path, **kwargs) -> RobotConfig:
    return RobotConfig(preset="file", path=str(path), end_effector_frame="hand", q0=(0.3, 1.1),
                       gravity=(0.0, -9.81, 0.0), **kwargs)


def test_urdf_two_link_matches_spong_and_the_code_built_arm(two_link_urdf):
    robot = load_robot(_file_config(two_link_urdf))
    code_built = load_robot(RobotConfig(preset="two_link"))
    assert robot.n == 2 and robot.joint_names == ("j1", "j2")
    np.testing.assert_allclose(robot.tau_limits, [7.0, 3.0])        # the file's effort limits
    for q in ([0.3, 1.1], [-2.0, 0.4], [1.0, -2.5]):
        M = robot.mass_matrix(q)
        np.testing.assert_allclose(M, mass_matrix_2link(q, Table2()), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(M, code_built.mass_matrix(q), rtol=1e-12, atol=1e-14)
        G = robot.gravity_torque(q)
        np.testing.assert_allclose(G, gravity_vector_2link(q, Table2()), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(G, code_built.gravity_torque(q), rtol=1e-12, atol=1e-12)
        p = robot.end_effector_pose(q).translation()
        np.testing.assert_allclose(p[:2], [0.2 * math.cos(q[0]) + 0.2 * math.cos(q[0] + q[1]),
                                           0.2 * math.sin(q[0]) + 0.2 * math.sin(q[0] + q[1])], atol=1e-14)


def test_model_error_applies_to_the_true_plant_only(two_link_urdf):
    robot = load_robot(_file_config(two_link_urdf, scaled_links=("link2",), mass_scale=1.5,
                                    inertia_scale=2.0, payload_mass=0.4))
    q = np.array([0.3, 1.1])
    true = robot.mass_matrix(q, true_plant=True)
    # link 2: m 1.5, I 0.006; a 0.4 kg point (sphere of radius 0.02 m) at the tip, l = 0.2 from joint 2
    sphere = 0.4 * 0.4 * 0.02 ** 2
    expected = mass_matrix_2link(q, type("P", (), dict(
        masses=(1.0, 1.5), lengths=(0.2, 0.2), com_distances=(0.1, 0.1), inertias=(0.003, 0.006),
        gravity=(0.0, -9.81, 0.0)))())
    c1 = math.cos(q[1])
    # payload as a point mass m_p at distance r2 = 0.2 along link 2 (plus its own small inertia)
    mp, l1, r2 = 0.4, 0.2, 0.2
    payload = np.array([[mp * (l1 ** 2 + r2 ** 2 + 2 * l1 * r2 * c1) + sphere, mp * (r2 ** 2 + l1 * r2 * c1) + sphere],
                        [mp * (r2 ** 2 + l1 * r2 * c1) + sphere, mp * r2 ** 2 + sphere]])
    np.testing.assert_allclose(true, expected + payload, rtol=1e-12)
    np.testing.assert_allclose(robot.mass_matrix(q), mass_matrix_2link(q, Table2()), rtol=1e-12)


def test_bad_robot_input_names_the_field(tmp_path, two_link_urdf):
    with pytest.raises(RobotLoadError, match=r"robot.path: expected an existing URDF or SDF file, got .*missing.urdf"):
        load_robot(RobotConfig(preset="file", path=str(tmp_path / "missing.urdf"), end_effector_frame="x"))
    with pytest.raises(RobotLoadError, match=r"robot.end_effector_frame: expected a frame of the model \(.*'hand'.*\), got 'gripper'"):
        load_robot(RobotConfig(preset="file", path=str(two_link_urdf), end_effector_frame="gripper"))
    with pytest.raises(RobotLoadError, match=r"robot.q0: expected 2 entries"):
        load_robot(RobotConfig(preset="file", path=str(two_link_urdf), end_effector_frame="hand", q0=(0.0,) * 7))
    with pytest.raises(RobotLoadError, match=r"expects 7 joints, the model has 2"):
        load_robot(_file_config(two_link_urdf), n_joints=7)
    floating = tmp_path / "floating.urdf"
    floating.write_text(TWO_LINK_URDF.replace('<link name="base"/>', '<link name="world"/><link name="base"/>'
                                              '<joint name="free" type="floating"><parent link="world"/>'
                                              '<child link="base"/></joint>'))
    with pytest.raises(RobotLoadError, match=r"robot.path: expected a fixed-base arm, got floating.urdf with a floating base \(joint 'free'"):
        load_robot(_file_config(floating))
    with pytest.raises(RobotLoadError, match=r"robot.path: expected a URDF or SDF file"):
        RobotConfig(preset="file")


def test_missing_robot_package_says_what_to_install(monkeypatch):
    import systems.robot as robot_module

    monkeypatch.setattr(robot_module.sys, "path", [])
    monkeypatch.setattr(robot_module.site, "getsitepackages", lambda: [])
    monkeypatch.setattr(robot_module.site, "getusersitepackages", lambda: "/nonexistent")
    with pytest.raises(RobotLoadError, match=r'pip install -e "\.\[robots\]"'):
        load_robot(RobotConfig(preset="panda"))


@needs_panda
def test_panda_loads_with_seven_actuated_joints_and_the_default_model_error():
    robot = load_robot(RobotConfig(preset="panda"))
    assert robot.n == 7 and robot.nominal_plant.num_actuated_dofs() == 7
    np.testing.assert_allclose(robot.tau_limits, [87, 87, 87, 87, 12, 12, 12])
    total = [p.CalcTotalMass(p.CreateDefaultContext()) for p in (robot.nominal_plant, robot.true_plant)]
    # +20 % on links 5-7 (URDF masses 1.225946, 1.666555, 0.735522 kg) and the 0.5 kg payload
    assert total[1] - total[0] == pytest.approx(0.2 * (1.225946 + 1.666555 + 0.735522) + 0.5, rel=1e-9)
    M = robot.mass_matrix(robot.q0)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    # gravity = dV/dq, checked by central differences of the potential energy of the same plant
    plant, context = robot.nominal_plant, robot.nominal_plant.CreateDefaultContext()
    h = 1e-6
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = h
        plant.SetPositions(context, robot.q0 + dq)
        up = plant.CalcPotentialEnergy(context)
        plant.SetPositions(context, robot.q0 - dq)
        down = plant.CalcPotentialEnergy(context)
        assert robot.gravity_torque(robot.q0)[i] == pytest.approx((up - down) / (2 * h), abs=1e-6)


def _reproduce_panda(tmp_path, robot_section: dict, duration: str = "2", robot_option: tuple = ("--robot", "panda")):
    """``scripts/reproduce_paper.py --robot panda --config`` with ``robot_section``, in ``tmp_path``."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    (tmp_path / "config.json").write_text(json.dumps({"robot": robot_section}))
    script = Path(__file__).resolve().parents[1] / "scripts" / "reproduce_paper.py"
    return subprocess.run([sys.executable, str(script), *robot_option, "--config", "config.json",
                           "--duration", duration, "--out", "out", "--quiet"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120, env=dict(os.environ, MPLBACKEND="Agg"))


def _assert_one_line_refusal(process, tmp_path, *expected: str) -> None:
    lines = process.stderr.splitlines()
    assert process.returncode == 2, process.stderr
    assert "Traceback" not in process.stderr and len(lines) == 1, process.stderr
    assert lines[0].startswith("error: config.json: "), lines[0]
    for text in expected:
        assert text in lines[0], (text, lines[0])
    assert not (tmp_path / "out").exists()            # nothing written


@needs_panda
def test_reproduce_refuses_a_missing_urdf_before_writing(tmp_path):
    process = _reproduce_panda(tmp_path, {"preset": "file", "path": str(tmp_path / "missing.urdf"),
                                          "end_effector_frame": "hand"})
    _assert_one_line_refusal(process, tmp_path, "robot.path: expected an existing URDF or SDF file", "missing.urdf")


def test_the_config_files_robot_section_picks_the_arm_without_the_option(tmp_path):
    """No ``--robot``: a config whose robot.preset is 'file' runs the robot path, so its missing URDF
    is refused (not silently ignored by a two-link run)."""
    process = _reproduce_panda(tmp_path, {"preset": "file", "path": str(tmp_path / "missing.urdf"),
                                          "end_effector_frame": "hand"}, robot_option=())
    _assert_one_line_refusal(process, tmp_path, "robot.path: expected an existing URDF or SDF file", "missing.urdf")


@needs_panda
def test_reproduce_refuses_a_floating_base_and_a_joint_count_mismatch_before_writing(tmp_path):
    floating = tmp_path / "floating.urdf"
    floating.write_text(TWO_LINK_URDF.replace('<link name="base"/>', '<link name="world"/><link name="base"/>'
                                              '<joint name="free" type="floating"><parent link="world"/>'
                                              '<child link="base"/></joint>'))
    process = _reproduce_panda(tmp_path, {"preset": "file", "path": str(floating), "end_effector_frame": "hand"})
    _assert_one_line_refusal(process, tmp_path, "robot.path: expected a fixed-base arm", "floating.urdf")
    process = _reproduce_panda(tmp_path, {"q0": [0.0, 0.0, 0.0]})
    _assert_one_line_refusal(process, tmp_path, "robot.q0: expected 7 entries", "got 3")


@needs_panda
def test_reproduce_calibrates_a_2s_run_and_refuses_one_too_short_to_calibrate(tmp_path):
    import json

    process = _reproduce_panda(tmp_path, {})                 # --duration 2: PD and DOB calibration runs
    assert process.returncode == 0 and "Traceback" not in process.stderr, process.stderr
    joint = json.loads((tmp_path / "out" / "metrics.json").read_text())["joint"]
    runs = [step["run"] for step in joint["calibration"]["iterations"]]
    assert runs[0] == "pd_calibration" and runs[1] == "dob_calibration_0"
    assert joint["certified"] == (joint["certificate"]["reasons"] == [])
    process = _reproduce_panda(tmp_path, {}, duration="0.02")
    assert process.returncode == 2 and process.stderr.splitlines() == [
        "error: --duration: expected at least 0.04 s (4 samples of T = 0.01 s for the calibration of "
        "the DOB bounds), got 0.02"], process.stderr

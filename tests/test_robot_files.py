"""Robot files as users write them (systems.robot, systems.robot_description, diagrams.config):
name lists in scenario files, a base the file welds to ``world``, effort limits beside
``<transmission>`` references, the PD rule that adapts, and Drake's log lines as notes.

The arm is written here by hand: the paper's planar 2-link arm (Table 2) in a ROS-style URDF
(``<link name="world"/>`` welded to the base, a gripper joint, ``<transmission>`` blocks naming the
joints, joint friction Drake ignores). Its dynamics are checked against Spong's closed form
(tests/reference_dynamics.py), its limits against the file's text, the PD rule against numpy's
eigenvalues of the sampled loop. No example-robot-data needed (tests/test_arms.py loads its arms).
"""
from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

import systems.notes as notes
from diagrams.config import ScenarioConfig, load_config
from systems.pd_gains import BANDWIDTH_STEP, GAIN_MARGIN, default_pd_gains
from systems.robot import RobotConfig, RobotLoadError, load_robot
from tests.reference_dynamics import gravity_vector_2link, mass_matrix_2link
from tests.test_robot import Table2   # the paper's Table 2, as tests/test_robot.py writes it

ROOT = Path(__file__).resolve().parents[1]


def _link(name: str, mass: float, izz: float) -> str:
    return (f'<link name="{name}"><inertial><origin xyz="0.1 0 0"/><mass value="{mass}"/>'
            f'<inertia ixx="{izz * 1e-3}" ixy="0" ixz="0" iyy="{izz}" iyz="0" izz="{izz}"/></inertial></link>')


def _transmission(joint: str) -> str:
    return (f'<transmission name="t_{joint}"><type>transmission_interface/SimpleTransmission</type>'
            f'<joint name="{joint}"><hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>'
            f'</joint><actuator name="motor_{joint}"><mechanicalReduction>1</mechanicalReduction></actuator>'
            f'</transmission>')


def ros_arm_urdf(transmissions: bool = True) -> str:
    """Table 2's arm as a ROS description: world -> base welded by the file, j1, j2 (efforts 7 and
    3 N m, friction Drake ignores), a prismatic gripper joint (effort 20 N, a massless finger) to
    weld, the hand frame."""
    return f"""<?xml version="1.0"?>
<robot name="ros_arm">
  <link name="world"/>
  <joint name="base_joint" type="fixed"><parent link="world"/><child link="base"/></joint>
  <link name="base"/>
  {_link("link1", 1.0, 0.003)}
  {_link("link2", 1.0, 0.003)}
  <link name="hand"/>
  <link name="finger"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="link1"/><axis xyz="0 0 1"/>
    <dynamics damping="0" friction="0.5"/><limit effort="7" lower="-10" upper="10" velocity="10"/></joint>
  <joint name="j2" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="0.2 0 0"/>
    <axis xyz="0 0 1"/><dynamics damping="0" friction="0.5"/><limit effort="3" lower="-10" upper="10" velocity="10"/></joint>
  <joint name="tool" type="fixed"><parent link="link2"/><child link="hand"/><origin xyz="0.2 0 0"/></joint>
  <joint name="gripper" type="prismatic"><parent link="hand"/><child link="finger"/><axis xyz="1 0 0"/>
    <limit effort="20" lower="0" upper="0.04" velocity="0.1"/></joint>
  {"".join(_transmission(j) for j in ("j1", "j2", "gripper")) if transmissions else ""}
</robot>
"""


@pytest.fixture()
def ros_arm(tmp_path):
    path = tmp_path / "ros_arm.urdf"
    path.write_text(ros_arm_urdf())
    return path


@pytest.fixture()
def fresh_notes(monkeypatch):
    """A process whose notes are not printed yet (systems.notes prints each text once per process)."""
    monkeypatch.setattr(notes, "_PRINTED", set())


def _config(path, welded_joints=("gripper",), **kwargs) -> RobotConfig:
    return RobotConfig(preset="file", path=str(path), end_effector_frame="hand", q0=(0.3, 1.1),
                       gravity=(0.0, -9.81, 0.0), welded_joints=welded_joints, **kwargs)


# ----------------------------------------------------------------------------------------------
# the file: base welded by the file, limits, names
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("transmissions", [True, False])
def test_a_file_that_welds_its_base_to_world_loads_with_its_effort_limits(tmp_path, transmissions, fresh_notes):
    """No ``robot.base_link``: the file's ``world`` link is Drake's world; the ``<joint name="j1">``
    references inside ``<transmission>`` do not hide the joints' ``<limit effort>`` (before: every
    limit inf with transmissions, tau_max then fell back to dob.tau_max; the load refused the base)."""
    path = tmp_path / "ros_arm.urdf"
    path.write_text(ros_arm_urdf(transmissions))
    robot = load_robot(_config(path))
    assert robot.n == 2 and robot.joint_names == ("j1", "j2")
    np.testing.assert_array_equal(robot.tau_limits, [7.0, 3.0])
    assert robot.tau_limits_source == "the file's <limit effort>"
    for q in ([0.3, 1.1], [-1.0, 0.4]):
        q = np.asarray(q)
        np.testing.assert_allclose(robot.mass_matrix(q), mass_matrix_2link(q, Table2), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(robot.gravity_torque(q), gravity_vector_2link(q, Table2), rtol=1e-9, atol=1e-12)


def test_unknown_names_are_refused_listing_the_known_ones(ros_arm):
    with pytest.raises(RobotLoadError, match=r"robot.welded_joints: expected moving joints of ros_arm.urdf "
                                             r"\(gripper, j1, j2\), got 'finger_joint'"):
        load_robot(_config(ros_arm, welded_joints=("finger_joint",)))
    with pytest.raises(RobotLoadError, match=r"robot.welded_joints: .* got 'tool'"):       # a weld already
        load_robot(_config(ros_arm, welded_joints=("tool",)))
    with pytest.raises(RobotLoadError, match=r"robot.scaled_links: expected links with <inertial> of ros_arm.urdf "
                                             r"\(link1, link2\), got 'wrist_2_link'"):
        load_robot(_config(ros_arm, scaled_links=("wrist_2_link",)))
    with pytest.raises(RobotLoadError, match=r"robot.base_link: expected a body of ros_arm.urdf \(.*link1.*\), "
                                             r"got 'pedestal'"):
        load_robot(_config(ros_arm, base_link="pedestal"))


def test_an_unknown_package_uri_is_refused_naming_the_known_packages():
    with pytest.raises(RobotLoadError, match=r"robot.path: expected a package:// URI of a known package "
                                             r"\(.*drake.*\), got 'package://no_such_package/arm.urdf'"):
        load_robot(RobotConfig(preset="file", path="package://no_such_package/arm.urdf", end_effector_frame="x"))


@pytest.mark.parametrize("suffix", [".json", ".yaml"])
def test_name_lists_from_json_and_yaml_files_reach_the_loaded_robot(tmp_path, ros_arm, suffix):
    section = {"preset": "file", "path": str(ros_arm), "end_effector_frame": "hand", "q0": [0.3, 1.1],
               "gravity": [0.0, -9.81, 0.0], "welded_joints": ["gripper"], "scaled_links": ["link2"],
               "mass_scale": 1.5, "inertia_scale": 1.5}
    path = tmp_path / f"scenario{suffix}"
    path.write_text(json.dumps({"robot": section, "contact": {"axes": ["x", "z"]}}) if suffix == ".json" else
                    _yaml({"robot": section, "contact": {"axes": ["x", "z"]}}))
    config = load_config(ScenarioConfig, path)
    assert config.robot.welded_joints == ("gripper",) and config.robot.scaled_links == ("link2",)
    assert config.contact.axes == ("x", "z")
    robot = load_robot(config.robot)
    heavy = type("Heavy", (Table2,), {"masses": (1.0, 1.5), "inertias": (0.003, 0.0045)})
    q = np.array([0.3, 1.1])
    np.testing.assert_allclose(robot.mass_matrix(q, true_plant=True), mass_matrix_2link(q, heavy), rtol=1e-9)


def _yaml(data) -> str:
    import yaml

    return yaml.safe_dump(data, sort_keys=False)


@pytest.mark.parametrize("suffix", [".json", ".yaml"])
@pytest.mark.parametrize("field, value, expected", [
    ("scaled_links", [3], 'robot.scaled_links[0]: expected a name (a string), got 3'),
    ("welded_joints", ["gripper", 1.5], "robot.welded_joints[1]: expected a name (a string), got 1.5"),
    ("welded_joints", "gripper", 'robot.welded_joints: expected a list of names or null, got the string "gripper"'),
])
def test_a_number_where_a_name_is_expected_is_refused_by_the_loader(tmp_path, suffix, field, value, expected):
    from diagrams.config import ConfigError

    path = tmp_path / f"scenario{suffix}"
    data = {"robot": {"preset": "file", "path": "arm.urdf", "end_effector_frame": "hand", field: value}}
    path.write_text(json.dumps(data) if suffix == ".json" else _yaml(data))
    with pytest.raises(ConfigError) as caught:
        load_config(ScenarioConfig, path)
    assert str(caught.value) == f"{path}: {expected}"


def _reproduce(tmp_path, name: str, text: str, *options: str):
    (tmp_path / name).write_text(text)
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "reproduce_paper.py"), "--config", name,
                           "--out", "out", "--quiet", *options], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120, env=dict(os.environ, MPLBACKEND="Agg"))


@pytest.mark.parametrize("suffix", [".json", ".yaml"])
def test_the_script_takes_name_lists_and_refuses_a_number_or_an_unknown_name_in_one_line(tmp_path, ros_arm, suffix):
    """Through ``scripts/reproduce_paper.py``: the names are accepted (the run gets as far as the
    duration check, after the robot loaded with them), a number and an unknown name are one
    ``error:`` line each, exit 2, nothing written."""
    write = json.dumps if suffix == ".json" else _yaml
    base = {"preset": "file", "path": str(ros_arm), "end_effector_frame": "hand", "q0": [0.3, 1.1],
            "gravity": [0.0, -9.81, 0.0], "welded_joints": ["gripper"]}
    name = f"config{suffix}"
    cases = [({**base, "scaled_links": ["link2"]}, ("--duration", "0.02"),
              "error: --duration: expected at least 0.04 s"),
             ({**base, "scaled_links": [2]}, (), f"error: {name}: robot.scaled_links[0]: expected a name (a string), got 2"),
             ({**base, "welded_joints": ["gripper", "elbow"]}, (),
              f"error: {name}: robot.welded_joints: expected moving joints of ros_arm.urdf (gripper, j1, j2), got 'elbow'"),
             ({**base, "scaled_links": ["wrist_2_link"]}, (),
              f"error: {name}: robot.scaled_links: expected links with <inertial> of ros_arm.urdf (link1, link2), "
              f"got 'wrist_2_link'")]
    for section, options, expected in cases if suffix == ".json" else cases[:2]:   # (YAML: the same checker)
        process = _reproduce(tmp_path, name, write({"robot": section}), *options)
        lines = [line for line in process.stderr.splitlines() if not line.startswith("note: ")]
        assert process.returncode == 2 and "Traceback" not in process.stderr, process.stderr
        assert len(lines) == 1 and lines[0].startswith(expected), process.stderr
        assert not (tmp_path / "out").exists()


# ----------------------------------------------------------------------------------------------
# Drake's log lines as notes
# ----------------------------------------------------------------------------------------------
def test_the_parsers_warnings_are_one_note_each_and_no_raw_drake_line(ros_arm, fresh_notes, capfd):
    load_robot(_config(ros_arm))             # three plants, each parse warns twice (j1, j2 friction)
    load_robot(_config(ros_arm))
    err = capfd.readouterr().err.splitlines()
    friction = [line for line in err if "'friction'" in line]
    assert friction == ["note: drake: ros_arm.urdf (2 times): A joint has specified a non-zero value for the "
                        "'friction' attribute of a joint/dynamics tag. MultibodyPlant does not currently support "
                        "non-zero joint friction."], err
    assert not [line for line in err if "drake" in line and not line.startswith("note: ")], err


@pytest.fixture()
def drake_logger():
    """Drake's logger restored after the test (its handlers, propagation, level)."""
    logger = logging.getLogger("drake")
    saved = logger.handlers[:], logger.propagate, logger.level
    yield logger
    logger.handlers, logger.propagate = saved[0], saved[1]
    logger.setLevel(saved[2])


def test_routed_drake_records_are_notes_once_each(drake_logger, fresh_notes, capfd):
    drake_logger.setLevel(logging.INFO)                  # Drake's default
    notes.route_drake_log_to_notes()
    notes.route_drake_log_to_notes()                     # idempotent: one handler
    for _ in range(13):
        drake_logger.info("Clarabel returns NumericalError")
    drake_logger.warning("x.urdf:4: warning: something else")
    drake_logger.debug("not shown")
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(ros_arm_urdf(transmissions=False), "urdf")   # Drake's own C++ log records
    assert capfd.readouterr().err.splitlines() == [
        "note: drake: Clarabel returns NumericalError", "note: drake: something else",
        "note: drake: A joint has specified a non-zero value for the 'friction' attribute of a joint/dynamics tag. "
        "MultibodyPlant does not currently support non-zero joint friction."]


# ----------------------------------------------------------------------------------------------
# the PD rule
# ----------------------------------------------------------------------------------------------
def _coupled_model(T: float = 0.01):
    """A 2-joint arm linearised (M with strong coupling, a light distal joint, joint damping b),
    ZOH by the matrix exponential (scipy, not the library's zero_order_hold)."""
    M = np.array([[0.30, 0.11], [0.11, 0.054]])
    b = np.array([0.0, 0.5])
    n = 2
    A = np.block([[np.zeros((n, n)), np.eye(n)], [np.zeros((n, n)), -np.linalg.solve(M, np.diag(b))]])
    B = np.vstack([np.zeros((n, n)), np.linalg.inv(M)])
    block = scipy.linalg.expm(np.block([[A, B], [np.zeros((n, 2 * n)), np.zeros((n, n))]]) * T)
    return M, block[:2 * n, :2 * n], block[:2 * n, 2 * n:]


def _radius(Phi, Gamma, Kp, Kd) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(Phi - Gamma @ np.hstack([np.diag(Kp), np.diag(Kd)])))))


def test_the_pd_rule_lowers_wn_until_the_sampled_loop_is_stable_with_the_margin():
    M, Phi, Gamma = _coupled_model()
    gains = default_pd_gains(np.diag(M), Phi, Gamma)
    d = np.diag(M)
    assert _radius(Phi, Gamma, d * 20.0 ** 2, 2 * 0.7 * 20.0 * d) > 1.0         # the default is unstable here
    wn = gains.bandwidth_rad_s
    assert gains.adapted and wn < 20.0
    np.testing.assert_allclose(gains.Kp, d * wn ** 2, rtol=1e-12)
    np.testing.assert_allclose(gains.Kd, 2 * 0.7 * wn * d, rtol=1e-12)
    assert _radius(Phi, Gamma, gains.Kp, gains.Kd) == pytest.approx(gains.spectral_radius, abs=1e-12)
    assert gains.spectral_radius < 1.0
    assert _radius(Phi, Gamma, GAIN_MARGIN * gains.Kp, GAIN_MARGIN * gains.Kd) < 1.0
    above = wn / BANDWIDTH_STEP                         # the last wn refused: fails as given or with the margin
    assert max(_radius(Phi, Gamma, f * d * above ** 2, f * 2 * 0.7 * above * d) for f in (1.0, GAIN_MARGIN)) >= 1.0
    assert gains.tried[-1][0] == pytest.approx(above) and "using wn = " in gains.note


def test_the_pd_rule_keeps_20_rad_s_where_it_is_stable_and_refuses_when_nothing_is():
    M, Phi, Gamma = _coupled_model()
    heavy = default_pd_gains(np.diag(M), Phi, Gamma, bandwidth_rad_s=2.0)
    assert not heavy.adapted and heavy.note is None and heavy.bandwidth_rad_s == 2.0
    unstable = Phi.copy()
    unstable[0, 0] = 1.5                                 # an open-loop mode no PD of this form moves
    with pytest.raises(ValueError, match=r"robot.pd_Kp, robot.pd_Kd: no default PD gains are stable"):
        default_pd_gains(np.diag(M), unstable, np.zeros_like(Gamma))


def test_a_joint_without_an_effort_limit_takes_dob_tau_max_and_says_so(tmp_path, fresh_notes, capsys):
    from diagrams.wiring.robot import design_tau_max

    path = tmp_path / "ros_arm.urdf"
    path.write_text(ros_arm_urdf(transmissions=False).replace('<limit effort="3" ', '<limit '))
    robot = load_robot(_config(path))
    assert robot.tau_limits[0] == 7.0 and np.isinf(robot.tau_limits[1])
    assert robot.tau_limits_source == "the file's <limit effort>, dob.tau_max for j2 (no limit in the file)"
    config = ScenarioConfig()
    np.testing.assert_array_equal(design_tau_max(config, robot), [7.0, config.dob.tau_max])
    design_tau_max(config, robot)
    assert [line for line in capsys.readouterr().err.splitlines() if line.startswith("note: robot:")] == [
        f"note: robot: no effort limit for j2 in the model: the DOB design takes dob.tau_max ({config.dob.tau_max:g} N m) there"]

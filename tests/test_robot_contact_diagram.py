"""The Panda contact diagram at physical scale: built from the robot blocks and simulated a few seconds."""
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from diagrams.wiring.robot_contact import build_robot_contact_diagram, robot_contact_scenario
from diagrams.config import ConfigError
from diagrams.run.robot_run import design_robot_controller
from systems.nominal_model import nominal_model_from_robot
from systems.robot import load_robot
from tests.robots import needs_panda

# the Panda cascade's calibrated design bounds (docs/robots.md: 8.53, 0.395 N m); a fixed design
# keeps this check short (the certified calibration is the pipeline's)
WBAR, DBAR = 8.53, 0.395


@pytest.fixture(scope="module")
def panda():
    config = robot_contact_scenario(duration=3.0)
    robot = load_robot(config.robot)
    model = nominal_model_from_robot(robot, config.T)
    return robot, model, design_robot_controller(config, robot, model, WBAR, DBAR)


def simulate(config, panda, duration):
    robot, model, design = panda
    diagram, handles = build_robot_contact_diagram(config, robot, design, model)
    simulator = Simulator(diagram)
    simulator.get_mutable_integrator().set_maximum_step_size(config.T)
    simulator.AdvanceTo(duration)
    return handles, simulator.get_context()


def data(log, context):
    return log.FindLog(context).data().T


@needs_panda
def test_panda_in_the_medium_with_the_joint_torque_estimate_has_forces_of_a_few_newtons(panda):
    """Defaults (Ke = 500 N/m, Ce = 10 +- 8 N s/m, 6 mm set point, joint-torque estimate with noise,
    learner and oracle twin), 3 s: every log finite, mean |fe| over the last second 0.5 .. 50 N on
    every axis, penetration within 1 mm of the set point's oracle equilibrium, reference steps <= 3 mm,
    no saturation after 1 s, and the estimate's offset (payload + model error) visible in z."""
    config = robot_contact_scenario(duration=3.0)
    handles, context = simulate(config, panda, 3.0)
    assert handles.axes == ("x", "y", "z") and handles.frame == "panda_hand_tcp"
    for loop in handles.loops.values():
        force = data(loop.average_force_log, context)
        x = data(loop.penetration_log, context)
        state = data(loop.joint.state_log, context)
        for array in (force, x, state, data(loop.measured_force_log, context)):
            assert np.all(np.isfinite(array))
        mean_force = np.mean(np.abs(force[-100:]), axis=0)
        assert np.all((mean_force > 0.5) & (mean_force < 50.0)), mean_force
        assert np.all(np.abs(np.mean(x[-100:], axis=0) - 0.006) < 0.001)
        xr = data(loop.reference_log, context)
        assert np.max(np.abs(np.diff(xr[100:], axis=0))) <= 0.003 + 1e-12
        assert np.max(data(loop.joint.saturation_log, context)[100:]) == 0.0
    learned = handles.loops["learned"]
    offset = np.mean(data(learned.measured_force_log, context)[-100:] - data(learned.average_force_log, context)[-100:],
                     axis=0)
    assert abs(offset[2]) > 1.0          # the 0.5 kg payload alone is 4.9 N


@needs_panda
def test_a_subset_of_axes_with_the_wrist_sensor_holds_the_other_axis(panda):
    """contact.axes = x, z with the sensor: the medium acts on x and z only, y holds its set point
    (tip within 1 mm of the rest point), the sensor without noise reads the true average."""
    config = robot_contact_scenario(duration=1.0, overrides={"contact": {"axes": ["x", "z"], "force_source": "sensor",
                                                                          "include_oracle": False}})
    handles, context = simulate(config, panda, 1.0)
    loop = handles.loops["learned"]
    assert set(handles.loops) == {"learned"} and handles.axes == ("x", "z")
    np.testing.assert_allclose(data(loop.measured_force_log, context), data(loop.average_force_log, context),
                               atol=1e-12)
    robot = panda[0]
    plant = loop.joint.plant
    plant_context = plant.GetMyContextFromRoot(context)
    tip = plant.GetFrameByName(handles.frame).CalcPoseInWorld(plant_context).translation()
    assert abs(tip[1] - handles.p_rest[1]) < 0.001
    assert robot.n == 7


@pytest.mark.parametrize("overrides, field", [
    ({"contact": {"axes": ["x", "w"]}}, "contact.axes"),
    ({"contact": {"force_source": "strain_gauge"}}, "contact.force_source"),
    ({"environment": {"Ke": -1.0}}, "environment.Ke"),
    ({"environment": {"Ce_offset": 1.0, "Ce_amplitude": 2.0}}, "environment.Ce_offset"),
    ({"faults": {"joint_torque_noise_std": -0.1}}, "faults.joint_torque_noise_std"),
])
def test_bad_input_raises_naming_the_field(overrides, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        robot_contact_scenario(overrides=overrides)


@needs_panda
def test_a_contact_frame_not_in_the_model_raises(panda):
    robot, model, design = panda
    config = robot_contact_scenario(overrides={"contact": {"frame": "no_such_frame"}})
    with pytest.raises(ValueError, match="contact.frame"):
        build_robot_contact_diagram(config, robot, design, model)

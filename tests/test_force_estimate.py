"""The joint-torque force estimate f = pinv(J^T)(tau_model(q, v, vdot) - tau_J) with the nominal model,
and a learner that copes with the unknown offset it brings."""
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from systems.contact_medium import ContactMedium
from systems.environment import ConstantProfile
from systems.force_estimate import JointTorqueForceEstimate, low_pass_coefficient
from systems.robot import RobotConfig, load_robot
from systems.sensors import AveragingForceSensor
from tests.robots import needs_panda

sys.path.insert(0, str(Path(__file__).parent))
from test_contact_scaling import EVERY, run_sampled  # noqa: E402

T = 0.01
G = 9.81


def held_torque(robot, q, extra=None):
    """The true arm's gravity-holding torque at q (Drake's gravity generalised force of the true plant)."""
    plant = robot.true_plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    tau = -plant.CalcGravityGeneralizedForces(context)
    return tau if extra is None else tau + extra


def estimate_run(robot, torque, duration, medium_depth=None, cutoff_hz=1e9, noise_std=0.0):
    """Simulate the true arm under a constant torque (+ a medium in z when ``medium_depth``): the
    estimate's readings and the true force averaged per sample, each (n_samples, 3)."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(load_robot(robot.config).true_plant)
    plant.SetDefaultPositions(robot.q0)
    frame = robot.end_effector_frame
    source = builder.AddSystem(ConstantVectorSource(torque))
    builder.Connect(source.get_output_port(), plant.get_actuation_input_port())
    estimate = builder.AddSystem(JointTorqueForceEstimate(robot.nominal_plant, frame, T, noise_std, 0, cutoff_hz))
    builder.Connect(plant.get_state_output_port(), estimate.GetInputPort("state"))
    builder.Connect(plant.get_generalized_acceleration_output_port(), estimate.GetInputPort("acceleration"))
    builder.Connect(source.get_output_port(), estimate.GetInputPort("joint_torque"))
    logs = [LogVectorOutput(estimate.GetOutputPort("measured_force"), builder, T)]
    if medium_depth is not None:
        p_rest = robot.end_effector_pose(robot.q0).translation() - np.array([0.0, 0.0, medium_depth])
        medium = builder.AddSystem(ContactMedium(plant, frame, p_rest, ConstantProfile(Ce=10.0, Ke=500.0), T, ("z",)))
        builder.Connect(plant.get_state_output_port(), medium.GetInputPort("state"))
        builder.Connect(medium.GetOutputPort("generalized_force"), plant.get_applied_generalized_force_input_port())
        sensor = builder.AddSystem(AveragingForceSensor(3, T))
        builder.Connect(medium.GetOutputPort("force"), sensor.GetInputPort("force"))
        logs.append(LogVectorOutput(sensor.GetOutputPort("average_force"), builder, T))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.get_mutable_integrator().set_target_accuracy(1e-8)
    simulator.AdvanceTo(duration)
    context = simulator.get_context()
    return [log.FindLog(context).data().T for log in logs]


@pytest.fixture(scope="module")
def exact_panda():
    """The Panda with no model error: no payload, no scaled links (true = nominal)."""
    return load_robot(RobotConfig(preset="panda", payload_mass=0.0, scaled_links=()))


@needs_panda
def test_without_model_error_or_noise_the_estimate_is_the_true_averaged_force(exact_panda):
    """The arm pushed into a medium (4 mm of initial penetration, +1 N m on joint 2) and moving: the
    per-sample estimate equals the true contact force averaged over the same sample (the
    AveragingForceSensor of the medium's force). Tolerance 1e-4 N on forces of ~2 N: the
    error-controlled integrator (accuracy 1e-8) integrates both averages."""
    extra = np.zeros(7)
    extra[1] = 1.0
    estimated, true = estimate_run(exact_panda, held_torque(exact_panda, exact_panda.q0, extra), 0.5, 0.004)
    assert np.max(np.abs(true[1:, 2])) > 1.0                 # there is a force of newtons to estimate
    assert np.ptp(true[1:, 2]) > 0.1                         # and it changes (the arm moves)
    np.testing.assert_allclose(estimated[1:], true[1:], atol=1e-4)


@needs_panda
def test_payload_and_model_error_appear_as_a_pose_dependent_offset():
    """Held still in free space: with only the unmodelled 0.5 kg payload at the frame the estimate is
    its weight (0, 0, -m g) (J^T f exactly; tolerance 1e-6 N: the integrator); with the link mass
    error as well the offset depends on the pose (two poses differ by more than 0.05 N)."""
    payload = load_robot(RobotConfig(preset="panda", payload_mass=0.5, scaled_links=()))
    [estimated] = estimate_run(payload, held_torque(payload, payload.q0), 0.05)
    np.testing.assert_allclose(estimated[-1], [0.0, 0.0, -0.5 * G], atol=1e-6)
    offsets = []
    for delta in (0.0, 0.4):
        config = RobotConfig(preset="panda", q0=tuple(np.array(load_robot(RobotConfig(preset="panda")).q0)
                                                      + np.array([0, delta, 0, -delta, 0, 0, 0])))
        robot = load_robot(config)
        [estimated] = estimate_run(robot, held_torque(robot, robot.q0), 0.05)
        offsets.append(estimated[-1])
    assert np.linalg.norm(offsets[0] - offsets[1]) > 0.05
    assert np.linalg.norm(offsets[0] - [0.0, 0.0, -0.5 * G]) > 0.05     # the links' error is part of it


@needs_panda
def test_the_driver_filter_is_first_order_at_its_cut_off(exact_panda):
    """A constant force (the payload's weight from t = 0): the reading's step response is
    1 - (1 - a)^k with a = 1 - exp(-2 pi f_c T) (written out here), f_c = 5 Hz."""
    robot = load_robot(RobotConfig(preset="panda", payload_mass=0.5, scaled_links=()))
    [estimated] = estimate_run(robot, held_torque(robot, robot.q0), 0.2, cutoff_hz=5.0)
    a = 1.0 - math.exp(-2 * math.pi * 5.0 * T)
    assert low_pass_coefficient(5.0, T) == pytest.approx(a, rel=1e-14)
    k = np.arange(1, len(estimated))
    np.testing.assert_allclose(estimated[1:, 2], -0.5 * G * (1.0 - (1.0 - a) ** k), atol=1e-6)


def test_learner_with_an_offset_term_copes_with_an_unknown_slowly_varying_offset():
    """Physical scale (Ke = 500 N/m, Ce = 10 +- 8 N s/m), a force offset of 1.5 N drifting by +-0.5 N
    over the run and 0.05 N of noise: with the offset term in its force fit the learner's policy
    error stays small (median <= 2 %, max <= 15 % after 1000 samples, the issue's bounds); without
    it the offset is read as force and the error is several times larger."""
    def offset(k):
        return 1.5 + 0.5 * math.sin(2 * math.pi * k / 8000)

    settled = slice(1000 // EVERY, None)
    with_term = run_sampled(10.0, 8.0, 500.0, 1.0, 4e-8, 1.0, noise=0.05, fit_offset=True, offset=offset)[settled]
    without = run_sampled(10.0, 8.0, 500.0, 1.0, 4e-8, 1.0, noise=0.05, fit_offset=False, offset=offset)[settled]
    assert np.median(with_term) <= 0.02
    assert np.max(with_term) <= 0.15
    assert np.median(without) > 3 * np.median(with_term)

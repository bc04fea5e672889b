"""The n-axis Kelvin-Voigt medium at a frame of any MultibodyPlant, against closed forms."""
import math

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import PrismaticJoint, SpatialInertia, UnitInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from systems.contact_medium import ContactMedium
from systems.environment import ConstantProfile, SinusoidProfile
from tests.robots import needs_panda

MASS = 2.0
REST = np.array([0.1, -0.2, 0.3])


def point_mass_plant():
    """A 2 kg body on three prismatic joints (world x, y, z), no gravity: q = the body's position."""
    plant = MultibodyPlant(0.0)
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])
    bodies = [plant.world_body()]
    for i, axis in enumerate(np.eye(3)):
        mass = MASS if i == 2 else 0.0
        inertia = SpatialInertia(mass, np.zeros(3), UnitInertia(1e-3, 1e-3, 1e-3))
        body = plant.AddRigidBody(f"body_{i}", inertia)
        plant.AddJoint(PrismaticJoint(f"slide_{i}", bodies[-1].body_frame(), body.body_frame(), axis))
        bodies.append(body)
    plant.Finalize()
    return plant


def damped_oscillation(t, x0, v0, Ce, Ke, m=MASS):
    """Closed form of m x'' + Ce x' + Ke x = 0 (underdamped)."""
    a = Ce / (2 * m)
    w = math.sqrt(Ke / m - a * a)
    return np.exp(-a * t) * (x0 * np.cos(w * t) + (v0 + a * x0) / w * np.sin(w * t))


def simulate(axes, profile, q0, v0, duration=1.0):
    builder = DiagramBuilder()
    plant = builder.AddSystem(point_mass_plant())
    medium = builder.AddSystem(ContactMedium(plant, "body_2", REST, profile, 0.01, axes))
    builder.Connect(plant.get_state_output_port(), medium.GetInputPort("state"))
    builder.Connect(medium.GetOutputPort("generalized_force"), plant.get_applied_generalized_force_input_port())
    state_log = LogVectorOutput(plant.get_state_output_port(), builder, 0.01)
    parameters_log = LogVectorOutput(medium.GetOutputPort("parameters"), builder, 0.01)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    plant.SetPositionsAndVelocities(plant.GetMyMutableContextFromRoot(context), np.concatenate([q0, v0]))
    simulator.get_mutable_integrator().set_target_accuracy(1e-9)
    simulator.AdvanceTo(duration)
    return state_log.FindLog(context), parameters_log.FindLog(context)


def test_learned_axes_oscillate_as_the_closed_form_and_the_other_axis_is_free():
    """Axes x and z in the medium (Ke = 400 N/m, Ce = 6 N s/m), y not: x and z follow the damped
    oscillator's closed form about the rest point, y moves at its constant initial speed. Tolerance
    1e-6 m: the error-controlled integrator at accuracy 1e-9."""
    Ce, Ke = 6.0, 400.0
    q0 = REST + np.array([0.01, 0.0, -0.02])
    v0 = np.array([0.05, 0.03, 0.1])
    log, _ = simulate(("x", "z"), ConstantProfile(Ce=Ce, Ke=Ke), q0, v0)
    t, q = log.sample_times(), log.data()[:3].T
    for i in (0, 2):
        expected = REST[i] + damped_oscillation(t, q0[i] - REST[i], v0[i], Ce, Ke)
        np.testing.assert_allclose(q[:, i], expected, atol=1e-6)
    np.testing.assert_allclose(q[:, 1], q0[1] + v0[1] * t, atol=1e-9)


def test_outputs_are_the_kelvin_voigt_force_and_the_eq69_parameters_of_the_sample():
    """At a given state and time: f = -(Ce(k) xdot + Ke x) per learned axis with Ce(k) of eq. 69
    (written out here), J^T f = f for the prismatic body (J = I), zeros on the unlearned axis."""
    plant = point_mass_plant()
    profile = SinusoidProfile(Ce_offset=10.0, Ce_amplitude=8.0, Ce_rate=5e-4, Ke=500.0)
    medium = ContactMedium(plant, "body_2", REST, profile, 0.01, ("y", "z"))
    context = medium.CreateDefaultContext()
    q, v = REST + np.array([0.003, -0.002, 0.004]), np.array([0.2, -0.1, 0.05])
    medium.GetInputPort("state").FixValue(context, np.concatenate([q, v]))
    context.SetTime(12.345)
    k = 1234
    Ce = 10.0 + 8.0 * math.sin(5e-4 * k)
    expected = [0.0, -(Ce * v[1] + 500.0 * (q[1] - REST[1])), -(Ce * v[2] + 500.0 * (q[2] - REST[2]))]
    np.testing.assert_allclose(medium.GetOutputPort("force").Eval(context), expected, rtol=1e-12)
    np.testing.assert_allclose(medium.GetOutputPort("generalized_force").Eval(context), expected, rtol=1e-12)
    np.testing.assert_allclose(medium.GetOutputPort("axis_force").Eval(context), expected[1:], rtol=1e-12)
    np.testing.assert_allclose(medium.GetOutputPort("penetration").Eval(context), (q - REST)[1:], rtol=1e-12)
    np.testing.assert_allclose(medium.GetOutputPort("velocity").Eval(context), v[1:], rtol=1e-12)
    np.testing.assert_allclose(medium.GetOutputPort("parameters").Eval(context), [Ce, Ce, 500.0, 500.0],
                               rtol=1e-12)


@needs_panda
def test_panda_held_still_receives_j_transpose_f():
    """On the Panda the generalised force is J^T f with J from a central finite difference of the
    frame's position (step 1e-6 rad: error ~1e-11 m/rad, tolerance 1e-6 relative)."""
    from systems.robot import RobotConfig, load_robot

    robot = load_robot(RobotConfig(preset="panda"))
    plant = robot.true_plant
    p_rest = robot.end_effector_pose(robot.q0).translation() - np.array([0.0, 0.0, 0.004])
    medium = ContactMedium(plant, "panda_hand_tcp", p_rest, ConstantProfile(Ce=10.0, Ke=500.0), 0.01)
    context = medium.CreateDefaultContext()
    medium.GetInputPort("state").FixValue(context, np.concatenate([robot.q0, np.zeros(7)]))
    f = medium.GetOutputPort("force").Eval(context)
    assert f[2] == pytest.approx(-500.0 * 0.004, rel=1e-6)
    J = np.zeros((3, 7))
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = 1e-6
        J[:, j] = (robot.end_effector_pose(robot.q0 + dq).translation()
                   - robot.end_effector_pose(robot.q0 - dq).translation()) / 2e-6
    np.testing.assert_allclose(medium.GetOutputPort("generalized_force").Eval(context), J.T @ f, rtol=1e-6,
                               atol=1e-9)


def test_bad_axis_frame_and_medium_raise_naming_the_field():
    plant = point_mass_plant()
    with pytest.raises(ValueError, match="contact.axes"):
        ContactMedium(plant, "body_2", REST, None, 0.01, ("x", "w"))
    with pytest.raises(ValueError, match="contact.frame"):
        ContactMedium(plant, "no_such_frame", REST, None, 0.01)
    with pytest.raises(ValueError, match="environment.Ke"):
        ContactMedium(plant, "body_2", REST, ConstantProfile(Ce=1.0, Ke=-5.0), 0.01)

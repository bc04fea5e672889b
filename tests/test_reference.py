"""JointReference (IK of p_rest + x, backward-difference velocity, unwrap) and InteractionTorque (J^T fe)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from systems.arm import UnreachableError
from systems.reference import InteractionTorque, JointReference

T = 0.01
LENGTHS = (0.2, 0.2)
Q0 = np.array([math.pi / 3, 2 * math.pi / 3])


def fk(q, lengths=LENGTHS):
    """Independent planar forward kinematics (relative angles): sum of l_i [cos, sin](q_1 + .. + q_i)."""
    angles = np.cumsum(q)
    return np.array([np.sum(np.asarray(lengths) * np.cos(angles)), np.sum(np.asarray(lengths) * np.sin(angles))])


class Driver:
    """Steps a JointReference by hand: fix x(k), x(k+1), read the outputs, apply the update."""

    def __init__(self, block: JointReference):
        self.block = block
        self.context = block.CreateDefaultContext()

    def step(self, k, x, x_next):
        self.context.SetTime(k * T)
        self.block.GetInputPort("position").FixValue(self.context, x)
        self.block.GetInputPort("next_position").FixValue(self.context, x_next)
        reference = self.block.GetOutputPort("reference").Eval(self.context).copy()
        next_reference = self.block.GetOutputPort("next_reference").Eval(self.context).copy()
        self.context.SetDiscreteState(self.block.EvalUniquePeriodicDiscreteUpdate(self.context))
        return reference, next_reference


def run(block, positions):
    driver = Driver(block)
    out = [driver.step(k, positions[k], positions[k + 1]) for k in range(len(positions) - 1)]
    return np.array([r for r, _ in out]), np.array([nr for _, nr in out])


def test_ik_forward_kinematics_and_difference_velocity():
    p_rest = fk(Q0)
    block = JointReference(p_rest, LENGTHS, Q0, T)
    assert block.GetOutputPort("reference").size() == 4 and block.GetOutputPort("next_reference").size() == 4
    rng = np.random.default_rng(11)
    steps = 60
    t = np.arange(steps + 1) * T
    positions = np.stack([0.05 * np.sin(3 * t) + 0.01 * rng.normal(size=t.size),
                          0.04 * (1 - np.cos(2 * t)) + 0.01 * rng.normal(size=t.size)], axis=1)
    positions[0] = 0.0
    reference, next_reference = run(block, positions)
    for k in range(steps):
        np.testing.assert_allclose(fk(reference[k, :2]), p_rest + positions[k], atol=1e-12)
        np.testing.assert_allclose(fk(next_reference[k, :2]), p_rest + positions[k + 1], atol=1e-12)
        assert reference[k, 1] > 0                       # elbow branch of q0 (q2 > 0)
    np.testing.assert_array_equal(reference[0, 2:], [0.0, 0.0])        # qdot_r(0) = 0
    np.testing.assert_allclose(reference[0, :2], Q0, atol=1e-12)        # x(0) = 0 at p_rest = FK(q0)
    for k in range(1, steps):
        np.testing.assert_allclose(reference[k, 2:], (reference[k, :2] - reference[k - 1, :2]) / T, rtol=1e-12,
                                   atol=1e-9)
        np.testing.assert_allclose(next_reference[k - 1], reference[k], rtol=1e-13, atol=1e-12)  # consistency
    for k in range(steps):
        np.testing.assert_allclose(next_reference[k, 2:], (next_reference[k, :2] - reference[k, :2]) / T,
                                   rtol=1e-12, atol=1e-9)


def test_reference_kept_from_the_last_update_only_for_its_own_position():
    """The update keeps next_reference's IK of x(k+1) for reference(k+1) (one IK per tick). It may be used
    only when the position input at k+1 is that x(k+1): driven with positions that jump between the two
    inputs (x(k+1) fixed at k differs from x(k+1) fixed at k+1), every reference(k) must still be the
    IK of the position it was given (FK back to p_rest + x(k) to 1e-12 m: IK/FK round-off), and with
    consistent inputs reference(k) equals next_reference(k-1) bit for bit (the same IK call)."""
    p_rest = fk(Q0)
    block = JointReference(p_rest, LENGTHS, Q0, T)
    driver = Driver(block)
    t = np.arange(41) * T
    positions = np.stack([0.05 * np.sin(3 * t), 0.04 * (1 - np.cos(2 * t))], axis=1)
    announced = positions + 0.02                 # what next_position said x(k+1) would be: not what came
    for k in range(40):
        reference, _ = driver.step(k, positions[k], announced[k + 1])
        np.testing.assert_allclose(fk(reference[:2]), p_rest + positions[k], atol=1e-12, err_msg=f"k={k}")
    driver = Driver(block)
    previous = None
    for k in range(40):
        reference, next_reference = driver.step(k, positions[k], positions[k + 1])
        if previous is not None:
            np.testing.assert_array_equal(reference, previous)
        previous = next_reference


def test_other_elbow_branch():
    q0 = np.array([1.9, -1.1])
    block = JointReference(fk(q0), LENGTHS, q0, T)
    assert block.elbow_sign == -1.0
    reference, _ = run(block, [np.zeros(2), np.array([0.01, -0.02]), np.array([0.02, -0.01])])
    np.testing.assert_allclose(reference[0, :2], q0, atol=1e-12)
    assert np.all(reference[:, 1] < 0)
    np.testing.assert_allclose(fk(reference[1, :2]), fk(q0) + [0.01, -0.02], atol=1e-12)


def test_unwrap_across_q1_equals_pi():
    """Target circling the base so that q1 passes pi: q_r stays continuous (no 2 pi jump)."""
    q0 = np.array([2.9, 1.0])
    p_rest = fk(q0)
    angles = np.linspace(0.0, 0.6, 61)                   # q1 goes 2.9 -> 3.5 across pi
    rotations = [np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]) for a in angles]
    positions = [R @ p_rest - p_rest for R in rotations]
    reference, next_reference = run(JointReference(p_rest, LENGTHS, q0, T), positions)
    q1 = reference[:, 0]
    np.testing.assert_allclose(q1, q0[0] + angles[:-1], atol=1e-12)   # rigid rotation: q1 shifts, q2 fixed
    np.testing.assert_allclose(reference[:, 1], q0[1], atol=1e-12)
    assert q1.max() > math.pi + 0.3
    np.testing.assert_allclose(reference[1:, 2], 0.01 / T, rtol=1e-9)      # qdot_1 = dangle / T
    np.testing.assert_allclose(next_reference[-1, 0], q0[0] + angles[-1], atol=1e-12)


def test_unwrap_from_wrapped_q0():
    """q0 given 2 pi away from the principal value: q_r starts at q0 itself (not wrapped)."""
    q0 = np.array([math.pi / 3 - 2 * math.pi, 2 * math.pi / 3 + 2 * math.pi])
    reference, _ = run(JointReference(fk(q0), LENGTHS, q0, T), [np.zeros(2), np.zeros(2)])
    np.testing.assert_allclose(reference[0, :2], q0, atol=1e-12)


def test_unreachable_raises_naming_target_and_time():
    p_rest = fk(Q0)
    block = JointReference(p_rest, LENGTHS, Q0, T)
    driver = Driver(block)
    driver.step(0, np.zeros(2), np.zeros(2))
    far = np.array([0.5, 0.3])                          # |p_rest + far| ~ 0.64 m > 0.4 m reach
    with pytest.raises(UnreachableError, match=r"target p_rest \+ x = \(0\.4, 0\.4732\d*\) m.*t = 0\.01 s"):
        driver.step(1, far, np.zeros(2))
    driver = Driver(block)
    with pytest.raises(UnreachableError, match=r"target .*t = 0\.03 s"):   # next_position -> time (k+1) T
        driver.step(2, np.zeros(2), np.array([-0.5, 0.0]))


def test_unreachable_raises_through_simulator():
    builder = DiagramBuilder()
    p_rest = fk(Q0)
    block = builder.AddSystem(JointReference(p_rest, LENGTHS, Q0, T))
    source = builder.AddSystem(ConstantVectorSource(np.array([1.0, 0.0])))
    builder.Connect(source.get_output_port(), block.GetInputPort("position"))
    builder.Connect(source.get_output_port(), block.GetInputPort("next_position"))
    simulator = Simulator(builder.Build())
    with pytest.raises(UnreachableError, match="target"):
        simulator.AdvanceTo(0.05)


def test_reference_prerequisites_are_narrow():
    """The outputs depend on the inputs (feedthrough) and the block's state, not on time."""
    block = JointReference(fk(Q0), LENGTHS, Q0, T)
    assert block.HasDirectFeedthrough(0, 0) and block.HasDirectFeedthrough(0, 1)
    assert block.HasDirectFeedthrough(1, 1) and not block.HasDirectFeedthrough(1, 0)
    driver = Driver(block)
    driver.step(0, np.array([0.01, 0.0]), np.array([0.02, 0.0]))
    ports = [block.GetOutputPort(name) for name in ("reference", "next_reference")]
    before = [p.Eval(driver.context).copy() for p in ports]
    driver.context.SetTime(0.123)
    np.testing.assert_array_equal([p.Eval(driver.context) for p in ports], before)


@pytest.mark.parametrize("kwargs, name", [
    (dict(p_rest=[0.1, 0.2, 0.3]), "p_rest"),
    (dict(lengths=[0.2, 0.2, 0.2]), "lengths"),
    (dict(lengths=[0.2, -0.2]), "lengths"),
    (dict(q0=[0.1]), "q0"),
    (dict(q0=[0.1, 0.0]), "q0"),                       # singular elbow: branch undefined
    (dict(T=0.0), "T"),
    (dict(elbow_sign=0.0), "elbow_sign"),
    (dict(p_rest=[np.nan, 0.0]), "p_rest"),
])
def test_bad_reference_arguments(kwargs, name):
    arguments = dict(p_rest=fk(Q0), lengths=LENGTHS, q0=Q0, T=T)
    arguments.update(kwargs)
    with pytest.raises(ValueError, match=name):
        JointReference(**arguments)


# ---------------------------------------------------------------------------------------------
# InteractionTorque
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("lengths", [(0.2, 0.2), (0.3, 0.25, 0.15)])
def test_interaction_torque_is_virtual_work(lengths):
    """tau_i = fe . d p_tip / d q_i from a central finite difference of the independent FK above."""
    rng = np.random.default_rng(5)
    n = len(lengths)
    block = InteractionTorque(lengths)
    assert block.GetOutputPort("generalized_force").size() == n
    context = block.CreateDefaultContext()
    h = 1e-6
    for _ in range(10):
        q = rng.uniform(-math.pi, math.pi, size=n)
        fe = rng.normal(scale=20.0, size=2)
        block.GetInputPort("state").FixValue(context, np.concatenate([q, rng.normal(size=n)]))
        block.GetInputPort("interaction_force").FixValue(context, fe)
        tau = block.GetOutputPort("generalized_force").Eval(context)
        expected = [fe @ (fk(q + h * e, lengths) - fk(q - h * e, lengths)) / (2 * h) for e in np.eye(n)]
        np.testing.assert_allclose(tau, expected, atol=1e-8)


def test_interaction_torque_bad_lengths():
    with pytest.raises(ValueError, match="lengths"):
        InteractionTorque([0.2, 0.0])


def test_tip_spatial_force_applies_closed_form_jacobian_transpose():
    # M vdot - tau_g at v = 0 with only the tip force applied is the generalised force J(q)^T fe
    from systems.arm import ArmParameters, build_arm_plant, tip_jacobian
    from systems.reference import TipSpatialForce

    params = ArmParameters()
    fe = np.array([0.3, -0.7])
    builder = DiagramBuilder()
    plant = builder.AddSystem(build_arm_plant(params))
    source = builder.AddSystem(ConstantVectorSource(fe))
    tip = builder.AddSystem(TipSpatialForce(plant))
    builder.Connect(source.get_output_port(), tip.get_input_port())
    builder.Connect(tip.get_output_port(), plant.get_applied_spatial_force_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, 2)
        plant.SetPositions(plant_context, q)
        plant.SetVelocities(plant_context, np.zeros(2))
        vdot = plant.EvalTimeDerivatives(plant_context).get_vector().CopyToVector()[2:]
        generalized = plant.CalcMassMatrix(plant_context) @ vdot - plant.CalcGravityGeneralizedForces(plant_context)
        np.testing.assert_allclose(generalized, tip_jacobian(q, params.lengths).T @ fe, atol=1e-12)


def test_tip_spatial_force_is_computed_once_per_held_sample():
    # fed from a zero-order hold, the block's output is cached through the integrator's stages
    from pydrake.systems.primitives import Sine, ZeroOrderHold

    from systems.arm import ArmParameters, build_arm_plant
    from systems.reference import TipSpatialForce

    calls = []

    class Counting(TipSpatialForce):
        def _calc(self, context, output):
            calls.append(context.get_time())
            super()._calc(context, output)

    T = 0.01
    builder = DiagramBuilder()
    plant = builder.AddSystem(build_arm_plant(ArmParameters()))
    sine = builder.AddSystem(Sine(np.full(2, 0.5), np.full(2, 3.0), np.zeros(2)))
    hold = builder.AddSystem(ZeroOrderHold(T, 2))
    tip = builder.AddSystem(Counting(plant))
    builder.Connect(sine.get_output_port(0), hold.get_input_port())
    builder.Connect(hold.get_output_port(), tip.get_input_port())
    builder.Connect(tip.get_output_port(), plant.get_applied_spatial_force_input_port())
    simulator = Simulator(builder.Build())
    simulator.get_mutable_integrator().set_maximum_step_size(T)
    simulator.AdvanceTo(1.0)
    stages = simulator.get_integrator().get_num_derivative_evaluations()
    assert stages > 300, stages                    # the plant's dynamics ran at several stages per sample
    assert len(calls) <= 101 + 2                   # the force was formed once per sample


def test_one_tip_force_block_serves_every_loop_of_the_full_diagram():
    # the three plants are copies of one arm: one TipSpatialForce feeds them all (the block maps fe to
    # J(q)^T fe on each plant: test_tip_spatial_force_applies_closed_form_jacobian_transpose)
    from diagrams.config import ScenarioConfig
    from diagrams.wiring.full import build_full_diagram, design_controller, nominal_model
    from systems.reference import TipSpatialForce

    config = ScenarioConfig(duration=0.2)
    model = nominal_model(config)
    diagram, handles = build_full_diagram(config, design_controller(config, model, 1.0, 0.58), model)
    blocks = [system for system in diagram.GetSystems() if isinstance(system, TipSpatialForce)]
    assert len(blocks) == 1
    assert blocks[0].matches(handles.loops["pd"].plant) and blocks[0].matches(handles.loops["dob"].plant)
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.15)
    root = simulator.get_context()
    held = diagram.GetSubsystemByName("held_interaction_force")
    fe = held.get_output_port().Eval(held.GetMyContextFromRoot(root))
    assert np.any(fe != 0.0)
    for loop in handles.loops.values():
        forces = loop.plant.get_applied_spatial_force_input_port().Eval(loop.plant.GetMyContextFromRoot(root))
        assert len(forces) == 1 and forces[0].body_index == blocks[0].body_index
        np.testing.assert_array_equal(forces[0].F_Bq_W.translational(), [fe[0], fe[1], 0.0])
        np.testing.assert_array_equal(forces[0].p_BoBq_B, blocks[0].p_BoTip_B)

"""Tests of systems/arm.py against the independent textbook formulas in tests/reference_dynamics.py."""
from __future__ import annotations

import math

import numpy as np
import pytest

import reference_dynamics as ref
from systems.arm import (
    ArmParameters,
    PlantKinematics,
    UnreachableError,
    add_arm,
    add_arm_to_builder,
    build_arm_plant,
    forward_kinematics,
    inverse_kinematics_2link,
    tip_frame,
    tip_jacobian,
)

TOL = 1e-10
N_STATES = 20

DEFAULT = ArmParameters()
# Unequal links, off-centre COMs, gravity with an x component (tests the generic gravity vector).
UNEQUAL = ArmParameters(
    masses=(1.3, 0.7),
    lengths=(0.25, 0.15),
    com_distances=(0.11, 0.04),
    inertias=(0.004, 0.0015),
    gravity=(1.5, -9.81, 0.3),
    q0=(0.4, 1.1),
)
HEAVIER_LINK2 = DEFAULT.scaled(1, mass_scale=1.2, inertia_scale=1.2)
PARAMETER_SETS = {"default": DEFAULT, "unequal": UNEQUAL, "heavier_link2": HEAVIER_LINK2}


def random_states(seed: int, n: int = 2, count: int = N_STATES):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-2 * math.pi, 2 * math.pi, size=(count, n))
    v = rng.uniform(-5.0, 5.0, size=(count, n))
    return q, v


@pytest.fixture(scope="module", params=list(PARAMETER_SETS))
def plant_and_params(request):
    params = PARAMETER_SETS[request.param]
    return build_arm_plant(params), params


# ---------------------------------------------------------------- dynamics vs Spong's closed form


def test_dynamics_match_spong_closed_form(plant_and_params):
    plant, params = plant_and_params
    context = plant.CreateDefaultContext()
    q_all, v_all = random_states(seed=1)
    for q, v in zip(q_all, v_all):
        plant.SetPositions(context, q)
        plant.SetVelocities(context, v)
        np.testing.assert_allclose(plant.CalcMassMatrix(context), ref.mass_matrix_2link(q, params), rtol=0, atol=TOL)
        np.testing.assert_allclose(
            plant.CalcBiasTerm(context), ref.coriolis_times_velocity_2link(q, v, params), rtol=0, atol=TOL
        )
        # Drake returns the generalised force of gravity tau_g = -G(q) (Spong's G = dV/dq).
        np.testing.assert_allclose(
            plant.CalcGravityGeneralizedForces(context), -ref.gravity_vector_2link(q, params), rtol=0, atol=TOL
        )


def test_heavier_link2_variant_changes_dynamics():
    assert HEAVIER_LINK2.masses == (1.0, 1.2)
    assert HEAVIER_LINK2.inertias == pytest.approx((0.003, 0.0036))
    q = np.array([0.3, 0.9])
    assert not np.allclose(ref.mass_matrix_2link(q, HEAVIER_LINK2), ref.mass_matrix_2link(q, DEFAULT))


def test_horizontal_preset_has_no_gravity_torque():
    params = UNEQUAL.horizontal()
    assert params.gravity == (0.0, 0.0, -9.81)
    plant = build_arm_plant(params)
    context = plant.CreateDefaultContext()
    q_all, _ = random_states(seed=2)
    for q in q_all:
        plant.SetPositions(context, q)
        np.testing.assert_allclose(plant.CalcGravityGeneralizedForces(context), np.zeros(2), atol=TOL)
        np.testing.assert_allclose(ref.gravity_vector_2link(q, params), np.zeros(2), atol=TOL)


def test_default_gravity_is_in_plane_and_nonzero():
    plant = build_arm_plant(DEFAULT)
    np.testing.assert_array_equal(plant.gravity_field().gravity_vector(), [0.0, -9.81, 0.0])
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, DEFAULT.q0)
    # Spong, g0 = 9.81: G = [(m1 lc1 + m2 l1) g0 c1 + m2 lc2 g0 c12, m2 lc2 g0 c12] at q0
    g0 = 9.81
    c1, c12 = math.cos(math.pi / 3), math.cos(math.pi)
    expected_G = [(0.1 + 0.2) * g0 * c1 + 0.1 * g0 * c12, 0.1 * g0 * c12]
    np.testing.assert_allclose(plant.CalcGravityGeneralizedForces(context), -np.array(expected_G), atol=TOL)


def test_linearization_without_gravity_matches_reference():
    from pydrake.systems.framework import OutputPortSelection
    from pydrake.systems.primitives import Linearize

    params = ArmParameters(masses=UNEQUAL.masses, lengths=UNEQUAL.lengths, com_distances=UNEQUAL.com_distances,
                           inertias=UNEQUAL.inertias, gravity=(0.0, 0.0, 0.0), q0=UNEQUAL.q0)
    plant = build_arm_plant(params)
    context = plant.CreateDefaultContext()
    q = np.array(params.q0)
    plant.SetPositions(context, q)
    plant.SetVelocities(context, np.zeros(2))
    plant.get_actuation_input_port().FixValue(context, np.zeros(2))
    linear = Linearize(
        plant, context,
        input_port_index=plant.get_actuation_input_port().get_index(),
        output_port_index=OutputPortSelection.kNoOutput,
    )
    A_ref, B_ref = ref.continuous_linearization_2link(q, params)
    np.testing.assert_allclose(linear.A(), A_ref, atol=1e-9)
    np.testing.assert_allclose(linear.B(), B_ref, atol=1e-9)


def test_model_structure():
    plant = build_arm_plant(UNEQUAL)
    assert plant.num_positions() == plant.num_velocities() == plant.num_actuators() == 2
    np.testing.assert_array_equal(plant.MakeActuationMatrix(), np.eye(2))
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, [0.0, 0.0])
    X_tip = tip_frame(plant).CalcPoseInWorld(context)
    np.testing.assert_allclose(X_tip.translation(), [0.4, 0.0, 0.0], atol=TOL)
    for i in range(2):
        assert math.isinf(plant.get_joint_actuator(plant.GetJointActuatorByName(f"actuator{i + 1}").index())
                          .effort_limit())


def test_three_link_dynamics_match_textbook():
    params = ArmParameters(masses=(1.0, 0.8, 0.5), lengths=(0.2, 0.15, 0.1), com_distances=(0.1, 0.07, 0.05),
                           inertias=(0.003, 0.002, 0.001), q0=(0.1, 0.2, 0.3))
    plant = build_arm_plant(params)
    context = plant.CreateDefaultContext()
    q_all, _ = random_states(seed=3, n=3, count=5)
    for q in q_all:
        plant.SetPositions(context, q)
        np.testing.assert_allclose(plant.CalcMassMatrix(context), ref.mass_matrix_nlink(q, params), atol=TOL)
        np.testing.assert_allclose(
            plant.CalcGravityGeneralizedForces(context), -ref.gravity_vector_nlink(q, params), atol=TOL
        )


def test_nlink_reference_agrees_with_two_link_closed_form():
    q_all, _ = random_states(seed=4)
    for q in q_all:
        np.testing.assert_allclose(ref.mass_matrix_nlink(q, UNEQUAL), ref.mass_matrix_2link(q, UNEQUAL), atol=1e-14)
        np.testing.assert_allclose(ref.gravity_vector_nlink(q, UNEQUAL), ref.gravity_vector_2link(q, UNEQUAL),
                                   atol=1e-13)


def test_add_arm_to_builder_builds_a_diagram_with_geometry():
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    plant, scene_graph = add_arm_to_builder(builder, DEFAULT, time_step=0.01)
    assert plant.is_finalized() and plant.time_step() == 0.01
    diagram = builder.Build()
    inspector = scene_graph.model_inspector()
    assert inspector.num_geometries() >= 5  # 2 links + 2 joints + tip
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    plant.SetPositions(plant_context, DEFAULT.q0)
    p = tip_frame(plant).CalcPoseInWorld(plant_context).translation()
    np.testing.assert_allclose(p[:2], forward_kinematics(DEFAULT.q0, DEFAULT.lengths), atol=TOL)


def test_two_arms_in_one_plant():
    from pydrake.multibody.plant import MultibodyPlant

    plant = MultibodyPlant(0.0)
    first = add_arm(plant, DEFAULT, name="true_arm")
    second = add_arm(plant, HEAVIER_LINK2, name="other_arm")
    plant.Finalize()
    assert plant.num_positions() == 4
    assert tip_frame(plant, first).model_instance() == first
    assert tip_frame(plant, second).model_instance() == second
    kinematics = PlantKinematics(plant, second)
    q = np.array([0.4, -1.2])
    np.testing.assert_allclose(kinematics.position(q), forward_kinematics(q, HEAVIER_LINK2.lengths), atol=TOL)
    np.testing.assert_allclose(kinematics.jacobian(q), tip_jacobian(q, HEAVIER_LINK2.lengths), atol=TOL)


# ---------------------------------------------------------------- kinematics


@pytest.mark.parametrize("name", list(PARAMETER_SETS))
def test_closed_form_kinematics_match_plant_and_spong(name):
    params = PARAMETER_SETS[name]
    kinematics = PlantKinematics(build_arm_plant(params))
    q_all, _ = random_states(seed=5)
    for q in q_all:
        p = forward_kinematics(q, params.lengths)
        J = tip_jacobian(q, params.lengths)
        assert p.shape == (2,) and J.shape == (2, 2)
        np.testing.assert_allclose(p, kinematics.position(q), atol=TOL)
        np.testing.assert_allclose(J, kinematics.jacobian(q), atol=TOL)
        np.testing.assert_allclose(p, ref.tip_position_2link(q, params.lengths), atol=TOL)
        np.testing.assert_allclose(J, ref.tip_jacobian_2link(q, params.lengths), atol=TOL)


def test_three_link_kinematics_match_plant():
    params = ArmParameters(masses=(1.0, 1.0, 1.0), lengths=(0.3, 0.2, 0.1), com_distances=(0.15, 0.1, 0.05),
                           inertias=(0.003, 0.003, 0.003), q0=(0.0, 0.0, 0.0))
    kinematics = PlantKinematics(build_arm_plant(params))
    q_all, _ = random_states(seed=6, n=3)
    for q in q_all:
        np.testing.assert_allclose(forward_kinematics(q, params.lengths), kinematics.position(q), atol=TOL)
        J = tip_jacobian(q, params.lengths)
        assert J.shape == (2, 3)
        np.testing.assert_allclose(J, kinematics.jacobian(q), atol=TOL)
    np.testing.assert_allclose(forward_kinematics([0.0, 0.0, 0.0], params.lengths), [0.6, 0.0], atol=TOL)
    np.testing.assert_allclose(forward_kinematics([math.pi / 2, 0.0, -math.pi / 2], params.lengths),
                               [0.1, 0.5], atol=TOL)


def test_jacobian_is_derivative_of_forward_kinematics():
    rng = np.random.default_rng(7)
    lengths = (0.3, 0.2, 0.1, 0.25)
    q = rng.uniform(-math.pi, math.pi, 4)
    h = 1e-6
    numeric = np.column_stack([
        (forward_kinematics(q + h * e, lengths) - forward_kinematics(q - h * e, lengths)) / (2 * h)
        for e in np.eye(4)
    ])
    np.testing.assert_allclose(tip_jacobian(q, lengths), numeric, atol=1e-9)


def test_erratum_E1_initial_tip_position_is_not_0p4_0():
    """Paper: q(0) = [pi/3, 2pi/3] and x(0) = [0.4, 0]. FK of q(0) is [-0.1, 0.1732]."""
    p0 = forward_kinematics(DEFAULT.q0, DEFAULT.lengths)
    np.testing.assert_allclose(p0, [-0.1, 0.1 * math.sqrt(3)], atol=1e-12)
    assert np.linalg.norm(p0 - np.array([0.4, 0.0])) > 0.4
    # [0.4, 0] is the stretched (singular) arm, q = (0, 0).
    np.testing.assert_allclose(forward_kinematics((0.0, 0.0), DEFAULT.lengths), [0.4, 0.0], atol=1e-15)


def test_kinematics_reject_wrong_length():
    with pytest.raises(ValueError, match="q must have one angle per link"):
        forward_kinematics([0.1, 0.2, 0.3], DEFAULT.lengths)
    with pytest.raises(ValueError, match="q must have one angle per link"):
        tip_jacobian([0.1], DEFAULT.lengths)
    with pytest.raises(ValueError, match=r"q must have shape \(2,\)"):
        PlantKinematics(build_arm_plant(DEFAULT)).position([0.1, 0.2, 0.3])


# ---------------------------------------------------------------- inverse kinematics


@pytest.mark.parametrize("params", [DEFAULT, UNEQUAL], ids=["default", "unequal"])
@pytest.mark.parametrize("elbow_sign", [1.0, -1.0])
def test_ik_round_trips_forward_kinematics(params, elbow_sign):
    rng = np.random.default_rng(8)
    for _ in range(N_STATES):
        q1 = rng.uniform(-math.pi, math.pi)
        q2 = elbow_sign * rng.uniform(0.05, math.pi - 0.05)
        p = forward_kinematics((q1, q2), params.lengths)
        q = inverse_kinematics_2link(p, params.lengths, elbow_sign, q1_near=q1)
        np.testing.assert_allclose(q, [q1, q2], atol=1e-9)
        assert math.copysign(1.0, q[1]) == elbow_sign
    # targets sampled in the annulus (not from FK)
    l1, l2 = params.lengths
    for _ in range(N_STATES):
        r = rng.uniform(abs(l1 - l2) + 1e-3, l1 + l2 - 1e-3)
        angle = rng.uniform(-math.pi, math.pi)
        p = np.array([r * math.cos(angle), r * math.sin(angle)])
        q = inverse_kinematics_2link(p, params.lengths, elbow_sign)
        assert -math.pi < q[0] <= math.pi
        np.testing.assert_allclose(forward_kinematics(q, params.lengths), p, atol=1e-12)


def test_ik_of_initial_tip_position_returns_q0():
    p0 = forward_kinematics(DEFAULT.q0, DEFAULT.lengths)
    np.testing.assert_allclose(inverse_kinematics_2link(p0, DEFAULT.lengths, +1.0), DEFAULT.q0, atol=1e-12)


def test_ik_on_the_boundary_with_round_off():
    for q in ([0.3, 0.0], [1.7, 0.0], [-2.9, 0.0]):
        p = forward_kinematics(q, DEFAULT.lengths)  # |p| may exceed 0.4 by round-off
        solution = inverse_kinematics_2link(p, DEFAULT.lengths, +1.0, q1_near=q[0])
        np.testing.assert_allclose(solution, q, atol=1e-6)
    # inner boundary of an unequal arm: folded elbow, q2 = +-pi
    lengths = (0.3, 0.1)
    p = forward_kinematics([0.5, math.pi], lengths)
    solution = inverse_kinematics_2link(p, lengths, +1.0)
    np.testing.assert_allclose(forward_kinematics(solution, lengths), p, atol=1e-12)


def test_ik_agrees_with_drake_inverse_kinematics():
    from pydrake.multibody.inverse_kinematics import InverseKinematics
    from pydrake.solvers import SnoptSolver, SolverOptions, Solve

    params = UNEQUAL
    plant = build_arm_plant(params)
    rng = np.random.default_rng(9)
    l1, l2 = params.lengths
    # SNOPT's default feasibility tolerance (1e-6) leaves ~1e-5 rad in the angles; tighten it.
    options = SolverOptions()
    options.SetOption(SnoptSolver.id(), "Major feasibility tolerance", 1e-12)
    options.SetOption(SnoptSolver.id(), "Major optimality tolerance", 1e-10)
    for _ in range(5):
        r = rng.uniform(abs(l1 - l2) + 0.02, l1 + l2 - 0.02)
        angle = rng.uniform(-math.pi, math.pi)
        p = np.array([r * math.cos(angle), r * math.sin(angle), 0.0])
        expected = inverse_kinematics_2link(p[:2], params.lengths, +1.0)

        ik = InverseKinematics(plant)
        ik.AddPositionConstraint(tip_frame(plant), np.zeros(3), plant.world_frame(), p, p)
        guess = expected + rng.uniform(-0.2, 0.2, 2)  # near the expected branch
        result = Solve(ik.prog(), guess, options)
        assert result.is_success(), result.get_solution_result()
        q_drake = result.GetSolution(ik.q())
        difference = np.angle(np.exp(1j * (q_drake - expected)))  # modulo 2 pi
        np.testing.assert_allclose(difference, 0.0, atol=1e-6)


def test_ik_unwraps_q1_across_pi():
    lengths = DEFAULT.lengths
    angles = np.linspace(0.0, 4 * math.pi, 400)  # tip circles the base twice at r = 0.3
    q1_near = None
    q1_path = []
    for angle in angles:
        q = inverse_kinematics_2link([0.3 * math.cos(angle), 0.3 * math.sin(angle)], lengths, +1.0, q1_near)
        q1_near = q[0]
        q1_path.append(q[0])
    q1_path = np.array(q1_path)
    assert np.max(np.abs(np.diff(q1_path))) < 0.1  # continuous
    assert q1_path[-1] - q1_path[0] == pytest.approx(4 * math.pi, abs=1e-9)
    assert q1_path.max() > 3 * math.pi  # crossed q1 = pi (and 3 pi)
    # without q1_near the result wraps into (-pi, pi] and jumps
    wrapped = [inverse_kinematics_2link([0.3 * math.cos(a), 0.3 * math.sin(a)], lengths, +1.0)[0] for a in angles]
    assert np.max(np.abs(np.diff(wrapped))) > math.pi


def test_ik_unreachable_target_raises_named_error():
    with pytest.raises(UnreachableError, match=r"p = \(0\.5, 0\.1\).*0\.509902.*\[0, 0\.4\]"):
        inverse_kinematics_2link([0.5, 0.1], DEFAULT.lengths, +1.0)
    with pytest.raises(ValueError, match=r"\bp\b.*unreachable.*\[0\.2, 0\.4\]"):  # inside the inner circle
        inverse_kinematics_2link([0.1, 0.0], (0.3, 0.1), +1.0)
    assert issubclass(UnreachableError, ValueError)


def test_ik_rejects_bad_arguments():
    with pytest.raises(ValueError, match="elbow_sign"):
        inverse_kinematics_2link([0.2, 0.1], DEFAULT.lengths, 0.0)
    with pytest.raises(ValueError, match="lengths"):
        inverse_kinematics_2link([0.2, 0.1], (0.2, 0.2, 0.1), 1.0)
    with pytest.raises(ValueError, match="p must be finite"):
        inverse_kinematics_2link([math.nan, 0.1], DEFAULT.lengths, 1.0)


# ---------------------------------------------------------------- parameters


def test_defaults_are_table_2():
    assert DEFAULT.n_joints == 2
    assert DEFAULT.masses == (1.0, 1.0) and DEFAULT.lengths == (0.2, 0.2)
    assert DEFAULT.com_distances == (0.1, 0.1) and DEFAULT.inertias == (0.003, 0.003)
    assert DEFAULT.gravity == (0.0, -9.81, 0.0)
    assert DEFAULT.q0 == pytest.approx((math.pi / 3, 2 * math.pi / 3))
    hash(DEFAULT)  # frozen, hashable


def test_parameters_are_coerced_to_float_tuples():
    params = ArmParameters(masses=[1, 2], lengths=np.array([0.2, 0.3]), com_distances=(0.1, 0.1),
                           inertias=(0.003, 0.003), gravity=[0, 0, -9.81], q0=[0, 0])
    assert params.masses == (1.0, 2.0) and isinstance(params.lengths, tuple)
    assert all(isinstance(v, float) for v in params.lengths)


def test_bad_parameters_raise_named_errors():
    with pytest.raises(ValueError, match=r"lengths must have one entry per link \(3.*got 2"):
        ArmParameters(masses=(1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match=r"q0 must have one entry per link"):
        ArmParameters(masses=(1.0,), lengths=(0.2,), com_distances=(0.1,), inertias=(0.003,))
    with pytest.raises(ValueError, match=r"masses\[1\] must be finite and > 0, got -1"):
        ArmParameters(masses=(1.0, -1.0))
    with pytest.raises(ValueError, match=r"gravity must be finite"):
        ArmParameters(gravity=(0.0, math.inf, 0.0))
    with pytest.raises(ValueError, match=r"gravity must be finite"):
        ArmParameters(gravity=(0.0, math.nan, 0.0))
    with pytest.raises(ValueError, match=r"gravity must have 3 entries"):
        ArmParameters(gravity=(0.0, -9.81))
    with pytest.raises(ValueError, match=r"lengths\[0\] must be finite and > 0, got 0"):
        ArmParameters(lengths=(0.0, 0.2))
    with pytest.raises(ValueError, match=r"inertias\[0\]"):
        ArmParameters(inertias=(-0.003, 0.003))
    with pytest.raises(ValueError, match=r"com_distances\[1\] must be in \[0, lengths\[1\]\]"):
        ArmParameters(com_distances=(0.1, 0.25))
    with pytest.raises(ValueError, match=r"q0 must be finite"):
        ArmParameters(q0=(0.0, math.nan))
    with pytest.raises(TypeError, match="masses must be numeric"):
        ArmParameters(masses=("heavy", 1.0))
    with pytest.raises(ValueError, match="link must be an integer"):
        DEFAULT.scaled(2, mass_scale=1.2)
    with pytest.raises(ValueError, match="mass_scale"):
        DEFAULT.scaled(0, mass_scale=-1.0)
    with pytest.raises(ValueError, match="time_step"):
        build_arm_plant(DEFAULT, time_step=-0.01)


def test_every_block_uses_the_one_tip_jacobian(monkeypatch):
    """One home for J(q): InteractionTorque and ContactEnvironment read systems.arm.tip_jacobian_rows
    (the same function object), so a wrong Jacobian there shows in both blocks. The values are checked
    against Spong's closed form (tests/reference_dynamics.py) to round-off (1e-12, a few ulps of 0.4 m).
    Mutation check: an inlined copy in either module (the defect) leaves its output unchanged when the
    shared function is replaced, and the second half fails."""
    import systems.arm as arm
    import systems.contact_environment as contact_module
    import systems.reference as reference_module
    from systems.contact_environment import ContactEnvironment
    from systems.reference import InteractionTorque

    assert reference_module.tip_jacobian_rows is arm.tip_jacobian_rows
    assert contact_module.tip_jacobian_rows is arm.tip_jacobian_rows
    lengths = (0.25, 0.15)
    q, v, fe = np.array([0.4, -1.1]), np.array([0.3, -0.2]), np.array([0.7, -1.3])
    J_ref = ref.tip_jacobian_2link(q, lengths)
    np.testing.assert_allclose(tip_jacobian(q, lengths), J_ref, atol=1e-12)

    def outputs():
        torque = InteractionTorque(lengths)
        context = torque.CreateDefaultContext()
        torque.GetInputPort("state").FixValue(context, np.concatenate([q, v]))
        torque.GetInputPort("interaction_force").FixValue(context, fe)
        contact = ContactEnvironment(T=0.01, p_rest=(0.3, 0.1), lengths=lengths)
        contact_context = contact.CreateDefaultContext()
        contact.GetInputPort("state").FixValue(contact_context, np.concatenate([q, v]))
        return (torque.get_output_port().Eval(context),
                contact.GetOutputPort("tip_velocity").Eval(contact_context),
                contact.GetOutputPort("generalized_force").Eval(contact_context),
                contact.GetOutputPort("force").Eval(contact_context))

    torque, velocity, generalized, force = outputs()
    np.testing.assert_allclose(torque, J_ref.T @ fe, atol=1e-12)
    np.testing.assert_allclose(velocity, J_ref @ v, atol=1e-12)
    np.testing.assert_allclose(generalized, J_ref.T @ force, atol=1e-12)

    original = arm.tip_jacobian_rows

    def doubled(q_, lengths_):
        row_x, row_y = original(q_, lengths_)
        return [2.0 * value for value in row_x], [2.0 * value for value in row_y]

    for module in (arm, reference_module, contact_module):
        monkeypatch.setattr(module, "tip_jacobian_rows", doubled)
    torque2, velocity2, generalized2, force2 = outputs()
    np.testing.assert_allclose(torque2, 2.0 * J_ref.T @ fe, atol=1e-12)
    np.testing.assert_allclose(velocity2, 2.0 * J_ref @ v, atol=1e-12)
    np.testing.assert_allclose(generalized2, 2.0 * J_ref.T @ force2, atol=1e-12)

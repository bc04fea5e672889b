"""Linearisation of the plant and of the closed joint-space loop (diagrams/analysis/linearization.py).

Never calls Drake's Linearize on a configuration it aborts on (mixed continuous/discrete, several
discrete groups): those tests check that the guard raises first.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LinearSystem

from diagrams.config import ScenarioConfig
from diagrams.wiring.full import design_controller
from diagrams.analysis.linearization import (
    ANALYSIS_DBAR,
    ANALYSIS_WBAR,
    FlattenedDiscreteSystem,
    NotLinearizableError,
    gravity_gradient,
    build_closed_loop,
    check_linearizable,
    final_operating_point,
    finite_difference_jacobian,
    linearize,
    linearize_closed_loop,
    match_eigenvalues,
    nominal_gravity_gradient,
    plant_linearization,
    predicted_closed_loop,
    spectral_radius,
    vertex_closed_loop,
)
from systems.arm import ArmParameters, build_arm_plant, forward_kinematics
from systems.dob import DobController, DobControllerT, DobControllerT_
from systems.nominal_model import nominal_model_from_arm
from reference_dynamics import (continuous_linearization_2link, gravity_gradient_2link, gravity_vector_2link,
                                mass_matrix_2link, plant_linearization_2link)

WBAR, DBAR = ANALYSIS_WBAR, ANALYSIS_DBAR   # the analysis' configured bounds (any certified design)
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def config():
    return ScenarioConfig()


@pytest.fixture(scope="module")
def q_final(config):
    return final_operating_point(config)[0]


@pytest.fixture(scope="module")
def designs(config, q_final):
    """(model, horizontal model, design) at q(0) and at the final operating point."""
    out = {}
    for name, q in (("q0", np.array(config.nominal_arm.q0)), ("final", q_final)):
        model = nominal_model_from_arm(config.nominal_arm, config.T, q)
        model_h = nominal_model_from_arm(config.nominal_arm.horizontal(), config.T, q)
        out[name] = (q, model, model_h, design_controller(config, model, WBAR, DBAR))
    return out


# ----------------------------------------------------------------------------------------------
# plant
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("which", ["nominal", "true", "horizontal", "sideways_gravity"])
@pytest.mark.parametrize("point", ["q0", "final", "other"])
def test_plant_linearization_equals_analytic(config, q_final, which, point):
    params = {"nominal": config.nominal_arm, "true": config.arm, "horizontal": config.nominal_arm.horizontal(),
              "sideways_gravity": ArmParameters(gravity=(3.0, -9.0, 1.0))}[which]
    q = {"q0": np.array(params.q0), "final": q_final, "other": np.array([-0.4, 1.1])}[point]
    linear, u0 = plant_linearization(params, q)
    A, B = np.asarray(linear.A()), np.asarray(linear.B())
    A_ref, B_ref, G_ref = plant_linearization_2link(q, params)
    assert np.max(np.abs(A - A_ref)) < 1e-9
    assert np.max(np.abs(B - B_ref)) < 1e-9
    assert np.max(np.abs(gravity_gradient(params, q) - gravity_gradient_2link(q, params))) < 1e-9
    assert np.allclose(linear.C(), np.eye(4)) and np.allclose(linear.D(), 0.0)
    # the closed form against the independent textbook module (Spong): M, G, and dG/dq numerically
    M = mass_matrix_2link(q, params)
    assert np.max(np.abs(B[2:] - np.linalg.inv(M))) < 1e-9
    assert np.max(np.abs(u0 - gravity_vector_2link(q, params))) < 1e-12
    h = 1e-6
    dG = np.column_stack([(gravity_vector_2link(q + h * e, params) - gravity_vector_2link(q - h * e, params)) / (2 * h)
                          for e in np.eye(2)])
    assert np.max(np.abs(A[2:, :2] + np.linalg.inv(M) @ dG)) < 1e-6
    if which == "horizontal":   # no in-plane gravity: the gravity-free double integrator of the nominal model
        A0, B0 = continuous_linearization_2link(q, params)
        assert np.max(np.abs(A - A0)) < 1e-12 and np.max(np.abs(B - B0)) < 1e-9


def test_plant_linearization_needs_equilibrium_torque(config):
    """u0 is G(q): the point is an equilibrium (Linearize checks xdot = 0 and would raise otherwise)."""
    params = config.nominal_arm
    q = np.array(params.q0)
    _, u0 = plant_linearization(params, q)
    plant = build_arm_plant(params)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    plant.get_actuation_input_port().FixValue(context, u0)
    plant.get_applied_generalized_force_input_port().FixValue(context, np.zeros(2))
    assert np.max(np.abs(plant.EvalTimeDerivatives(context).CopyToVector())) < 1e-12
    with pytest.raises(ValueError, match="q must have shape"):
        plant_linearization(params, [0.1, 0.2, 0.3])


# ----------------------------------------------------------------------------------------------
# closed loop vs the LMI vertex
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("point", ["q0", "final"])
def test_closed_loop_eigenvalues_equal_lmi_vertex_when_models_coincide(config, designs, point):
    q, model, model_h, design = designs[point]
    loop = build_closed_loop(model_h, design, config.nominal_arm.horizontal(), q)
    assert loop.linear_region and np.allclose(loop.b_op, 0.0)
    A = linearize_closed_loop(loop)
    As = vertex_closed_loop(design)
    assert A.shape == As.shape == (6, 6)
    difference, _ = match_eigenvalues(np.linalg.eigvals(A), np.linalg.eigvals(As))
    assert difference < 1e-8
    assert abs(spectral_radius(A) - spectral_radius(As)) < 1e-8
    assert spectral_radius(As) < 1.0
    # the plant's ZOH is exactly the nominal model
    assert np.max(np.abs(loop.Ad - model.Phi)) < 1e-12 and np.max(np.abs(loop.Bd - model.Gamma)) < 1e-12


@pytest.mark.parametrize("case", ["coinciding_gravity", "model_error", "model_error_deployed"])
def test_drake_closed_loop_equals_analytic_prediction(config, designs, case):
    """With in-plane gravity and model error the Drake Jacobian equals the closed-form (dx, b) loop."""
    q, model, _, design = designs["final"]
    if case == "model_error_deployed":
        _, model, _, design = designs["q0"]
    params = config.nominal_arm if case == "coinciding_gravity" else config.arm
    loop = build_closed_loop(model, design, params, q)
    assert loop.linear_region
    A = linearize_closed_loop(loop)
    A_pred = predicted_closed_loop(loop.Ad, loop.Bd, nominal_gravity_gradient(model, q), model, design)
    assert np.max(np.abs(A - A_pred)) < 1e-9


def test_model_error_and_gravity_shift_the_eigenvalues(config, designs):
    """Sampled gravity compensation leaves a small residual even when the models coincide ("small":
    a tenth of the LMI loop's stability margin 1 - rho, a number of the design, not of one set of
    gains); the true arm (+20 % link 2) moves the fast and observer poles much more (> 10x); the
    loop stays stable."""
    q, model, _, design = designs["q0"]
    lmi = np.linalg.eigvals(vertex_closed_loop(design))
    shifts, radii = {}, {}
    for label, params in (("gravity", config.nominal_arm), ("error", config.arm)):
        loop = build_closed_loop(model, design, params, q)
        eigs = np.linalg.eigvals(linearize_closed_loop(loop))
        shifts[label] = match_eigenvalues(eigs, lmi)[0]
        radii[label] = float(np.max(np.abs(eigs)))
    margin = 1.0 - float(np.max(np.abs(lmi)))
    assert 1e-4 < shifts["gravity"] < 0.1 * margin, (shifts, margin)
    assert shifts["error"] > 10 * shifts["gravity"]
    assert radii["error"] < 1.0 and radii["gravity"] < 1.0


def test_observer_holds_the_lumped_disturbance_at_equilibrium(config, designs):
    q, model, _, design = designs["q0"]
    loop = build_closed_loop(model, design, config.arm, q)
    # u = tau - G_hat = G_true - G_hat is what the DOB's feedback supplies: -w_hat = K2 Uf w_hat
    expected = loop.u0 - model.gravity_torque(q)
    assert np.max(np.abs(loop.feedback_op - expected)) < 1e-12
    assert np.max(np.abs(loop.feedback_op)) > 0.1   # the +20 % link-2 mass is a real disturbance


# ----------------------------------------------------------------------------------------------
# finite differences of the discrete update
# ----------------------------------------------------------------------------------------------
def test_finite_difference_matches_linearize(config, designs):
    q, model, _, design = designs["final"]
    loop = build_closed_loop(model, design, config.arm, q)
    A = linearize_closed_loop(loop)
    assert np.max(np.abs(A - finite_difference_jacobian(loop.diagram, loop.context))) < 1e-6
    # the context is restored
    assert np.allclose(loop.context.get_discrete_state(1).CopyToVector(), loop.b_op)


def test_plain_python_controller_checked_by_finite_differences(config, designs):
    """The plain DobController cannot be linearised by Drake; central differences of its update agree
    with Linearize of its twin (held outputs: 18 states, one-sample delay on a sampled plant)."""
    q, model, _, design = designs["q0"]
    python_loop = build_closed_loop(model, design, config.arm, q, "python", feedthrough=False)
    twin_loop = build_closed_loop(model, design, config.arm, q, "template", feedthrough=False)
    A_fd = finite_difference_jacobian(python_loop.diagram, python_loop.context)
    A = linearize_closed_loop(twin_loop)
    assert A.shape == (18, 18)
    assert np.max(np.abs(A - A_fd)) < 1e-6
    with pytest.raises(NotLinearizableError, match="does not support AutoDiff"):
        linearize_closed_loop(python_loop)


# ----------------------------------------------------------------------------------------------
# configurations Drake cannot linearise: a clear error, never the abort
# ----------------------------------------------------------------------------------------------
def _continuous_plant_with_twin(config, designs):
    q, model, _, design = designs["q0"]
    builder = DiagramBuilder()
    plant = builder.AddSystem(build_arm_plant(config.arm))            # continuous
    dob = builder.AddSystem(DobControllerT.from_design(design, model))  # discrete
    x_op = np.concatenate([q, np.zeros(2)])
    reference = builder.AddSystem(ConstantVectorSource(x_op))
    zero = builder.AddSystem(ConstantVectorSource(np.zeros(2)))
    builder.Connect(plant.get_state_output_port(), dob.GetInputPort("state"))
    builder.Connect(reference.get_output_port(), dob.GetInputPort("reference"))
    builder.Connect(reference.get_output_port(), dob.GetInputPort("next_reference"))
    builder.Connect(zero.get_output_port(), dob.GetInputPort("interaction_torque"))
    builder.Connect(zero.get_output_port(), plant.get_applied_generalized_force_input_port())
    builder.Connect(dob.GetOutputPort("torque"), plant.get_actuation_input_port())
    diagram = builder.Build()
    return diagram, diagram.CreateDefaultContext()


def test_mixed_continuous_discrete_raises_clear_error(config, designs):
    diagram, context = _continuous_plant_with_twin(config, designs)
    with pytest.raises(NotLinearizableError, match="mixed continuous/discrete"):
        check_linearizable(diagram, context)
    with pytest.raises(NotLinearizableError, match=r"4 continuous states, 5 discrete state groups"):
        linearize(diagram, context)
    assert issubclass(NotLinearizableError, ValueError)
    with pytest.raises(NotLinearizableError):
        FlattenedDiscreteSystem(diagram)
    with pytest.raises(NotLinearizableError, match="continuous states"):
        finite_difference_jacobian(diagram, context)


def test_several_discrete_groups_raise_clear_error():
    builder = DiagramBuilder()
    first = builder.AddSystem(LinearSystem([[0.5]], [[1.0]], [[1.0]], [[0.0]], 0.01))
    second = builder.AddSystem(LinearSystem([[0.2]], [[1.0]], [[1.0]], [[0.0]], 0.01))
    builder.Connect(first.get_output_port(), second.get_input_port())
    builder.Connect(second.get_output_port(), first.get_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    with pytest.raises(NotLinearizableError, match="exactly one discrete state group"):
        linearize(diagram, context)
    # ... while the one-group adapter linearises the same loop exactly
    flat = FlattenedDiscreteSystem(diagram)
    A = np.asarray(linearize(flat, flat.CreateDefaultContext()).A())
    assert np.allclose(A, [[0.5, 1.0], [1.0, 0.2]], atol=1e-14)


def test_several_periods_raise_clear_error():
    builder = DiagramBuilder()
    builder.AddSystem(LinearSystem([[0.5]], np.zeros((1, 0)), np.zeros((0, 1)), np.zeros((0, 0)), 0.01))
    builder.AddSystem(LinearSystem([[0.5]], np.zeros((1, 0)), np.zeros((0, 1)), np.zeros((0, 0)), 0.02))
    diagram = builder.Build()
    with pytest.raises(NotLinearizableError, match="do not share one periodic timing"):
        check_linearizable(diagram, diagram.CreateDefaultContext())


# ----------------------------------------------------------------------------------------------
# the templated twin
# ----------------------------------------------------------------------------------------------
def test_twin_update_equals_dob_controller(config, designs):
    """Same equations as DobController (incl. saturation, Lambda, tau_e), for random inputs."""
    q, model, _, design = designs["q0"]
    rng = np.random.default_rng(3)
    original = DobController.from_design(design, model, tau_max=0.3)
    twin = DobControllerT.from_design(design, model, tau_max=0.3)
    twin_ft = DobControllerT.from_design(design, model, tau_max=0.3, feedthrough=True)
    for _ in range(5):
        inputs = {"state": np.concatenate([q, np.zeros(2)]) + 0.05 * rng.standard_normal(4),
                  "reference": np.concatenate([q, np.zeros(2)]) + 0.02 * rng.standard_normal(4),
                  "next_reference": np.concatenate([q, np.zeros(2)]) + 0.02 * rng.standard_normal(4),
                  "interaction_torque": 0.1 * rng.standard_normal(2)}
        b = 0.1 * rng.standard_normal(2)
        contexts = []
        for system in (original, twin, twin_ft):
            context = system.CreateDefaultContext()
            for name, value in inputs.items():
                system.GetInputPort(name).FixValue(context, value)
            context.SetDiscreteState(context.num_discrete_state_groups() - 1, b)
            contexts.append(context)
        expected = original.EvalUniquePeriodicDiscreteUpdate(contexts[0])
        got = twin.EvalUniquePeriodicDiscreteUpdate(contexts[1])
        for i in range(5):
            assert np.allclose(expected.get_vector(i).CopyToVector(), got.get_vector(i).CopyToVector(), atol=1e-12)
        for i, name in enumerate(("torque", "disturbance_estimate", "saturation_active", "tracking_error")):
            assert np.allclose(twin_ft.GetOutputPort(name).Eval(contexts[2]),
                               expected.get_vector(i).CopyToVector(), atol=1e-12)
        assert np.allclose(twin_ft.EvalUniquePeriodicDiscreteUpdate(contexts[2]).get_vector(0).CopyToVector(),
                           expected.get_vector(4).CopyToVector(), atol=1e-12)
    assert expected.get_vector(2).CopyToVector().sum() > 0   # saturation was exercised


def test_twin_converts_to_autodiff_and_symbolic(designs):
    _, model, _, design = designs["q0"]
    twin = DobControllerT.from_design(design, model, feedthrough=True)
    assert twin.ToAutoDiffXd() is not None and twin.ToSymbolic() is not None
    assert type(twin) is DobControllerT_[float]
    assert twin.num_discrete_state_groups() == 1
    assert not DobController.from_design(design, model).HasAnyDirectFeedthrough()
    assert twin.HasDirectFeedthrough(twin.GetInputPort("state").get_index(), twin.GetOutputPort("torque").get_index())


# ----------------------------------------------------------------------------------------------
# helpers and the script
# ----------------------------------------------------------------------------------------------
def test_match_eigenvalues_is_order_free():
    rng = np.random.default_rng(0)
    eigs = np.linalg.eigvals(rng.standard_normal((8, 8)))
    permuted = rng.permutation(eigs)
    difference, matched = match_eigenvalues(eigs, permuted)
    assert difference < 1e-15 and np.allclose(matched, eigs)
    assert abs(match_eigenvalues([0.0, 1.0], [1.0, 0.1])[0] - 0.1) < 1e-15
    with pytest.raises(ValueError, match="same size"):
        match_eigenvalues([1.0], [1.0, 2.0])


def test_final_operating_point_is_the_learned_set_point(config, q_final):
    q, info = final_operating_point(config)
    assert np.allclose(info["x_star_over_sigma"], 0.96, atol=0.01)
    target = np.asarray(config.p_rest) + np.asarray(info["x_star_m"])
    assert np.allclose(forward_kinematics(q, config.nominal_arm.lengths), target, atol=1e-12)
    assert q[1] > 0 and abs(q[0] - config.nominal_arm.q0[0]) < math.pi


def test_script_writes_report_and_figure(tmp_path):
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "linearize.py"), "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert "drake_coinciding_horizontal_at_q0" in done.stdout
    report = json.loads((tmp_path / "linearization.json").read_text())
    png = tmp_path / "eigenvalues.png"
    assert png.stat().st_size > 10_000
    cases = report["cases"]
    for point in ("q0", "final"):
        exact = cases[f"drake_coinciding_horizontal_at_{point}"]
        assert exact["max_eig_difference_vs_lmi_vertex"] < 1e-8
        assert exact["finite_difference_max_error"] < 1e-6
        assert len(exact["eigenvalues"]) == 6 and 0 < exact["spectral_radius"] < 1
        assert cases[f"drake_model_error_at_{point}"]["max_eig_difference_vs_lmi_vertex"] > 1e-3
    arms = {"nominal": ScenarioConfig().nominal_arm, "true": ScenarioConfig().arm}
    for name, case in report["plant"].items():
        params = arms[name.split("_at_")[0]]
        expected = gravity_vector_2link(np.array(case["q_rad"]), params)
        assert np.max(np.abs(np.array(case["u0_Nm"]) - expected)) < 1e-12, name

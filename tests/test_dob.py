"""Bounded DOB controller (eq. 52, 53, 56, 57 as fixed in docs/theory.md §6) and the PD + gravity baseline."""
from __future__ import annotations

import time

import numpy as np
import pytest
import scipy.linalg
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, ConstantVectorSource, LinearSystem, VectorLogSink

from systems.dob import DobController, DobLaw, PdGravityController, saturate

T = 0.01
N_JOINTS = 2
MINV = np.array([[2.0, -0.6], [-0.6, 1.3]])   # some symmetric positive definite inverse inertia


def zoh_double_integrator(Minv=MINV, T=T):
    """Exact ZOH of qdd = Minv tau: Phi = [[I, T I], [0, I]], Gamma = [T^2/2 Minv; T Minv]."""
    n = Minv.shape[0]
    I, Z = np.eye(n), np.zeros((n, n))
    Phi = np.block([[I, T * I], [Z, I]])
    Gamma = np.vstack([T**2 / 2 * Minv, T * Minv])
    return Phi, Gamma


def dare_gain(Phi, Gamma, q_pos=1e4, q_vel=10.0, r=1e-2):
    """Stabilising state feedback u = K xi from the DARE (independent of the code under test)."""
    n = Gamma.shape[1]
    Q = np.diag([q_pos] * n + [q_vel] * n)
    R = r * np.eye(n)
    P = scipy.linalg.solve_discrete_are(Phi, Gamma, Q, R)
    K = -np.linalg.solve(R + Gamma.T @ P @ Gamma, Gamma.T @ P @ Phi)
    assert max(abs(np.linalg.eigvals(Phi + Gamma @ K))) < 1
    return K


def default_gains(Phi, Gamma, observer_matrix=None):
    """docs/theory.md §6 defaults (Wf = I, Uf = Gamma, K2 = -pinv Gamma) and K3 placing Wf + K3 Uf = observer_matrix."""
    n = Gamma.shape[1]
    Gp = np.linalg.pinv(Gamma)
    A_obs = 0.5 * np.eye(n) if observer_matrix is None else observer_matrix
    K3 = (A_obs - np.eye(n)) @ Gp            # K3 Gamma = A_obs - I since pinv(Gamma) Gamma = I
    return dict(K1=dare_gain(Phi, Gamma), K2=-Gp, K3=K3, Wf=np.eye(n), Uf=Gamma)


def gravity_hat(q):
    """A configuration-dependent nominal gravity (any smooth function will do)."""
    return np.array([1.5 * np.cos(q[0]) + 0.4 * np.cos(q[0] + q[1]), 0.4 * np.cos(q[0] + q[1])])


def smooth_reference(k, T=T):
    """q_bar_r(k) = [q_r; backward-difference qdot_r] of a smooth joint path."""
    def q_r(j):
        t = j * T
        return np.array([0.5 + 0.2 * np.sin(2.0 * t), 1.2 + 0.1 * np.cos(3.0 * t)])
    return np.concatenate([q_r(k), (q_r(k) - q_r(k - 1)) / T])


def eq53_56(law, b, q_bar, reference, next_reference, interaction_torque) -> dict:
    """Eq. (52), (53), (56) written out from docs/theory.md §6, term by term (the oracle; the
    library evaluates them through one fused matrix)."""
    xi = q_bar - reference
    Lambda = law.Phi @ reference - next_reference                 # eq. (48)
    tau_e = -interaction_torque                                   # the paper's tau_e (eq. 4)
    w_hat = b - law.K3 @ xi if law.use_observer else np.zeros(law.m)
    F_hat = law.Uf @ w_hat
    tau_u = np.clip(law.K1 @ xi + law.K2 @ F_hat, -law.tau_max, law.tau_max)
    u = tau_u + tau_e - np.linalg.pinv(law.Gamma) @ Lambda
    b_next = ((law.Wf + law.K3 @ law.Uf) @ w_hat + law.K3 @ (law.Phi @ xi + law.Gamma @ u - law.Gamma @ tau_e + Lambda)
              if law.use_observer else b)
    return {"torque": u + gravity_hat(q_bar[:law.n]), "F_hat": F_hat, "xi_e": xi, "b_next": b_next,
            "saturation_active": (np.abs(law.K1 @ xi + law.K2 @ F_hat) > law.tau_max).astype(float)}


def simulate_linear(law, Phi_true, Gamma_true, w_sequence, reference, interaction, steps, xi0, b0=None):
    """Absolute-coordinate linear plant q_bar(k+1) = Phi q_bar + Gamma (tau - G_hat(q)) + Gamma J^T fe + F.

    ``interaction(k)`` is the environment's generalised force on the arm (= -tau_e_paper),
    F(k) = Uf w(k). Returns per-step arrays of w, w_hat, F, F_hat, xi_e, torque, flags.
    """
    n = law.n
    b = np.zeros(law.m) if b0 is None else np.array(b0, float)
    q_bar = reference(0) + xi0
    out = {key: [] for key in ("w", "w_hat", "F", "F_hat", "xi", "torque", "active", "tau_u")}
    for k in range(steps):
        w = w_sequence(k)
        F = law.Uf @ w
        step = law.step(b, q_bar, reference(k), reference(k + 1), interaction(k))
        for key, value in (("w", w), ("w_hat", step.w_hat), ("F", F), ("F_hat", step.F_hat), ("xi", step.xi_e),
                           ("torque", step.torque), ("active", step.saturation_active), ("tau_u", step.tau_u)):
            out[key].append(np.array(value))
        u = step.torque - gravity_hat(q_bar[:n])
        q_bar = Phi_true @ q_bar + Gamma_true @ u + Gamma_true @ interaction(k) + F
        b = step.b_next
    return {key: np.array(value) for key, value in out.items()}


# ---------------------------------------------------------------------------------------------
# Observer: eq. (57)
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("tau_max", [100.0, 0.3])   # unsaturated and heavily saturated
def test_observer_error_follows_eq57_exactly(tau_max):
    rng = np.random.default_rng(1)
    Phi, Gamma = zoh_double_integrator()
    A_obs = np.array([[0.6, 0.25], [-0.2, 0.5]])     # non-symmetric, spectral radius < 1
    gains = default_gains(Phi, Gamma, A_obs)
    theta = 0.02
    gains["Wf"] = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])  # rotating w
    gains["K3"] = (A_obs - gains["Wf"]) @ np.linalg.pinv(Gamma)     # Wf + K3 Uf = A_obs
    law = DobLaw(Phi, Gamma, **gains, tau_max=tau_max, gravity_torque=gravity_hat)
    np.testing.assert_allclose(law.observer_matrix, A_obs, atol=1e-12)
    w0 = rng.normal(size=2)
    w_seq = lambda k: np.linalg.matrix_power(gains["Wf"], k) @ w0          # noqa: E731
    fe = rng.normal(size=2)
    interaction = lambda k: fe * (1 + 0.1 * np.sin(0.05 * k))               # noqa: E731
    steps = 80
    run = simulate_linear(law, Phi, Gamma, w_seq, smooth_reference, interaction, steps,
                          xi0=np.array([0.05, -0.03, 0.1, 0.0]), b0=rng.normal(size=2))
    error = run["w_hat"] - run["w"]
    expected = [error[0]]
    for _ in range(steps - 1):
        expected.append(A_obs @ expected[-1])
    expected = np.array(expected)
    assert np.linalg.norm(error[0]) > 0.1
    np.testing.assert_allclose(error, expected, atol=1e-9 * np.linalg.norm(error[0]))
    # F_hat -> F
    assert np.linalg.norm(run["F_hat"][-1] - run["F"][-1]) < 1e-6 * np.linalg.norm(run["F"][-1])
    if tau_max < 1:
        assert run["active"].sum() > 10      # the saturated case did saturate


def test_closed_loop_converges_when_unsaturated():
    """Constant matched disturbance, constant interaction torque, constant reference: xi -> 0."""
    Phi, Gamma = zoh_double_integrator()
    gains = default_gains(Phi, Gamma)
    law = DobLaw(Phi, Gamma, **gains, tau_max=1e3, gravity_torque=gravity_hat)
    w = np.array([0.8, -0.5])
    ref = np.array([0.4, 1.1, 0.0, 0.0])
    steps = 600
    run = simulate_linear(law, Phi, Gamma, lambda k: w, lambda k: ref, lambda k: np.array([3.0, -2.0]), steps,
                          xi0=np.array([0.1, -0.2, 0.0, 0.3]))
    assert run["active"].sum() == 0
    assert np.linalg.norm(run["xi"][0]) > 0.1
    assert np.max(np.abs(run["xi"][-1])) < 1e-9
    np.testing.assert_allclose(run["F_hat"][-1], Gamma @ w, atol=1e-12)
    # without the observer the same loop keeps a steady error from the disturbance
    law_no = DobLaw(Phi, Gamma, **gains, tau_max=1e3, gravity_torque=gravity_hat, use_observer=False)
    run_no = simulate_linear(law_no, Phi, Gamma, lambda k: w, lambda k: ref, lambda k: np.array([3.0, -2.0]),
                             steps, xi0=np.array([0.1, -0.2, 0.0, 0.3]))
    assert np.all(run_no["F_hat"] == 0)
    steady = np.linalg.solve(np.eye(4) - (Phi + Gamma @ gains["K1"]), Gamma @ w)   # xi* = A xi* + Gamma w
    np.testing.assert_allclose(run_no["xi"][-1], steady, atol=1e-9)
    assert np.max(np.abs(steady[:2])) > 1e-4


# ---------------------------------------------------------------------------------------------
# Saturation (eq. 52)
# ---------------------------------------------------------------------------------------------
def test_saturate_function():
    value = np.array([3.0, -0.5, -9.0, 2.0])
    limit = np.array([2.0, 1.0, 4.0, 2.0])
    clipped, active = saturate(value, limit)
    np.testing.assert_array_equal(clipped, [2.0, -0.5, -4.0, 2.0])
    np.testing.assert_array_equal(active, [1.0, 0.0, 1.0, 0.0])   # at the limit: not active


def test_saturation_per_joint_limits_exact():
    Phi, Gamma = zoh_double_integrator()
    gains = default_gains(Phi, Gamma)
    tau_max = np.array([2.0, 7.0])
    law = DobLaw(Phi, Gamma, **gains, tau_max=tau_max, gravity_torque=lambda q: np.zeros(2))
    rng = np.random.default_rng(3)
    seen = set()
    for _ in range(200):
        size = 10.0 ** rng.uniform(-5, -1)        # from deep inside the linear region to far out
        xi = rng.normal(scale=size * np.array([1.0, 1.0, 10.0, 10.0]))
        ref = np.array([0.3, 0.9, 0.0, 0.0])
        b = rng.normal(scale=100 * size, size=2)
        step = law.step(b, ref + xi, ref, ref, np.zeros(2))
        raw = gains["K1"] @ xi + gains["K2"] @ step.F_hat
        flags = np.abs(raw) > tau_max
        np.testing.assert_array_equal(step.saturation_active, flags.astype(float))
        assert np.all(np.abs(step.tau_u) <= tau_max)
        np.testing.assert_array_equal(step.tau_u[flags], np.sign(raw[flags]) * tau_max[flags])
        np.testing.assert_allclose(step.tau_u[~flags], raw[~flags], rtol=1e-12, atol=1e-12)
        # constant reference, no interaction: u = tau_u exactly (Lambda = 0)
        np.testing.assert_allclose(step.u, step.tau_u, atol=1e-12)
        seen.add(tuple(flags))
    assert len(seen) == 4     # every combination of saturated joints occurred


# ---------------------------------------------------------------------------------------------
# Drake block == plain math
# ---------------------------------------------------------------------------------------------
def _fix_inputs(system, context, q_bar, ref, next_ref, tau_int):
    system.GetInputPort("state").FixValue(context, q_bar)
    system.GetInputPort("reference").FixValue(context, ref)
    system.GetInputPort("next_reference").FixValue(context, next_ref)
    system.GetInputPort("interaction_torque").FixValue(context, tau_int)


@pytest.mark.parametrize("use_observer", [True, False])
def test_leaf_system_matches_the_equations(use_observer):
    rng = np.random.default_rng(7)
    Phi, Gamma = zoh_double_integrator()
    gains = default_gains(Phi, Gamma)
    tau_max = np.array([1.5, 0.8])
    law = DobLaw(Phi, Gamma, **gains, tau_max=tau_max, gravity_torque=gravity_hat, use_observer=use_observer)
    b0 = np.array([0.2, -0.1])
    controller = DobController(Phi, Gamma, **gains, tau_max=tau_max, gravity_torque=gravity_hat, T=T,
                               use_observer=use_observer, b0=b0)
    sizes = {"torque": 2, "disturbance_estimate": 4, "saturation_active": 2, "tracking_error": 4}
    for name, size in sizes.items():
        assert controller.GetOutputPort(name).size() == size
    for name, size in {"state": 4, "reference": 4, "next_reference": 4, "interaction_torque": 2}.items():
        assert controller.GetInputPort(name).size() == size
    assert not any(controller.HasDirectFeedthrough(i, o) for i in range(4) for o in range(4))  # held outputs
    context = controller.CreateDefaultContext()
    assert context.num_discrete_state_groups() == (5 if use_observer else 4)
    b = b0.copy() if use_observer else np.zeros(2)
    for k in range(30):
        q_bar = smooth_reference(k) + rng.normal(scale=[0.02, 0.02, 0.2, 0.2])
        tau_int = rng.normal(scale=2.0, size=2)
        _fix_inputs(controller, context, q_bar, smooth_reference(k), smooth_reference(k + 1), tau_int)
        expected = eq53_56(law, b, q_bar, smooth_reference(k), smooth_reference(k + 1), tau_int)
        step = law.step(b, q_bar, smooth_reference(k), smooth_reference(k + 1), tau_int)
        updated = controller.EvalUniquePeriodicDiscreteUpdate(context)
        context.SetDiscreteState(updated)
        out = {name: controller.GetOutputPort(name).Eval(context) for name in sizes}
        np.testing.assert_allclose(out["torque"], expected["torque"], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(out["disturbance_estimate"], expected["F_hat"], rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(out["saturation_active"], expected["saturation_active"])
        np.testing.assert_allclose(out["tracking_error"], expected["xi_e"], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(controller.observer_state(context),
                                   expected["b_next"] if use_observer else np.zeros(0), rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(step.torque, expected["torque"], rtol=1e-12, atol=1e-12)   # the plain-numpy path
        np.testing.assert_allclose(step.u, expected["torque"] - gravity_hat(q_bar[:2]), rtol=1e-12, atol=1e-12)
        if not use_observer:
            assert np.all(out["disturbance_estimate"] == 0)
        b = expected["b_next"]


def test_from_design_uses_design_and_model():
    Phi, Gamma = zoh_double_integrator()
    gains = default_gains(Phi, Gamma)

    class Design:   # duck-typed stand-ins for systems.lmi.DobDesign / systems.nominal_model.NominalModel
        K1, K2, K3, Wf, Uf, tau_max = gains["K1"], gains["K2"], gains["K3"], gains["Wf"], gains["Uf"], 4.0

    class Model:
        pass

    model = Model()
    model.Phi, model.Gamma, model.T, model.gravity_torque = Phi, Gamma, T, gravity_hat
    controller = DobController.from_design(Design(), model)
    assert controller.T == T and controller.use_observer
    np.testing.assert_array_equal(controller.law.tau_max, [4.0, 4.0])
    np.testing.assert_array_equal(controller.law.K1, gains["K1"])
    assert not DobController.from_design(Design(), model, use_observer=False).use_observer


# ---------------------------------------------------------------------------------------------
# Closed loop in Drake, sign of tau_e
# ---------------------------------------------------------------------------------------------
def _closed_loop_error(interaction_sign: float, force=(50.0, -50.0), use_observer=True, seconds=1.0,
                       timing=None, q_offset=(0.05, -0.04)):
    """Continuous double integrator qdd = Minv (tau + J^T fe), discrete DOB at T, constant reference q0.

    The plant starts at q0 + q_offset at rest. The controller receives ``interaction_sign * J^T fe``
    (+1 is right, -1 the sign error, 0 no measurement). Returns the logged position error xi_e[:n]
    (one column per sample).
    """
    from pydrake.systems.primitives import Gain

    from systems.arm import ArmParameters
    from systems.reference import InteractionTorque

    n = N_JOINTS
    lengths = ArmParameters().lengths
    q0 = np.array([np.pi / 3, 2 * np.pi / 3])
    Phi, Gamma = zoh_double_integrator()
    gains = default_gains(Phi, Gamma)
    builder = DiagramBuilder()
    A = np.block([[np.zeros((n, n)), np.eye(n)], [np.zeros((n, n)), np.zeros((n, n))]])
    B = np.vstack([np.zeros((n, n)), MINV])
    plant = builder.AddSystem(LinearSystem(A, B, np.eye(2 * n), np.zeros((2 * n, n))))
    controller = builder.AddSystem(DobController(Phi, Gamma, **gains, tau_max=1e3,
                                                 gravity_torque=lambda q: np.zeros(2), T=T,
                                                 use_observer=use_observer))
    interaction = builder.AddSystem(InteractionTorque(lengths))
    fe = builder.AddSystem(ConstantVectorSource(np.asarray(force, dtype=float)))
    reference = builder.AddSystem(ConstantVectorSource(np.concatenate([q0, np.zeros(n)])))
    total = builder.AddSystem(Adder(2, n))
    measured = builder.AddSystem(Gain(interaction_sign, n))
    builder.Connect(plant.get_output_port(), interaction.GetInputPort("state"))
    builder.Connect(fe.get_output_port(), interaction.GetInputPort("interaction_force"))
    builder.Connect(interaction.get_output_port(), total.get_input_port(1))   # environment on the arm
    builder.Connect(controller.GetOutputPort("torque"), total.get_input_port(0))
    builder.Connect(total.get_output_port(), plant.get_input_port())
    builder.Connect(plant.get_output_port(), controller.GetInputPort("state"))
    builder.Connect(reference.get_output_port(), controller.GetInputPort("reference"))
    builder.Connect(reference.get_output_port(), controller.GetInputPort("next_reference"))
    builder.Connect(interaction.get_output_port(), measured.get_input_port())
    builder.Connect(measured.get_output_port(), controller.GetInputPort("interaction_torque"))
    log = builder.AddSystem(VectorLogSink(2 * n, T))
    builder.Connect(controller.GetOutputPort("tracking_error"), log.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.GetSubsystemContext(plant, context).SetContinuousState(
        np.concatenate([q0 + np.asarray(q_offset), np.zeros(n)]))
    simulator.Initialize()
    start = time.perf_counter()
    simulator.AdvanceTo(seconds)
    if timing is not None:
        timing.append((time.perf_counter() - start) / (seconds / T))
    return log.FindLog(context).data()[:n]


@pytest.mark.parametrize("use_observer", [True, False])
def test_sign_of_interaction_torque(use_observer):
    """fe = 50 N at the tip. Deviation of the error from the force-free run: with the right sign it is
    cancelled (only the intra-sample change of J^T fe is left); a flipped sign is twice as bad as not
    measuring it at all. (docs/theory.md §6: the scenario's environment torque is too small to show this.)"""
    free = _closed_loop_error(+1.0, force=(0.0, 0.0), use_observer=use_observer)
    effect = {sign: np.max(np.abs(_closed_loop_error(sign, use_observer=use_observer) - free))
              for sign in (+1.0, 0.0, -1.0)}
    assert effect[0.0] > 2e-3                       # the disturbance is large: mrad .. tens of mrad
    assert effect[+1.0] < 0.02 * effect[0.0]
    assert 1.9 * effect[0.0] < effect[-1.0] < 2.1 * effect[0.0]


def test_torque_is_held_from_t0():
    """The update at t = 0 runs before the plant integrates: started on the reference with an exact
    model and the measured interaction, the arm stays on it (no one-sample delay at the start)."""
    timing = []
    error = _closed_loop_error(+1.0, use_observer=False, seconds=2.0, timing=timing, q_offset=(0.0, 0.0))
    assert np.max(np.abs(error)) < 1e-12
    print(f"\nDOB closed loop (continuous plant + discrete controller): {1e6 * timing[0]:.1f} us per sample")


# ---------------------------------------------------------------------------------------------
# PD + gravity baseline
# ---------------------------------------------------------------------------------------------
def test_pd_gravity_controller_formula_and_ports():
    Kp, Kd = np.array([80.0, 25.0]), np.array([3.0, 0.9])
    pd = PdGravityController(gravity_hat, T)
    np.testing.assert_array_equal(pd.Kp, Kp)
    np.testing.assert_array_equal(pd.Kd, Kd)
    context = pd.CreateDefaultContext()
    q_bar = np.array([0.5, 1.0, 0.2, -0.1])
    ref = np.array([0.6, 0.9, 0.0, 0.3])
    tau_int = np.array([0.7, -0.4])
    _fix_inputs(pd, context, q_bar, ref, ref, tau_int)
    context.SetDiscreteState(pd.EvalUniquePeriodicDiscreteUpdate(context))
    expected = Kp * (ref[:2] - q_bar[:2]) + Kd * (ref[2:] - q_bar[2:]) + gravity_hat(q_bar[:2]) - tau_int
    np.testing.assert_allclose(pd.GetOutputPort("torque").Eval(context), expected, rtol=1e-14)
    np.testing.assert_array_equal(pd.GetOutputPort("disturbance_estimate").Eval(context), np.zeros(4))
    np.testing.assert_array_equal(pd.GetOutputPort("saturation_active").Eval(context), np.zeros(2))
    np.testing.assert_allclose(pd.GetOutputPort("tracking_error").Eval(context), q_bar - ref)
    # saturated, without the interaction feed-forward
    pd_sat = PdGravityController(gravity_hat, T, tau_max=[1.0, 5.0], compensate_interaction=False)
    context = pd_sat.CreateDefaultContext()
    _fix_inputs(pd_sat, context, q_bar, ref, ref, tau_int)
    context.SetDiscreteState(pd_sat.EvalUniquePeriodicDiscreteUpdate(context))
    raw = Kp * (ref[:2] - q_bar[:2]) + Kd * (ref[2:] - q_bar[2:])
    clipped = np.clip(raw, [-1.0, -5.0], [1.0, 5.0])
    np.testing.assert_allclose(pd_sat.GetOutputPort("torque").Eval(context), clipped + gravity_hat(q_bar[:2]))
    np.testing.assert_array_equal(pd_sat.GetOutputPort("saturation_active").Eval(context),
                                  (np.abs(raw) > [1.0, 5.0]).astype(float))


def test_pd_default_gains_stable_when_sampled_on_the_arm():
    """docs/theory.md §6: Kp = [80, 25], Kd = [3, 0.9] stable at 100 Hz on the Table 2 arm over the scenario's
    workspace; [200, 100] / [10, 5] is not (ZOH of the arm linearised at rest: qdd = M(q)^-1 tau)."""
    from reference_dynamics import mass_matrix_2link
    from systems.arm import ArmParameters

    params = ArmParameters()

    def radius(Kp, Kd, q):
        Phi, Gamma = zoh_double_integrator(np.linalg.inv(mass_matrix_2link(q, params)))
        return max(abs(np.linalg.eigvals(Phi - Gamma @ np.hstack([np.diag(Kp), np.diag(Kd)]))))

    # M depends on q2 only. The scenario's workspace (tip 0.15-0.30 m from the base, docs/theory.md §1) is
    # q2 in [1.45, 2.37]; near the stretched arm (q2 < ~0.9) M is ill-conditioned and even the
    # default gains are unstable when sampled (spectral radius ~3.7 at q2 = 0.1).
    workspace = np.linspace(1.2, 2.8, 9)
    for q2 in workspace:
        assert radius([80, 25], [3, 0.9], np.array([0.0, q2])) < 0.95
        assert radius([200, 100], [10, 5], np.array([0.0, q2])) > 2


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------
def _good_arguments():
    Phi, Gamma = zoh_double_integrator()
    return dict(Phi=Phi, Gamma=Gamma, **default_gains(Phi, Gamma), tau_max=5.0,
                gravity_torque=lambda q: np.zeros(2), T=T)


@pytest.mark.parametrize("name, value", [
    ("Phi", np.eye(3)),
    ("Gamma", np.ones((4, 3))),
    ("K1", np.ones((2, 3))),
    ("K1", np.ones((4, 2))),
    ("K2", np.ones((2, 2))),
    ("K3", np.ones((2, 2))),
    ("Wf", np.ones((2, 3))),
    ("Uf", np.ones((2, 2))),
    ("Phi", np.full((4, 4), np.nan)),
    ("K1", np.array([[1.0, np.inf, 0, 0], [0, 0, 0, 0]])),
    ("K3", np.full((2, 4), np.nan)),
    ("Gamma", np.full((4, 2), np.inf)),
    ("tau_max", 0.0),
    ("tau_max", -1.0),
    ("tau_max", np.array([1.0, -1.0])),
    ("tau_max", np.array([1.0, 2.0, 3.0])),
    ("tau_max", np.nan),
    ("T", 0.0),
    ("T", np.nan),
    ("gravity_torque", lambda q: np.zeros(3)),
    ("b0", np.zeros(3)),
])
def test_bad_dob_arguments_name_the_parameter(name, value):
    arguments = _good_arguments()
    arguments[name] = value
    with pytest.raises(ValueError, match=name):
        DobController(**arguments)


def test_gravity_torque_must_be_callable():
    arguments = _good_arguments()
    arguments["gravity_torque"] = np.zeros(2)
    with pytest.raises(TypeError, match="gravity_torque"):
        DobController(**arguments)


@pytest.mark.parametrize("kwargs, name", [
    (dict(Kp=[80.0, 25.0, 1.0]), "Kd"),
    (dict(Kd=[3.0]), "Kd"),
    (dict(Kp=[[80.0, 0.0], [0.0, 25.0]]), "Kp"),
    (dict(Kp=[80.0, -1.0]), "Kp"),
    (dict(Kd=[3.0, -0.1]), "Kd"),
    (dict(Kd=[3.0, np.nan]), "Kd"),
    (dict(tau_max=0.0), "tau_max"),
    (dict(T=-0.01), "T"),
])
def test_bad_pd_arguments_name_the_parameter(kwargs, name):
    arguments = dict(gravity_torque=lambda q: np.zeros(2), T=T)
    arguments.update(kwargs)
    with pytest.raises(ValueError, match=name):
        PdGravityController(**arguments)


def test_one_dob_block_for_the_diagrams_and_linearize():
    """DobController is the float instantiation of the one template DobControllerT_ (not a second
    block): same class, same declarations (ports, held groups, period) as the twin with a constant
    gravity, and not scalar-convertible (its gravity is a Python callable). The held update of both
    equals eq. (53)/(56) written out in this file's ``eq53_56`` (1e-12: round-off of 4x4 products).
    Mutation check: the previous separate ``_HeldTorqueController`` subclass fails the issubclass
    line; dropping ``converter=SystemScalarConverter()`` fails the convertibility line."""
    from systems.dob import DobControllerT, DobControllerT_

    Phi, Gamma = zoh_double_integrator()
    gains = default_gains(Phi, Gamma)
    G = np.array([0.3, -0.2])
    controller = DobController(Phi, Gamma, **gains, tau_max=1.0, gravity_torque=lambda q: G.copy(), T=T)
    twin = DobControllerT(Phi, Gamma, gains["K1"], gains["K2"], gains["K3"], gains["Wf"], gains["Uf"], 1.0, G, T)
    assert issubclass(DobController, DobControllerT_[float]) and isinstance(controller, DobControllerT_[float])
    assert controller.ToAutoDiffXdMaybe() is None and twin.ToAutoDiffXdMaybe() is not None
    for system in (controller, twin):
        assert [system.get_input_port(i).get_name() for i in range(system.num_input_ports())] == [
            "state", "reference", "next_reference", "interaction_torque"]
        assert [system.get_output_port(i).get_name() for i in range(system.num_output_ports())] == [
            "torque", "disturbance_estimate", "saturation_active", "tracking_error"]
        assert system.GetUniquePeriodicDiscreteUpdateAttribute().period_sec() == T
    law = DobLaw(Phi, Gamma, **gains, tau_max=1.0, gravity_torque=lambda q: G.copy())
    rng = np.random.default_rng(11)
    q_bar, tau_int, b = rng.normal(scale=0.1, size=4), rng.normal(size=2), rng.normal(scale=0.1, size=2)
    expected = eq53_56(law, b, q_bar, smooth_reference(3), smooth_reference(4), tau_int)
    for system in (controller, twin):
        context = system.CreateDefaultContext()
        _fix_inputs(system, context, q_bar, smooth_reference(3), smooth_reference(4), tau_int)
        context.SetDiscreteState(4, b)
        update = system.EvalUniquePeriodicDiscreteUpdate(context)
        np.testing.assert_allclose(update.get_vector(0).CopyToVector(),
                                   expected["torque"] - gravity_hat(q_bar[:2]) + G, atol=1e-12)   # oracle's G_hat -> G
        np.testing.assert_allclose(update.get_vector(4).CopyToVector(), expected["b_next"], atol=1e-12)


def test_dob_module_functions_stay_short():
    """Style rule (functions <= ~80 lines) for systems/dob.py; the former template definition was 127."""
    import ast
    import inspect

    import systems.dob

    tree = ast.parse(inspect.getsource(systems.dob))
    lengths = {node.name: node.end_lineno - node.lineno + 1 for node in ast.walk(tree)
               if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))}
    assert max(lengths.values()) <= 80, {name: n for name, n in lengths.items() if n > 80}

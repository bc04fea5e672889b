"""The closed joint-space loop at an operating point: the LMI's vertex matrix, the analytic
prediction in (dx, b), the observer's equilibrium, the discrete closed-loop diagram (ZOH plant +
DOB) and its ``Linearize``, eigenvalue matching (the derivation: ``diagrams/analysis/linearization.py``, (b))."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, ConstantVectorSource

from diagrams.analysis.arm_linearization import checked_positions, plant_linearization
from diagrams.analysis.guarded_linearize import (FlattenedDiscreteSystem, flat_discrete_state, flat_discrete_update,
                                                 linearize, set_flat_discrete_state)
from systems.arm import ArmParameters
from systems.dob import DobController, DobControllerT, DobLaw


# ----------------------------------------------------------------------------------------------
# closed-loop matrices
# ----------------------------------------------------------------------------------------------
def vertex_closed_loop(design) -> np.ndarray:
    """Unsaturated vertex (D = I) of eq. (59)-(60) in (xi_e, w~): [[Phi + Gamma K1, Gamma K2 Uf],
    [0, Wf + K3 Uf]]."""
    N, r = design.Phi.shape[0], design.Wf.shape[0]
    return np.block([[design.Phi + design.Gamma @ design.K1, design.Gamma @ design.K2 @ design.Uf],
                     [np.zeros((r, N)), design.Wf + design.K3 @ design.Uf]])


def predicted_closed_loop(Ad, Bd, gravity_gradient, model, design) -> np.ndarray:
    """Closed loop in (dx, b) of the discrete plant (Ad, Bd) with the unsaturated DOB (analytic).

    ``tau = K1 dx + K2 Uf (b - K3 dx) + Gh dx + const``, ``Gh = [dG_hat/dq, 0]``;
    ``dx+ = Ad dx + Bd dtau``; ``b+ = (Wf + K3 Uf)(b - K3 dx) + K3 (Phi dx + Gamma du)`` with
    ``du = dtau - Gh dx`` (the DOB's u excludes G_hat).
    """
    Phi, Gamma = model.Phi, model.Gamma
    K1, K2, K3, Wf, Uf = design.K1, design.K2, design.K3, design.Wf, design.Uf
    n = Gamma.shape[1]
    Gh = np.hstack([np.asarray(gravity_gradient, dtype=float).reshape(n, n), np.zeros((n, n))])
    du_dx = K1 - K2 @ Uf @ K3
    du_db = K2 @ Uf
    observer = Wf + K3 @ Uf
    top = np.hstack([Ad + Bd @ (du_dx + Gh), Bd @ du_db])
    bottom = np.hstack([-observer @ K3 + K3 @ (Phi + Gamma @ du_dx), observer + K3 @ Gamma @ du_db])
    return np.vstack([top, bottom])


def observer_equilibrium(model, design, q_op, u0) -> tuple[np.ndarray, np.ndarray]:
    """(b*, feedback*) such that the DOB at x = [q_op; 0], constant references x_op, no interaction,
    outputs tau = u0 and keeps b(k+1) = b*. Raises ValueError when there is none."""
    law = DobLaw(model.Phi, model.Gamma, design.K1, design.K2, design.K3, design.Wf, design.Uf,
                 np.full(model.n_joints, 1e300), model.gravity_torque)
    n, m = law.n, law.m
    x_op = np.concatenate([np.asarray(q_op, dtype=float), np.zeros(n)])
    zero = np.zeros(n)

    def residual(b):
        step = law.step(b, x_op, x_op, x_op, zero)
        return np.concatenate([step.torque - u0, step.b_next - b])

    r0 = residual(np.zeros(m))
    J = np.column_stack([residual(np.eye(m)[i]) - r0 for i in range(m)])
    b, *_ = np.linalg.lstsq(J, -r0, rcond=None)
    error = np.max(np.abs(residual(b)))
    if error > 1e-9 * max(1.0, np.max(np.abs(u0))):
        raise ValueError(f"the DOB has no equilibrium at q_op = {np.asarray(q_op).tolist()} with torque {u0.tolist()}"
                         f" (residual {error:.3e})")
    step = law.step(b, x_op, x_op, x_op, zero)
    feedback = design.K1 @ step.xi_e + design.K2 @ step.F_hat
    return b, feedback


@dataclass
class ClosedLoop:
    """Discrete closed loop at an operating point (deviation coordinates for the plant)."""

    diagram: object
    context: object
    controller: object
    plant_discrete: object            # discrete LinearSystem (Ad, Bd), deviations
    plant_continuous: object          # continuous LinearSystem (A, B)
    q_op: np.ndarray
    u0: np.ndarray                    # equilibrium torque G(q_op) of the plant
    b_op: np.ndarray                  # observer equilibrium b*
    feedback_op: np.ndarray           # K1 xi_e + K2 F_hat at the equilibrium (inside the linear region?)
    linear_region: bool
    feedthrough: bool

    @property
    def Ad(self) -> np.ndarray:
        return np.asarray(self.plant_discrete.A())

    @property
    def Bd(self) -> np.ndarray:
        return np.asarray(self.plant_discrete.B())


def build_closed_loop(model, design, plant_params: ArmParameters, q_op, controller: str = "template",
                      feedthrough: bool = True) -> ClosedLoop:
    """Discrete closed loop of the ZOH-linearised plant and the DOB at ``q_op`` (the docstring of
    ``diagrams/analysis/linearization.py``, (b)).

    ``controller``: ``"template"`` (:class:`DobControllerT`, AutoDiff-capable; ``feedthrough``
    selects the no-delay form) or ``"python"`` (the plain :class:`DobController`: held outputs,
    finite differences only). The context is set at the equilibrium.
    """
    from pydrake.systems.analysis import DiscreteTimeApproximation

    if controller not in ("template", "python"):
        raise ValueError(f"controller must be 'template' or 'python', got {controller!r}")
    if controller == "python" and feedthrough:
        raise ValueError("the plain-Python DobController has held outputs only; use feedthrough=False")
    q_op = checked_positions(plant_params, q_op)
    n = plant_params.n_joints
    T = model.T
    continuous, u0 = plant_linearization(plant_params, q_op)
    discrete = DiscreteTimeApproximation(continuous, T)
    b_op, feedback_op = observer_equilibrium(model, design, q_op, u0)
    linear_region = bool(np.all(np.abs(feedback_op) < np.asarray(design.tau_max)))
    x_op = np.concatenate([q_op, np.zeros(n)])

    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant_zoh", discrete)
    if controller == "template":
        dob = DobControllerT.from_design(design, model, feedthrough=feedthrough, b0=b_op)
    else:
        dob = DobController.from_design(design, model, b0=b_op)
    dob = builder.AddNamedSystem("dob", dob)
    state = builder.AddNamedSystem("state_abs", Adder(2, 2 * n))
    op = builder.AddNamedSystem("x_op", ConstantVectorSource(x_op))
    reference = builder.AddNamedSystem("reference", ConstantVectorSource(x_op))
    interaction = builder.AddNamedSystem("interaction_torque", ConstantVectorSource(np.zeros(n)))
    torque_dev = builder.AddNamedSystem("torque_dev", Adder(2, n))
    minus_u0 = builder.AddNamedSystem("minus_u0", ConstantVectorSource(-u0))
    builder.Connect(plant.get_output_port(), state.get_input_port(0))
    builder.Connect(op.get_output_port(), state.get_input_port(1))
    builder.Connect(state.get_output_port(), dob.GetInputPort("state"))
    builder.Connect(reference.get_output_port(), dob.GetInputPort("reference"))
    builder.Connect(reference.get_output_port(), dob.GetInputPort("next_reference"))
    builder.Connect(interaction.get_output_port(), dob.GetInputPort("interaction_torque"))
    builder.Connect(dob.GetOutputPort("torque"), torque_dev.get_input_port(0))
    builder.Connect(minus_u0.get_output_port(), torque_dev.get_input_port(1))
    builder.Connect(torque_dev.get_output_port(), plant.get_input_port())
    diagram = builder.Build()
    diagram.set_name(f"closed_loop_{controller}{'_feedthrough' if feedthrough else '_held'}")
    context = diagram.CreateDefaultContext()
    if not feedthrough:
        # the held outputs (torque, F_hat, flags, xi_e) of the equilibrium sample
        plant_context = plant.GetMyContextFromRoot(context)
        plant_context.SetDiscreteState(0, np.zeros(2 * n))
        updated = flat_discrete_update(diagram, context)
        plant_size = 2 * n
        set_flat_discrete_state(context, np.concatenate([np.zeros(plant_size), updated[plant_size:]]))
    return ClosedLoop(diagram=diagram, context=context, controller=dob, plant_discrete=discrete,
                      plant_continuous=continuous, q_op=q_op, u0=u0, b_op=b_op, feedback_op=feedback_op,
                      linear_region=linear_region, feedthrough=feedthrough)


def linearize_closed_loop(loop: ClosedLoop, equilibrium_check_tolerance: float = 1e-6) -> np.ndarray:
    """Drake ``Linearize`` of the closed-loop diagram (through :class:`FlattenedDiscreteSystem`) at
    the loop's context; returns the discrete A matrix (flattened group order: plant dx, then the
    controller's groups). Raises :class:`NotLinearizableError` when Drake could not do it."""
    flat = FlattenedDiscreteSystem(loop.diagram)
    flat_context = flat.CreateDefaultContext()
    flat_context.SetTime(loop.context.get_time())
    flat_context.SetDiscreteState(0, flat_discrete_state(loop.context))
    linear = linearize(flat, flat_context, equilibrium_check_tolerance=equilibrium_check_tolerance)
    return np.asarray(linear.A(), dtype=float)


# ----------------------------------------------------------------------------------------------
# eigenvalues
# ----------------------------------------------------------------------------------------------
def match_eigenvalues(a, b) -> tuple[float, np.ndarray]:
    """Max |a_i - b_pi(i)| over the optimal one-to-one matching pi (Hungarian); returns (max, b matched)."""
    from scipy.optimize import linear_sum_assignment

    a, b = np.asarray(a, dtype=complex), np.asarray(b, dtype=complex)
    if a.shape != b.shape:
        raise ValueError(f"eigenvalue sets must have the same size, got {a.size} and {b.size}")
    if a.size == 0:
        return 0.0, b
    cost = np.abs(a[:, None] - b[None, :])
    rows, cols = linear_sum_assignment(cost)
    matched = b[cols[np.argsort(rows)]]
    return float(np.max(np.abs(a - matched))), matched

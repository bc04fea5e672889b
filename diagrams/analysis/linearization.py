"""Linearisation of the arm and of the closed joint-space loop (plant + DOB, impedance frozen).

What is computed
----------------
(a) **Plant.** Drake ``Linearize`` of the continuous ``MultibodyPlant`` (gravity included) at
``(q_op, v = 0)`` with the actuation fixed at the *equilibrium torque* ``u0 = G(q_op)`` (Spong's
``G = dV/dq = -CalcGravityGeneralizedForces``; without it ``(q_op, 0)`` is no equilibrium and
``Linearize`` refuses). In closed form (the tests' oracle, ``tests/reference_dynamics.py``)::

    A = [[0, I], [-M(q)^-1 dG/dq, 0]],   B = [[0], [M(q)^-1]]

(the Coriolis term is quadratic in v, and ``d(M^-1)/dq (u0 - G) = 0`` at the equilibrium).

(b) **Closed loop** at the operating point ``x_op = [q_op; 0]`` with the learned impedance frozen:
constant references ``q_bar_r(k) = q_bar_r(k+1) = x_op`` and interaction torque 0. The plant is the
exact ZOH of (a), ``DiscreteTimeApproximation(Linearize(plant), T)``, a ``LinearSystem`` in deviation
coordinates ``dx = x - x_op``, ``du = tau - u0``. The loop is expressed in deviations with Drake
primitives: the controller reads ``x_op + dx`` (``Adder`` + ``ConstantVectorSource``) and the plant
receives ``tau - u0``. The controller is the scalar-convertible twin
:class:`systems.dob.DobControllerT` with ``feedthrough=True``: tau(k) is computed from x(k) in the
same sample (the plant's ZOH holds it on [kT, (k+1)T), as in the simulation with the continuous
plant), the only controller state is the observer's ``b``.

Equilibrium of the loop: ``dx = 0`` and the ``b*`` for which the DOB outputs ``u0`` and
``b(k+1) = b*`` (:func:`observer_equilibrium`; ``b* = 0`` when the models coincide, else the
observer holds the constant lumped disturbance ``G - G_hat`` + the ZOH mismatch). The feedback
``K1 xi_e + K2 F_hat`` there must be inside the linear region of ``sat`` (checked and reported), so
the Jacobian is the unsaturated vertex ``D = I``.

Why not ``Linearize`` of the closed-loop diagram directly (measured on drake 1.51.1, docs/theory.md §8 made
precise): ``Linearize`` accepts only systems that are stateless, purely continuous, or *one* discrete
state group with one periodic update (``IsDifferenceEquationSystem``). A diagram of a discrete
plant and a discrete controller has two groups even with the same period, and Drake then *aborts
the process* (a ``DRAKE_DEMAND``, no exception); so does a mixed continuous/discrete diagram.
:func:`check_linearizable` detects these cases and raises :class:`NotLinearizableError` before
Drake is called; :class:`FlattenedDiscreteSystem` is a scalar-convertible adapter whose single
discrete group is the concatenation of every group of a wrapped input-free discrete diagram, whose
update is the wrapped diagram's ``EvalUniquePeriodicDiscreteUpdate``. ``Linearize`` of the adapter
is the linearisation of the closed-loop diagram, with Drake's AutoDiff through every block
(``LinearSystem``, ``Adder``, sources, ``DobControllerT``, the converted ``MultibodyPlant`` of
``G_hat``).

Comparison with the LMI design. The unsaturated vertex closed loop of eq. (59)-(60) in
``(xi_e, w~)`` is ``As = [[Phi + Gamma K1, Gamma K2 Uf], [0, Wf + K3 Uf]]``. In the loop's
coordinates ``(dx, b)`` with ``w_hat = b - K3 dx`` (and w = 0) it is similar to the Drake matrix
whenever the plant's ZOH is exactly ``(Phi, Gamma)`` and ``G`` and ``G_hat`` cancel exactly. That
holds for the *horizontal* arm (gravity along -z: no gravity torque) with the nominal parameters at
the design point: the eigenvalues agree to round-off. With in-plane gravity they do *not* cancel
exactly even when the models coincide: ``tau(k) = u(k) + G_hat(q(k))`` is held over the sample
while the gravity torque ``G(q(t))`` varies inside it, so the sampled loop keeps an
``O(T^2 M^-1 dG/dq)`` residual (a part of the lumped disturbance F that the nominal ZOH model
ignores); reported as the "coinciding, in-plane gravity" case. Model error (true arm: link-2 mass
and inertia +20 %, the scenario default) shifts the eigenvalues further.

:func:`predicted_closed_loop` gives the closed-loop matrix in ``(dx, b)`` analytically for any
plant ZOH ``(Ad, Bd)`` and gravity gradient; Drake's matrix must equal it in every case.
:func:`finite_difference_jacobian` differentiates ``EvalUniquePeriodicDiscreteUpdate`` by central
differences: it needs no AutoDiff, so it also checks the plain-Python :class:`DobController`
(held outputs: one-sample delay, 18 states) against the twin.

Final operating point: the Q-learner converges to the discounted LQR impedance (docs/theory.md §4); its
steady state on axis i is ``x_i* = -Be L2 sigma_i / (1 - Ae + Be L1)`` (``fe = -L [x; sigma]``,
``x+ = Ae x + Be fe``), about 0.96 sigma with the defaults, at the environment parameters of the
last sample of the scenario; ``q_final = IK(p_rest + x*)`` on the elbow branch of q(0)
(:func:`final_operating_point`).
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import DiagramBuilder, LeafSystem_, OutputPortSelection
from pydrake.systems.primitives import Adder, ConstantVectorSource, Linearize
from pydrake.systems.scalar_conversion import TemplateSystem

from systems.arm import ArmParameters, build_arm_plant, inverse_kinematics_2link
from systems.lmi import spectral_radius  # noqa: F401  (re-exported: one home, systems/lmi.py)
from systems.validation import require_finite, require_positive
from diagrams.wiring.full import design_controller
from diagrams.config import ScenarioConfig
from systems.dob import DobController, DobControllerT, DobLaw
from systems.environment import discrete_matrices
from systems.nominal_model import nominal_model_from_arm
from systems.qlearning import augmented_system, augmented_weights, discounted_lqr_gain

__all__ = [
    "NotLinearizableError",
    "check_linearizable",
    "linearize",
    "FlattenedDiscreteSystem",
    "FlattenedDiscreteSystem_",
    "flat_discrete_state",
    "set_flat_discrete_state",
    "finite_difference_jacobian",
    "plant_linearization",
    "gravity_gradient",
    "nominal_gravity_gradient",
    "gravity_torque",
    "vertex_closed_loop",
    "predicted_closed_loop",
    "observer_equilibrium",
    "ClosedLoop",
    "build_closed_loop",
    "linearize_closed_loop",
    "final_operating_point",
    "match_eigenvalues",
    "spectral_radius",
    "analyze",
    "write_report",
    "plot_eigenvalues",
]


# ----------------------------------------------------------------------------------------------
# guarded Linearize
# ----------------------------------------------------------------------------------------------
class NotLinearizableError(ValueError):
    """Drake's ``Linearize`` cannot handle this system/context (it would abort the process)."""


def check_linearizable(system, context) -> str:
    """Classify ``system`` for ``Linearize``: ``"stateless"``, ``"continuous"`` or ``"discrete"``.

    Raises :class:`NotLinearizableError` (naming the counts) for what Drake 1.51 cannot linearise
    and would abort on (``DRAKE_DEMAND``): mixed continuous and discrete state, more than one
    discrete state group (even with one period), several periodic timings, abstract state.
    """
    system.ValidateContext(context)
    n_continuous = context.num_continuous_states()
    n_groups = context.num_discrete_state_groups()
    n_abstract = context.num_abstract_states()
    timing = system.GetUniquePeriodicDiscreteUpdateAttribute()
    timing_text = ("no unique periodic discrete update" if timing is None else
                   f"unique period {timing.period_sec():g} s, offset {timing.offset_sec():g} s")
    summary = (f"{system.get_name() or type(system).__name__!r} has {n_continuous} continuous states, "
               f"{n_groups} discrete state groups, {n_abstract} abstract states ({timing_text})")
    if n_abstract:
        raise NotLinearizableError(f"cannot linearise: {summary}; abstract state is not supported")
    if n_continuous == 0 and n_groups == 0:
        return "stateless"
    if n_continuous and n_groups:
        raise NotLinearizableError(
            f"cannot linearise a mixed continuous/discrete system: {summary}. Drake's Linearize would "
            "abort the process. Linearise a discrete-time loop instead (DiscreteTimeApproximation of the "
            "plant, or a discrete plant) or use finite_difference_jacobian (docs/theory.md §8).")
    if n_continuous:
        return "continuous"
    is_difference, _ = system.IsDifferenceEquationSystem()
    if not is_difference:
        if timing is None:
            reason = "its discrete updates do not share one periodic timing (or are not periodic)"
        elif timing.offset_sec() != 0.0:
            reason = "its periodic update has a nonzero offset"
        else:
            reason = "Linearize needs exactly one discrete state group"
        raise NotLinearizableError(
            f"cannot linearise: {summary}; {reason}. Drake's Linearize would abort the process. Wrap an "
            "input-free discrete diagram in FlattenedDiscreteSystem (one group) or use "
            "finite_difference_jacobian.")
    return "discrete"


def linearize(system, context, input_port_index=None, output_port_index=None,
              equilibrium_check_tolerance: float = 1e-6):
    """Drake ``Linearize`` after :func:`check_linearizable` (raises instead of aborting).

    ``input_port_index`` / ``output_port_index`` default to no input / no output port.
    """
    from pydrake.systems.framework import InputPortSelection

    check_linearizable(system, context)
    try:
        return Linearize(system, context,
                         input_port_index=InputPortSelection.kNoInput if input_port_index is None else input_port_index,
                         output_port_index=OutputPortSelection.kNoOutput if output_port_index is None
                         else output_port_index,
                         equilibrium_check_tolerance=equilibrium_check_tolerance)
    except RuntimeError as error:
        if "scalar conversion" in str(error):
            raise NotLinearizableError(
                f"cannot linearise {system.get_name()!r}: a block does not support AutoDiff ({error}). Plain "
                "Python LeafSystems cannot be converted (docs/theory.md §8): use the @TemplateSystem twin (e.g. "
                "systems.dob.DobControllerT) or finite_difference_jacobian.") from error
        raise


# ----------------------------------------------------------------------------------------------
# one-group adapter and finite differences
# ----------------------------------------------------------------------------------------------
def _group_sizes(context) -> list[int]:
    return [context.get_discrete_state(i).size() for i in range(context.num_discrete_state_groups())]


def flat_discrete_state(context) -> np.ndarray:
    """All discrete groups of ``context`` concatenated (group order)."""
    groups = [np.asarray(context.get_discrete_state(i).CopyToVector())
              for i in range(context.num_discrete_state_groups())]
    return np.concatenate(groups) if groups else np.zeros(0)


def set_flat_discrete_state(context, x) -> None:
    """Inverse of :func:`flat_discrete_state`."""
    x = np.asarray(x)
    sizes = _group_sizes(context)
    if x.shape != (sum(sizes),):
        raise ValueError(f"x must have shape ({sum(sizes)},) (all discrete groups), got shape {x.shape}")
    start = 0
    for index, size in enumerate(sizes):
        context.SetDiscreteState(index, x[start:start + size])
        start += size


def _flat_update(system, context) -> np.ndarray:
    values = system.EvalUniquePeriodicDiscreteUpdate(context)
    groups = [np.asarray(values.get_vector(i).CopyToVector()) for i in range(values.num_groups())]
    return np.concatenate(groups) if groups else np.zeros(0)


def _check_wrappable(system, context) -> None:
    if system.num_input_ports() != 0:
        raise ValueError(f"FlattenedDiscreteSystem wraps input-free diagrams, {system.get_name()!r} has "
                         f"{system.num_input_ports()} input ports")
    if context.num_continuous_states() or context.num_abstract_states():
        raise NotLinearizableError(
            f"FlattenedDiscreteSystem needs a purely discrete system, {system.get_name()!r} has "
            f"{context.num_continuous_states()} continuous and {context.num_abstract_states()} abstract states")
    timing = system.GetUniquePeriodicDiscreteUpdateAttribute()
    if timing is None or timing.offset_sec() != 0.0:
        raise NotLinearizableError(f"FlattenedDiscreteSystem needs one periodic discrete update with offset 0, "
                                   f"{system.get_name()!r} has none")


@TemplateSystem.define("FlattenedDiscreteSystem_")
def FlattenedDiscreteSystem_(T):

    class Impl(LeafSystem_[T]):
        """One discrete group = all groups of a wrapped input-free discrete ``System_[T]``.

        Update: the wrapped system's ``EvalUniquePeriodicDiscreteUpdate`` (evaluated in a scratch
        context owned by this adapter). Output port ``state``: the flat state. Scalar conversion
        converts the wrapped system (``ToScalarType``), so ``Linearize`` works when every block of the
        wrapped diagram supports AutoDiff.
        """

        def _construct(self, system, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self._inner = system
            self._scratch = system.CreateDefaultContext()
            _check_wrappable(system, self._scratch)
            timing = system.GetUniquePeriodicDiscreteUpdateAttribute()
            self.period = timing.period_sec()
            self.sizes = _group_sizes(self._scratch)
            x0 = flat_discrete_state(self._scratch)
            index = self.DeclareDiscreteState(x0)
            self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
            self.DeclareStateOutputPort("state", index)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._inner.ToScalarType[T](), converter=converter)

        @property
        def inner(self):
            return self._inner

        def _update(self, context, discrete_state):
            scratch = self._scratch
            scratch.SetTime(context.get_time())
            set_flat_discrete_state(scratch, context.get_discrete_state(0).CopyToVector())
            discrete_state.set_value(0, _flat_update(self._inner, scratch))

    return Impl


FlattenedDiscreteSystem = FlattenedDiscreteSystem_[None]


def finite_difference_jacobian(system, context, step: float = 1e-6) -> np.ndarray:
    """d x(k+1) / d x(k) of ``system`` (all discrete groups flattened) by central differences of
    ``EvalUniquePeriodicDiscreteUpdate`` at the state in ``context`` (restored afterwards)."""
    require_positive("step", step)
    if system.GetUniquePeriodicDiscreteUpdateAttribute() is None:
        raise NotLinearizableError(f"{system.get_name()!r} has no unique periodic discrete update to differentiate")
    if context.num_continuous_states():
        raise NotLinearizableError(f"{system.get_name()!r} has {context.num_continuous_states()} continuous states; "
                                   "finite differences of the discrete update need a purely discrete system")
    x0 = flat_discrete_state(context).astype(float)
    N = x0.size
    J = np.zeros((N, N))
    try:
        for i in range(N):
            e = np.zeros(N)
            e[i] = step
            set_flat_discrete_state(context, x0 + e)
            plus = _flat_update(system, context).astype(float)
            set_flat_discrete_state(context, x0 - e)
            minus = _flat_update(system, context).astype(float)
            J[:, i] = (plus - minus) / (2.0 * step)
    finally:
        set_flat_discrete_state(context, x0)
    return J


# ----------------------------------------------------------------------------------------------
# plant
# ----------------------------------------------------------------------------------------------
def _q(params: ArmParameters, q) -> np.ndarray:
    q = require_finite("q", q)
    if q.shape != (params.n_joints,):
        raise ValueError(f"q must have shape ({params.n_joints},), got shape {q.shape}")
    return q


def gravity_torque(params: ArmParameters, q) -> np.ndarray:
    """Spong's G(q) = -CalcGravityGeneralizedForces of the arm built from ``params``."""
    plant = build_arm_plant(params)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, _q(params, q))
    return -np.asarray(plant.CalcGravityGeneralizedForces(context), dtype=float)


def plant_linearization(params: ArmParameters, q):
    """Drake ``Linearize`` of the continuous arm (gravity from ``params``) at (q, v = 0, u0 = G(q)).

    Returns ``(linear_system, u0)``: the continuous ``LinearSystem`` (input = actuation deviation,
    output = the state deviation, C = I, D = 0) and the equilibrium torque.
    """
    if not isinstance(params, ArmParameters):
        raise TypeError(f"params must be an ArmParameters, got {type(params).__name__}")
    q = _q(params, q)
    plant = build_arm_plant(params)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    plant.SetVelocities(context, np.zeros(plant.num_velocities()))
    u0 = -np.asarray(plant.CalcGravityGeneralizedForces(context), dtype=float)
    plant.get_actuation_input_port().FixValue(context, u0)
    plant.get_applied_generalized_force_input_port().FixValue(context, np.zeros(plant.num_velocities()))
    linear = linearize(plant, context, input_port_index=plant.get_actuation_input_port().get_index(),
                       output_port_index=plant.get_state_output_port().get_index())
    return linear, u0


def gravity_gradient(params: ArmParameters, q) -> np.ndarray:
    """dG/dq (n, n) at q of the arm built from ``params`` (G = -CalcGravityGeneralizedForces),
    by automatic differentiation of Drake's plant."""
    from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff

    plant = build_arm_plant(params).ToAutoDiffXd()
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, InitializeAutoDiff(_q(params, q)).reshape(-1))
    return -ExtractGradient(plant.CalcGravityGeneralizedForces(context))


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


def nominal_gravity_gradient(model, q) -> np.ndarray:
    """dG_hat/dq at q of the controller's model (Drake AutoDiff of its plant; zero for a constant G_hat)."""
    n = model.n_joints
    if model.params is None:
        return np.zeros((n, n))
    return gravity_gradient(model.params, q)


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
    """Discrete closed loop of the ZOH-linearised plant and the DOB at ``q_op`` (see module doc).

    ``controller``: ``"template"`` (:class:`DobControllerT`, AutoDiff-capable; ``feedthrough``
    selects the no-delay form) or ``"python"`` (the plain :class:`DobController`: held outputs,
    finite differences only). The context is set at the equilibrium.
    """
    from pydrake.systems.analysis import DiscreteTimeApproximation

    if controller not in ("template", "python"):
        raise ValueError(f"controller must be 'template' or 'python', got {controller!r}")
    if controller == "python" and feedthrough:
        raise ValueError("the plain-Python DobController has held outputs only; use feedthrough=False")
    q_op = _q(plant_params, q_op)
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
        updated = _flat_update(diagram, context)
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


def final_operating_point(config, k: int | None = None) -> tuple[np.ndarray, dict]:
    """q at the learned set point (module doc): IK(p_rest + x*), x* the LQR-impedance steady state at
    the environment parameters of sample ``k`` (default: the last sample of the scenario)."""
    k = config.n_steps if k is None else int(k)
    n_axes = config.exosystem.n_axes
    Ce, Ke = config.environment.profile()(k, n_axes)
    Wd, Ud = config.exosystem.Wd_matrix, config.exosystem.Ud_matrix
    Sbar, Rbar = augmented_weights(config.learner.S, config.learner.R, Ud)
    sigma = np.array(config.exosystem.sigma0, dtype=float)
    x_star = np.zeros(n_axes)
    for axis in range(n_axes):
        Ae, Be = discrete_matrices(Ce[axis], Ke[axis], config.T)
        A, B = augmented_system(Ae, Be, Wd)
        L, _ = discounted_lqr_gain(A, B, Sbar, Rbar, config.learner.gamma)
        L = np.asarray(L, dtype=float).reshape(-1)
        if not np.allclose(Wd, np.eye(Wd.shape[0])):
            raise ValueError("final_operating_point needs a constant set point (Wd = I)")
        # x = Ae x - Be (L_x x + L_s sigma)  =>  x* = -Be L_s sigma / (1 - Ae + Be L_x)
        x_star[axis] = float(-Be * (L[1:] @ sigma[axis]) / (1.0 - Ae + Be * L[0]))
    p_rest = np.asarray(config.p_rest, dtype=float)
    target = p_rest + x_star
    nominal = config.nominal_arm
    q0 = np.asarray(nominal.q0, dtype=float)
    q = inverse_kinematics_2link(target, nominal.lengths, elbow_sign=float(np.sign(q0[1]) or 1.0), q1_near=q0[0])
    info = {"k": k, "x_star_m": x_star.tolist(), "x_star_over_sigma": (x_star / sigma[:, 0]).tolist(),
            "target_m": target.tolist(), "q_final_rad": np.asarray(q).tolist()}
    return np.asarray(q, dtype=float), info


# ----------------------------------------------------------------------------------------------
# the analysis behind scripts/linearize.py
# ----------------------------------------------------------------------------------------------
def _eig_record(eigs, reference=None) -> dict:
    eigs = np.asarray(eigs, dtype=complex)
    order = np.lexsort((eigs.imag, -np.abs(eigs)))
    eigs = eigs[order]
    record = {"eigenvalues": [[float(e.real), float(e.imag)] for e in eigs],
              "spectral_radius": float(np.max(np.abs(eigs)))}
    if reference is not None:
        record["max_eig_difference_vs_lmi_vertex"] = match_eigenvalues(eigs, reference)[0]
    return record


def _closed_loop_case(model, design, plant_params, q_op, reference_eigs, fd_step=1e-6) -> tuple[dict, np.ndarray]:
    loop = build_closed_loop(model, design, plant_params, q_op, "template", feedthrough=True)
    A = linearize_closed_loop(loop)
    A_fd = finite_difference_jacobian(loop.diagram, loop.context, fd_step)
    gradient = nominal_gravity_gradient(model, q_op)
    A_pred = predicted_closed_loop(loop.Ad, loop.Bd, gradient, model, design)
    record = _eig_record(np.linalg.eigvals(A), reference_eigs)
    record.update({
        "finite_difference_max_error": float(np.max(np.abs(A - A_fd))),
        "analytic_prediction_max_error": float(np.max(np.abs(A - A_pred))),
        "linear_region": loop.linear_region,
        "feedback_at_equilibrium_Nm": loop.feedback_op.tolist(),
        "observer_equilibrium_b": loop.b_op.tolist(),
        "equilibrium_torque_Nm": loop.u0.tolist(),
    })
    return record, A


# Bounds [N m] of the linear analysis when neither the caller nor config.dob gives them: a
# configuration choice, not a measurement (the analysis needs a certified K1, not the scenario's
# calibrated one, which takes a full simulation; scripts/linearize.py --wbar/--dbar override it).
ANALYSIS_WBAR, ANALYSIS_DBAR = 1.0, 0.58


def analyze(config=None, wbar: float | None = None, dbar: float | None = None) -> dict:
    """Every case of the issue; returns the JSON-ready report (see scripts/linearize.py).

    ``wbar``/``dbar`` default to ``config.dob`` when given there, else :data:`ANALYSIS_WBAR` /
    :data:`ANALYSIS_DBAR` (the scenario's calibration run is a full simulation; the linear analysis
    only needs a certified K1).
    """
    start = time.perf_counter()
    config = ScenarioConfig() if config is None else config
    if wbar is None:
        wbar = config.dob.wbar if config.dob.wbar is not None else ANALYSIS_WBAR
    if dbar is None:
        dbar = config.dob.dbar if config.dob.dbar is not None else ANALYSIS_DBAR
    nominal, true_arm = config.nominal_arm, config.arm
    q0 = np.asarray(nominal.q0, dtype=float)
    q_final, final_info = final_operating_point(config)
    points = {"q0": q0, "final": q_final}
    report: dict = {"T": config.T, "wbar": wbar, "dbar": dbar, "final_operating_point": final_info,
                    "plant": {}, "cases": {}}
    # (a) the plant's linearisation (checked against the closed form in tests/test_linearization.py)
    for point, q in points.items():
        for label, params in (("nominal", nominal), ("true", true_arm)):
            linear, u0 = plant_linearization(params, q)
            n = params.n_joints
            report["plant"][f"{label}_at_{point}"] = {
                "q_rad": q.tolist(), "u0_Nm": u0.tolist(),
                "gravity_stiffness_eigenvalues": np.linalg.eigvals(-np.asarray(linear.A())[n:, :n]).real.tolist(),
            }
    # (b) closed loops; the controller designed at each point ("coinciding" cases) ...
    designs = {}
    for point, q in points.items():
        model = nominal_model_from_arm(nominal, config.T, q)
        design = design_controller(config, model, wbar, dbar)
        designs[point] = (model, design)
        As = vertex_closed_loop(design)
        lmi_eigs = np.linalg.eigvals(As)
        report["cases"][f"lmi_vertex_at_{point}"] = _eig_record(lmi_eigs) | {"design_point": point,
                                                                             "lam": design.lam,
                                                                             "bound_rad": design.bound}
        # horizontal twin of the nominal arm: same (Phi, Gamma) (gravity is removed from them anyway),
        # G_hat = G = 0 in the plane, so the loop must reproduce As exactly
        model_h = nominal_model_from_arm(nominal.horizontal(), config.T, q)
        if np.max(np.abs(model_h.Phi - model.Phi)) > 1e-12 or np.max(np.abs(model_h.Gamma - model.Gamma)) > 1e-12:
            raise AssertionError("the horizontal nominal model must have the same Phi, Gamma")  # pragma: no cover
        cases = (("coinciding_horizontal", model_h, nominal.horizontal()), ("coinciding_gravity", model, nominal),
                 ("model_error", model, true_arm))
        for label, case_model, params in cases:
            record, _ = _closed_loop_case(case_model, design, params, q, lmi_eigs)
            report["cases"][f"drake_{label}_at_{point}"] = record | {"design_point": point, "plant": label}
    # ... and the deployed controller (designed at q0, as in the scenario) at the final point
    model0, design0 = designs["q0"]
    lmi0 = np.linalg.eigvals(vertex_closed_loop(design0))
    record, _ = _closed_loop_case(model0, design0, true_arm, q_final, lmi0)
    report["cases"]["drake_model_error_deployed_at_final"] = record | {"design_point": "q0", "plant": "model_error"}
    # plain-Python DobController (held outputs, one-sample delay): finite differences vs the twin
    held_py = build_closed_loop(model0, design0, true_arm, q0, "python", feedthrough=False)
    held_t = build_closed_loop(model0, design0, true_arm, q0, "template", feedthrough=False)
    A_held = linearize_closed_loop(held_t)
    A_fd = finite_difference_jacobian(held_py.diagram, held_py.context)
    report["cases"]["held_outputs_model_error_at_q0"] = _eig_record(np.linalg.eigvals(A_held), None) | {
        "note": "DobController with held outputs on a plant sampled at the same instants (one-sample delay); "
                "Linearize of the twin vs finite differences of the plain-Python DobController",
        "finite_difference_max_error": float(np.max(np.abs(A_held - A_fd))),
        "state_size": int(A_held.shape[0]),
    }
    # shifts under model error
    shifts = {}
    for point in points:
        base = np.array([complex(*e) for e in report["cases"][f"drake_coinciding_horizontal_at_{point}"]["eigenvalues"]])
        for label in ("coinciding_gravity", "model_error"):
            other = np.array([complex(*e) for e in report["cases"][f"drake_{label}_at_{point}"]["eigenvalues"]])
            shifts[f"{label}_at_{point}"] = match_eigenvalues(base, other)[0]
    report["eigenvalue_shift_vs_coinciding"] = shifts
    report["wall_s"] = time.perf_counter() - start
    return report


def write_report(report: dict, path) -> None:
    with open(path, "w", encoding="utf-8") as handle:
        json.dump(report, handle, indent=2, default=float)


PLOT_CASES = (
    ("lmi_vertex", "LMI vertex D = I", "o", 90),
    ("drake_coinciding_horizontal", "Drake, coinciding (horizontal)", "x", 60),
    ("drake_coinciding_gravity", "Drake, coinciding (in-plane gravity)", "+", 80),
    ("drake_model_error", "Drake, model error (+20 % link 2)", "^", 40),
)


def plot_eigenvalues(report: dict, path) -> None:
    """Unit circle and the eigenvalues of each case, one panel per operating point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5))
    theta = np.linspace(0, 2 * np.pi, 400)
    for ax, point in zip(axes, ("q0", "final")):
        ax.plot(np.cos(theta), np.sin(theta), "k-", lw=0.8, label="unit circle")
        for key, label, marker, size in PLOT_CASES:
            case = report["cases"].get(f"{key}_at_{point}")
            if case is None:
                continue
            eigs = np.array(case["eigenvalues"])
            ax.scatter(eigs[:, 0], eigs[:, 1], marker=marker, s=size, label=f"{label} (rho {case['spectral_radius']:.4f})",
                       facecolors="none" if marker == "o" else None, edgecolors="C0" if marker == "o" else None)
        deployed = report["cases"].get(f"drake_model_error_deployed_at_{point}")
        if deployed is not None:
            eigs = np.array(deployed["eigenvalues"])
            ax.scatter(eigs[:, 0], eigs[:, 1], marker="s", s=30, facecolors="none", edgecolors="C3",
                       label=f"Drake, deployed q0 design (rho {deployed['spectral_radius']:.4f})")
        ax.set_aspect("equal")
        ax.set_xlim(-1.1, 1.1)
        ax.set_ylim(-1.1, 1.1)
        ax.axhline(0, color="0.8", lw=0.5)
        ax.axvline(0, color="0.8", lw=0.5)
        ax.set_title(f"closed-loop eigenvalues at {'q(0)' if point == 'q0' else 'the final operating point'}")
        ax.set_xlabel("Re")
        ax.set_ylabel("Im")
        ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)

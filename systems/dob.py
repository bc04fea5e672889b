"""Joint-space controller blocks: the bounded DOB controller of eqs. (52)-(56) and the PD baseline, as Drake systems.

The per-sample math (model, eq. 53 control law, eq. 56 observer, the sign convention of the
environment torque) is :mod:`systems.dob_law` (plain numpy); the blocks here own only ports,
state and events, and call :meth:`systems.dob_law.DobLaw.evaluate`.

Contents
--------
- :data:`DobControllerT` (``DobControllerT_[T]``) -- the one DOB block: a ``@TemplateSystem``
  (float / AutoDiffXd / Expression) wrapping :meth:`DobLaw.evaluate`, period ``T``; held outputs or
  an optional direct-feedthrough form for Drake's ``Linearize`` (see ``diagrams/analysis/linearization.py``).
- :class:`DobController` -- its float instantiation with a float gravity callable (what the
  diagrams run; not scalar-convertible, since a Python callable cannot be converted).
- :class:`PdGravityController` -- PD + nominal gravity baseline with the same ports.
- re-exported from :mod:`systems.dob_law`: :class:`DobGains`, :class:`DobLaw`, :class:`DobStep`,
  :func:`saturate`, ``GravityTorque``.

The ports and held states of every joint controller are declared once (:func:`_declare_inputs`,
:func:`_declare_held`) and stored once per update (:func:`_store_held`).

Timing of the Drake blocks: one periodic discrete update at ``t = kT`` (offset 0) reads the plant
state, the references q_bar_r(k), q_bar_r(k+1) and the interaction torque at ``kT``; it stores the
torque tau(k) in a discrete state that is published with ``DeclareStateOutputPort``, so the plant
sees a zero-order hold on ``[kT, (k+1)T)`` and there is no algebraic loop through the controller.
The logged internals (F_hat(k), saturation flags, xi_e(k)) are held states of the same sample.
"""
from __future__ import annotations

import numpy as np
from pydrake.math import max as generic_max, min as generic_min
from pydrake.symbolic import if_then_else
from pydrake.systems.framework import BasicVector_, Context, DiscreteValues, LeafSystem, LeafSystem_
from pydrake.systems.scalar_conversion import SystemScalarConverter, TemplateSystem

from systems.arm import ArmParameters, PlantScratch, build_arm_plant
from systems.dob_law import (DobGains, DobLaw, DobStep, GravityTorque, check_gravity_torque, saturate,
                             tau_max_vector)
from systems.validation import require_finite, require_positive, require_shape

__all__ = ["DobControllerT_", "DobControllerT", "DobController", "PdGravityController", "HELD_OUTPUTS",
           "DobGains", "DobLaw", "DobStep", "GravityTorque", "saturate"]


# ----------------------------------------------------------------------------------------------
# Drake blocks: the declarations every joint controller shares
# ----------------------------------------------------------------------------------------------
HELD_OUTPUTS = ("torque", "disturbance_estimate", "saturation_active", "tracking_error")


def _scalar_array(T, values) -> np.ndarray:
    """``values`` (floats) as a vector of scalar type ``T`` (float array for T = float)."""
    values = np.asarray(values, dtype=float).reshape(-1)
    if T is float:
        return values.copy()
    return np.array([T(float(v)) for v in values], dtype=object)


def _declare_inputs(system, n: int) -> None:
    """Inputs of a joint controller: ``state`` [q; v] (2n), ``reference`` q_bar_r(k) (2n),
    ``next_reference`` q_bar_r(k+1) (2n), ``interaction_torque`` J^T fe (n); kept as attributes."""
    system._state_in = system.DeclareVectorInputPort("state", 2 * n)
    system._reference_in = system.DeclareVectorInputPort("reference", 2 * n)
    system._next_reference_in = system.DeclareVectorInputPort("next_reference", 2 * n)
    system._interaction_in = system.DeclareVectorInputPort("interaction_torque", n)


def _initial_values(n: int, observer_size: int, b0, initial_torque) -> tuple[np.ndarray, np.ndarray]:
    """Checked (initial torque (n,), b0 (observer_size,)); defaults 0; b0 is ignored without observer."""
    torque0 = require_shape("initial_torque", np.zeros(n) if initial_torque is None else initial_torque, (n,))
    if observer_size == 0:
        return torque0, np.zeros(0)
    return torque0, require_shape("b0", np.zeros(observer_size) if b0 is None else b0, (observer_size,))


def _declare_observer(system, T, b0: np.ndarray):
    """The observer's ``b`` as a discrete state group of scalar type T, or None when it is empty."""
    return system.DeclareDiscreteState(_scalar_array(T, b0)) if b0.size else None


def _declare_held(system, T, n: int, period: float, b0: np.ndarray, torque0: np.ndarray, update) -> None:
    """Held outputs (see module doc for timing): discrete state groups 0 torque (initially
    ``torque0``), 1 F_hat, 2 saturation flags, 3 xi_e (initially 0), 4 the observer's b (if any), one
    periodic ``update`` (period ``period`` [s], offset 0), state output ports :data:`HELD_OUTPUTS`.
    Sets ``system._held`` (the four group indices) and ``system._b_index`` (or None)."""
    system._held = [system.DeclareDiscreteState(_scalar_array(T, torque0)), system.DeclareDiscreteState(2 * n),
                    system.DeclareDiscreteState(n), system.DeclareDiscreteState(2 * n)]
    system._b_index = _declare_observer(system, T, b0)
    system.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, update)
    for name, index in zip(HELD_OUTPUTS, system._held):
        system.DeclareStateOutputPort(name, index)


def _store_held(system, discrete_state: DiscreteValues, values) -> None:
    """Store (torque, F_hat, flags, xi_e, b_next) of one sample in the held groups (and b)."""
    for index, value in zip(system._held, values[:4]):
        discrete_state.set_value(index, value)
    if system._b_index is not None:
        discrete_state.set_value(system._b_index, values[4])


def _observer_state(system, context) -> np.ndarray:
    """b(k) of eq. (56) in ``context`` (the system's own); empty when there is none."""
    if system._b_index is None:
        return np.zeros(0)
    return np.asarray(context.get_discrete_state(system._b_index).CopyToVector())


def _law_inputs(system, context) -> np.ndarray:
    """``z = [q_bar; q_bar_r(k); q_bar_r(k+1); interaction_torque; b]`` of :meth:`DobLaw.evaluate`."""
    parts = [system._state_in.Eval(context), system._reference_in.Eval(context),
             system._next_reference_in.Eval(context), system._interaction_in.Eval(context)]
    if system._b_index is not None:
        b = context.get_discrete_state(system._b_index)
        parts.append(b.value() if system._scalar is float else b.CopyToVector())   # object arrays are copied
    return np.concatenate(parts)


class PdGravityController(LeafSystem):
    """Baseline: discrete PD + nominal gravity + interaction feed-forward, same ports as DobController.

    At each sample k (period T, zero-order hold)::

        e = q_r - q,  edot = qdot_r - v
        tau(k) = sat(Kp e + Kd edot) + G_hat(q) + tau_e_paper,   tau_e_paper = -interaction_torque

    i.e. the same feed-forward of the measured environment torque as eq. (53) (so the comparison
    with the DOB isolates the observer and the model-based feedback); ``compensate_interaction=False``
    drops it. ``sat`` is applied only when ``tau_max`` is given (default: unsaturated, flags 0). Kp,
    Kd are per-joint (diagonal) gains, default Kp = [80, 25], Kd = [3, 0.9] (docs/theory.md §6: stable when
    sampled at 100 Hz; [200, 100] / [10, 5] is not). ``next_reference`` is accepted and unused;
    ``disturbance_estimate`` is always 0; ``tracking_error`` is xi_e = q_bar - q_bar_r(k). Held
    outputs and state groups as in :func:`_declare_held` (no observer).
    """

    def __init__(self, gravity_torque: GravityTorque, T: float, Kp=(80.0, 25.0), Kd=(3.0, 0.9),
                 tau_max=None, compensate_interaction: bool = True, initial_torque=None):
        super().__init__()
        Kp = require_positive("Kp", Kp)
        if Kp.ndim != 1 or Kp.size < 1:
            raise ValueError(f"Kp must be a vector of per-joint gains (n,), got shape {Kp.shape}")
        n = self.n = Kp.size
        Kd = require_finite("Kd", Kd)
        if Kd.shape != (n,):
            raise ValueError(f"Kd must have shape ({n},) like Kp, got shape {Kd.shape}")
        if np.any(Kd < 0):
            raise ValueError(f"Kd must be >= 0, got {Kd}")
        self.Kp, self.Kd = Kp, Kd
        self.tau_max = None if tau_max is None else tau_max_vector(tau_max, n)
        self.gravity_torque = check_gravity_torque(gravity_torque, n)
        self.compensate_interaction = bool(compensate_interaction)
        self.T = float(require_shape("T", require_positive("T", T), ()))
        torque0, b0 = _initial_values(n, 0, None, initial_torque)
        _declare_inputs(self, n)
        _declare_held(self, float, n, self.T, b0, torque0, self._update)
        self._no_estimate = np.zeros(2 * n)   # the PD has no disturbance estimate
        self._no_flags = np.zeros(n)

    def _compute(self, context: Context) -> tuple:
        """(torque, F_hat = 0, flags, xi_e, None) of the sample at the context's time."""
        n = self.n
        q_bar = self._state_in.Eval(context)
        xi_e = q_bar - self._reference_in.Eval(context)
        feedback = -(self.Kp * xi_e[:n] + self.Kd * xi_e[n:])
        if self.tau_max is not None:
            feedback, active = saturate(feedback, self.tau_max)
        else:
            active = self._no_flags
        torque = feedback + self.gravity_torque(q_bar[:n])
        if self.compensate_interaction:
            torque = torque - self._interaction_in.Eval(context)
        return torque, self._no_estimate, active, xi_e, None

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        _store_held(self, discrete_state, self._compute(context))

    def observer_state(self, context: Context) -> np.ndarray:
        """Empty: the PD has no observer."""
        return _observer_state(self, context)


# ----------------------------------------------------------------------------------------------
# The DOB block: one scalar-convertible template (float, AutoDiffXd, Expression)
# ----------------------------------------------------------------------------------------------
def _generic_saturate(T, value, limit: np.ndarray):
    """Eq. (52) for scalar type T: (clipped, 0/1 flags), with the flags of the same scalar type.

    ``pydrake.math.min/max`` are overloaded for float, AutoDiffXd and Expression (derivative 1 inside
    the linear region, 0 outside: Linearize gives the unsaturated vertex D = I or a saturated one).
    """
    if T is float:
        return saturate(np.asarray(value, dtype=float), limit)
    clipped = np.array([generic_min(generic_max(v, T(-float(l))), T(float(l))) for v, l in zip(value, limit)],
                       dtype=object)
    if T.__name__ == "AutoDiffXd":
        flags = [T(1.0 if abs(v.value()) > float(l) else 0.0) for v, l in zip(value, limit)]
    else:  # symbolic Expression
        flags = [if_then_else(abs(v) > float(l), T(1.0), T(0.0)) for v, l in zip(value, limit)]
    return clipped, np.array(flags, dtype=object)


def _plant_gravity(T, params: ArmParameters, n: int):
    """(float, T-generic) callables G_hat(q) = -CalcGravityGeneralizedForces of the nominal plant built
    from ``params`` (exactly :meth:`NominalModel.gravity_torque`), the plant converted to T
    (``ToAutoDiffXd`` / ``ToSymbolic``) and evaluated in a scratch context per thread
    (:class:`systems.arm.PlantScratch`)."""
    if params.n_joints != n:
        raise ValueError(f"gravity must describe {n} joints, got an ArmParameters with {params.n_joints}")
    plant_float = build_arm_plant(params)
    scratch_float = PlantScratch(plant_float)

    def float_gravity(q):
        context = scratch_float.context()
        plant_float.SetPositions(context, np.asarray(q, dtype=float))
        return -np.asarray(plant_float.CalcGravityGeneralizedForces(context), dtype=float)

    if T is float:
        return float_gravity, float_gravity
    plant_T = plant_float.ToAutoDiffXd() if T.__name__ == "AutoDiffXd" else plant_float.ToSymbolic()
    scratch_T = PlantScratch(plant_T)

    def generic_gravity(q):
        context = scratch_T.context()
        plant_T.SetPositions(context, np.asarray(q, dtype=object))
        return -np.asarray(plant_T.CalcGravityGeneralizedForces(context))

    return float_gravity, generic_gravity


def _make_gravity(T, gravity, n: int):
    """(float callable for validation, T-generic callable) for ``G_hat(q)``.

    ``gravity``: ``ArmParameters`` (:func:`_plant_gravity`), an (n,) constant (paper preset), None
    (zero), or, for T = float only, a callable q -> G_hat(q) (checked as ``gravity_torque``).
    """
    if isinstance(gravity, ArmParameters):
        return _plant_gravity(T, gravity, n)
    if callable(gravity):
        if T is not float:
            raise TypeError("a gravity callable cannot be converted to a scalar type; pass ArmParameters or a "
                            "constant (DobControllerT.from_design does)")
        gravity = check_gravity_torque(gravity, n)
        return gravity, gravity
    constant = np.zeros(n) if gravity is None else require_shape("gravity", gravity, (n,))
    constant_T = _scalar_array(T, constant)
    return (lambda q: constant.copy()), (lambda q: constant_T.copy())


def _declare_feedthrough(system, T, n: int, b0: np.ndarray) -> None:
    """Direct-feedthrough form: the observer's b is the only state (updated with period ``system.T``);
    the outputs :data:`HELD_OUTPUTS` are computed from the inputs of the same sample."""
    system._b_index = _declare_observer(system, T, b0)
    if system._b_index is not None:
        system.DeclarePeriodicDiscreteUpdateEvent(system.T, 0.0, system._update_feedthrough)
    sizes = (n, 2 * n, n, 2 * n)
    for slot, (name, size) in enumerate(zip(HELD_OUTPUTS, sizes)):
        system.DeclareVectorOutputPort(name, BasicVector_[T](size),
                                       lambda context, output, slot=slot: output.SetFromVector(
                                           system._compute(context)[slot]))


def _construct_dob(system, T, Phi, Gamma, K1, K2, K3, Wf, Uf, tau_max, gravity, period, use_observer=True,
                   b0=None, initial_torque=None, feedthrough=False) -> None:
    """Body of ``DobControllerT_[T]._construct`` (arguments: see :class:`DobController` and the template)."""
    Gamma_array = require_finite("Gamma", Gamma)
    if Gamma_array.ndim != 2 or Gamma_array.shape[0] != 2 * Gamma_array.shape[1]:
        raise ValueError(f"Gamma must have shape (2n, n) for n joints, got shape {Gamma_array.shape}")
    n = Gamma_array.shape[1]
    float_gravity, system._gravity = _make_gravity(T, gravity, n)
    law = DobLaw(Phi, Gamma, K1, K2, K3, Wf, Uf, tau_max, float_gravity, use_observer=use_observer)
    system.law, system.n, system._scalar = law, n, T
    system.T = float(require_shape("T", require_positive("T", period), ()))
    system.feedthrough = bool(feedthrough)
    system._args = (Phi, Gamma, K1, K2, K3, Wf, Uf, tau_max, gravity, period)
    system._kwargs = dict(use_observer=use_observer, b0=b0, initial_torque=initial_torque, feedthrough=feedthrough)
    torque0, b0 = _initial_values(n, law.m if law.use_observer else 0, b0, initial_torque)
    system._saturate = saturate if T is float else (lambda value, limit: _generic_saturate(T, value, limit))
    _declare_inputs(system, n)
    if system.feedthrough:
        _declare_feedthrough(system, T, n, b0)
    else:
        _declare_held(system, T, n, system.T, b0, torque0, system._update_held)


class _DobMethods:
    """The scalar-independent methods of ``DobControllerT_[T]`` (assigned in its class body)."""

    @classmethod
    def from_design(cls, design, nominal_model, T: float | None = None, use_observer: bool = True,
                    tau_max=None, **kwargs):  # noqa: N803 - T is the period, as in DobController
        """Build from a design (K1, K2, K3, Wf, Uf, tau_max; ``systems.lmi.DobDesign`` or any
        :class:`DobGains`) and a ``systems.nominal_model.NominalModel`` (Phi, Gamma, T; G_hat from
        ``nominal_model.params``, or its constant). ``T`` and ``tau_max`` default to the model's / design's."""
        gravity = nominal_model.params if nominal_model.params is not None else nominal_model.gravity_constant
        return cls(nominal_model.Phi, nominal_model.Gamma, design.K1, design.K2, design.K3, design.Wf,
                   design.Uf, design.tau_max if tau_max is None else tau_max, gravity,
                   nominal_model.T if T is None else T, use_observer=use_observer, **kwargs)

    @property
    def use_observer(self) -> bool:
        return self.law.use_observer

    def _compute(self, context) -> tuple:
        """(torque, F_hat, flags, xi_e, b_next) of the sample at the context's time (eq. 52, 53, 56)."""
        if self._scalar is float:
            return self.law.evaluate(_law_inputs(self, context), self._saturate, self._gravity)[:5]
        # numpy checks the FPU flags after object-array operations; Drake's AutoDiffXd / Expression
        # arithmetic can leave the "invalid" flag set without any NaN in the result (seen during the
        # symbolic feedthrough analysis), so silence only that check.
        with np.errstate(invalid="ignore"):
            return self.law.evaluate(_law_inputs(self, context), self._saturate, self._gravity)[:5]

    def _update_held(self, context, discrete_state) -> None:
        _store_held(self, discrete_state, self._compute(context))   # eq. (53), (56) held until (k+1)T

    def _update_feedthrough(self, context, discrete_state) -> None:
        discrete_state.set_value(self._b_index, self._compute(context)[4])

    def observer_state(self, context) -> np.ndarray:
        """b(k) in this system's ``context``; empty when there is none."""
        return _observer_state(self, context)


@TemplateSystem.define("DobControllerT_")
def DobControllerT_(T):
    class Impl(LeafSystem_[T]):
        """The bounded DOB joint controller, eq. (52), (53), (56) (:meth:`DobLaw.evaluate` on scalar type T).

        Ports: inputs ``state``, ``reference``, ``next_reference``, ``interaction_torque``; outputs
        ``torque``, ``disturbance_estimate``, ``saturation_active``, ``tracking_error``; one periodic
        update of period ``period`` [s] at offset 0. Arguments as :class:`DobController`, except:

        - ``gravity`` instead of a float callable: ``ArmParameters`` of the nominal arm (G_hat(q) from
          its plant, converted to the scalar type), an (n,) constant, or None (zero); a callable for
          T = float only (not convertible). :meth:`from_design` takes it from the ``NominalModel``.
        - ``feedthrough=False`` (default): held outputs (groups 0 torque, 1 F_hat, 2 flags, 3 xi_e,
          4 b): a plant sampled at the same instants sees tau(k-1), a one-sample delay (docs/theory.md
          §8). ``feedthrough=True``: the only state is the observer's ``b`` (none without observer) and
          the outputs are computed from the inputs of the same sample (direct feedthrough), so that a
          discrete plant ``x(k+1) = Ad x(k) + Bd tau(k)`` closes the loop of eq. (59)-(60) without delay.
        - the saturation flags are derivative-free 0/1 values of the scalar type.
        """

        def _construct(self, *args, converter=None, **kwargs):
            LeafSystem_[T].__init__(self, converter)
            _construct_dob(self, T, *args, **kwargs)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, *other._args, converter=converter, **other._kwargs)

        from_design = _DobMethods.__dict__["from_design"]
        use_observer = _DobMethods.use_observer
        _compute = _DobMethods._compute
        _update_held = _DobMethods._update_held
        _update_feedthrough = _DobMethods._update_feedthrough
        observer_state = _DobMethods.observer_state

    return Impl


DobControllerT = DobControllerT_[None]   # default instantiation (float)


class DobController(DobControllerT_[float]):
    """Bounded DOB joint controller, eq. (53) + (56) (docs/theory.md §6), as a discrete Drake block of
    period T: the float instantiation of :data:`DobControllerT_` with held outputs and a float
    ``gravity_torque(q) -> (n,)`` callable (not scalar-convertible).

    Ports as :func:`_declare_inputs` / :func:`_declare_held`. Discrete state: the held outputs (torque
    initially ``initial_torque`` (default 0), overwritten by the update at t = 0 before the plant
    integrates; F_hat, flags and xi_e initially 0) and the observer's ``b`` (dim m of w; initial
    ``b0``, default 0 so that w_hat(0) = -K3 xi_e(0)). ``use_observer=False``: no-DOB baseline
    (F_hat = 0, b not part of the state).
    """

    def __init__(self, Phi, Gamma, K1, K2, K3, Wf, Uf, tau_max, gravity_torque: GravityTorque, T: float,
                 use_observer: bool = True, b0=None, initial_torque=None):
        if not callable(gravity_torque):
            raise TypeError(f"gravity_torque must be a callable q -> G_hat(q), got {type(gravity_torque).__name__}")
        super().__init__(Phi, Gamma, K1, K2, K3, Wf, Uf, tau_max, gravity_torque, T, use_observer=use_observer,
                         b0=b0, initial_torque=initial_torque, converter=SystemScalarConverter())

    @classmethod
    def from_design(cls, design, nominal_model, T: float | None = None, use_observer: bool = True,
                    tau_max=None, **kwargs) -> "DobController":
        """Build from a ``systems.lmi.DobDesign`` (K1, K2, K3, Wf, Uf, tau_max) and a
        ``systems.nominal_model.NominalModel`` (Phi, Gamma, T, gravity_torque). ``T`` and
        ``tau_max`` default to the model's / design's."""
        return cls(nominal_model.Phi, nominal_model.Gamma, design.K1, design.K2, design.K3, design.Wf,
                   design.Uf, design.tau_max if tau_max is None else tau_max, nominal_model.gravity_torque,
                   nominal_model.T if T is None else T, use_observer=use_observer, **kwargs)

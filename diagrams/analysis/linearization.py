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

# The pieces, each in its home; every public name stays importable from here.
from diagrams.analysis.guarded_linearize import (FlattenedDiscreteSystem, FlattenedDiscreteSystem_, NotLinearizableError,
                                                 check_linearizable, finite_difference_jacobian, flat_discrete_state,
                                                 linearize, set_flat_discrete_state)
from diagrams.analysis.arm_linearization import (gravity_gradient, gravity_torque, nominal_gravity_gradient,
                                                 plant_linearization)
from diagrams.analysis.closed_loop import (ClosedLoop, build_closed_loop, linearize_closed_loop, match_eigenvalues,
                                           observer_equilibrium, predicted_closed_loop, vertex_closed_loop)
from diagrams.analysis.linearization_report import (ANALYSIS_DBAR, ANALYSIS_WBAR, analyze, final_operating_point,
                                                    plot_eigenvalues, write_report)
from systems.lmi import spectral_radius  # noqa: F401  (re-exported: one home, systems/lmi.py)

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
    "ANALYSIS_WBAR",
    "ANALYSIS_DBAR",
]

"""The arm's plant at an operating point: Drake ``Linearize`` at the equilibrium torque, G(q) and
dG/dq by Drake (AutoDiff); the closed form is the tests' oracle (``tests/reference_dynamics.py``;
the derivation: ``diagrams/analysis/linearization.py``, (a))."""
from __future__ import annotations

import numpy as np

from diagrams.analysis.guarded_linearize import linearize
from systems.arm import ArmParameters, build_arm_plant
from systems.validation import require_finite


def checked_positions(params: ArmParameters, q) -> np.ndarray:
    """``q`` as a finite float array of shape (n_joints,) of the arm of ``params`` (ValueError naming ``q``)."""
    q = require_finite("q", q)
    if q.shape != (params.n_joints,):
        raise ValueError(f"q must have shape ({params.n_joints},), got shape {q.shape}")
    return q


def gravity_torque(params: ArmParameters, q) -> np.ndarray:
    """Spong's G(q) = -CalcGravityGeneralizedForces of the arm built from ``params``."""
    plant = build_arm_plant(params)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, checked_positions(params, q))
    return -np.asarray(plant.CalcGravityGeneralizedForces(context), dtype=float)


def plant_linearization(params: ArmParameters, q):
    """Drake ``Linearize`` of the continuous arm (gravity from ``params``) at (q, v = 0, u0 = G(q)).

    Returns ``(linear_system, u0)``: the continuous ``LinearSystem`` (input = actuation deviation,
    output = the state deviation, C = I, D = 0) and the equilibrium torque.
    """
    if not isinstance(params, ArmParameters):
        raise TypeError(f"params must be an ArmParameters, got {type(params).__name__}")
    q = checked_positions(params, q)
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
    plant.SetPositions(context, InitializeAutoDiff(checked_positions(params, q)).reshape(-1))
    return -ExtractGradient(plant.CalcGravityGeneralizedForces(context))


def nominal_gravity_gradient(model, q) -> np.ndarray:
    """dG_hat/dq at q of the controller's model (Drake AutoDiff of its plant; zero for a constant G_hat)."""
    n = model.n_joints
    if model.params is None:
        return np.zeros((n, n))
    return gravity_gradient(model.params, q)

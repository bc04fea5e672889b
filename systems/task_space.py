"""Task-space pieces for any arm: joint reference by differential IK, and tau_e = J(q)^T fe in 3-D.

:class:`DifferentialIkReference` turns the environment coordinate ``x`` (3,) (the end effector's
displacement from the rest point ``p_rest``, docs/theory.md §1-2) into the joint reference, with the
orientation of the end effector held at its orientation at q0 (arms with >= 6 joints; position
only below) and, for redundant arms, a null-space pull towards the posture q0::

    q_r(k+1) = argmin |q - q_r(k)| s.t. p_ee(q) = p_rest + x(k+1), R_ee(q) = R_ee(q0)
               (Gauss-Newton from q_r(k) with Drake's spatial Jacobian, pseudo-inverse steps; the
               first step adds (I - J^+ J) k_null (q0 - q_r(k)))
    qdot_r(k)  = (q_r(k) - q_r(k-1)) / T       (backward difference, docs/theory.md §5)

Outputs ``reference`` q_bar_r(k) (a state) and ``next_reference`` q_bar_r(k+1) (direct
feedthrough from ``next_position``), as :class:`systems.reference.JointReference` for two links.
The discrete state is ``[q_r(k-1); q_r(k)]``; q_r(k) was solved at the previous tick from that
tick's ``next_position`` (equal to x(k) for the environment and the reference smoother, whose
``position`` output is their state).

:class:`PlantInteractionTorque` gives the controllers ``J_v(q)^T fe`` (translational Jacobian of
the end-effector origin, world frame); :class:`EndEffectorSpatialForce` applies fe to the plant.
"""
from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RotationMatrix
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from systems.arm import PlantScratch, UnreachableError
from systems.validation import require_positive, require_shape

__all__ = ["DifferentialIkReference", "PlantInteractionTorque", "EndEffectorSpatialForce"]


class _EndEffector:
    """Pose and Jacobians of one frame of a finalized plant, in a scratch context per thread
    (:class:`systems.arm.PlantScratch`: ``set(q)`` then a query, in the same thread)."""

    def __init__(self, plant, frame_name: str):
        self.plant = plant
        self._scratch = PlantScratch(plant)
        self.frame = plant.GetFrameByName(frame_name)
        self.world = plant.world_frame()
        self.n = plant.num_positions()
        self._origin = np.zeros(3)

    @property
    def context(self):
        return self._scratch.context()

    def set(self, q) -> None:
        self.plant.SetPositions(self.context, q)

    def pose(self):
        return self.frame.CalcPoseInWorld(self.context)

    def spatial_jacobian(self) -> np.ndarray:
        """(6, n) [angular; translational] velocity Jacobian of the frame origin, world frame."""
        return self.plant.CalcJacobianSpatialVelocity(self.context, JacobianWrtVariable.kV, self.frame,
                                                      self._origin, self.world, self.world)

    def translational_jacobian(self) -> np.ndarray:
        return self.plant.CalcJacobianTranslationalVelocity(self.context, JacobianWrtVariable.kV, self.frame,
                                                            self._origin, self.world, self.world)


class DifferentialIkReference(LeafSystem):
    """Joint reference of an n-joint arm from the 3-D environment position (module docstring).

    Args:
        plant: the controller's nominal plant (finalized; a private context is used).
        frame_name: end-effector frame.
        q0: (n,) posture [rad]; q_r(0) = q0, its end-effector orientation is held.
        p_rest: (3,) world position [m] of the environment rest point (x = 0).
        T: sample period [s].
        posture_gain: k_null in [0, 1] (fraction of the posture error removed per sample in the
            null space); 0 disables it.
        tolerance: task error [m, rad] at which Gauss-Newton stops; ``max_iterations`` per sample.

    Raises :class:`systems.arm.UnreachableError` naming the target and the time when it cannot be
    reached to 1e-6 (outside the workspace or at a singularity).
    """

    def __init__(self, plant, frame_name: str, q0, p_rest, T: float, posture_gain: float = 0.05,
                 tolerance: float = 1e-10, max_iterations: int = 20):
        super().__init__()
        self._ee = _EndEffector(plant, frame_name)
        n = self.n = self._ee.n
        self.q0 = require_shape("q0", q0, (n,)).astype(float).copy()
        self.p_rest = require_shape("p_rest", p_rest, (3,)).astype(float).copy()
        self.T = float(require_positive("T", T))
        if not 0.0 <= posture_gain <= 1.0:
            raise ValueError(f"posture_gain must be in [0, 1], got {posture_gain}")
        self.posture_gain = float(posture_gain)
        self.tolerance, self.max_iterations = float(tolerance), int(max_iterations)
        self.hold_orientation = n >= 6
        self._ee.set(self.q0)
        self.R_hold = self._ee.pose().rotation()
        self._state_index = self.DeclareDiscreteState(np.concatenate([self.q0, self.q0]))
        self._next_position = self.DeclareVectorInputPort("next_position", 3)
        self.DeclareVectorOutputPort("reference", 2 * n, self._calc_reference,
                                     prerequisites_of_calc={self.xd_ticket()})
        self._next_out = self.DeclareVectorOutputPort(
            "next_reference", 2 * n, self._calc_next_reference,
            prerequisites_of_calc={self.xd_ticket(), self._next_position.ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(self.T, 0.0, self._update)

    def _task_error(self, target: np.ndarray) -> np.ndarray:
        pose = self._ee.pose()
        position_error = target - pose.translation()
        if not self.hold_orientation:
            return position_error
        rotation = RotationMatrix(self.R_hold.matrix() @ pose.rotation().matrix().T).ToAngleAxis()
        return np.concatenate([rotation.angle() * rotation.axis(), position_error])

    def _jacobian(self) -> np.ndarray:
        return self._ee.spatial_jacobian() if self.hold_orientation else self._ee.translational_jacobian()

    def solve(self, x, seed, time: float | None = None) -> np.ndarray:
        """q_r for environment position ``x`` (3,), starting from ``seed`` (n,)."""
        target = self.p_rest + np.asarray(x, dtype=float)
        q = np.array(seed, dtype=float)
        self._ee.set(q)
        error = self._task_error(target)
        for iteration in range(self.max_iterations):
            if np.linalg.norm(error) <= self.tolerance and iteration > 0:
                break
            J = self._jacobian()
            J_pinv = np.linalg.pinv(J)
            step = J_pinv @ error
            if iteration == 0 and self.posture_gain > 0:
                step += (np.eye(self.n) - J_pinv @ J) @ (self.posture_gain * (self.q0 - q))
            q = q + step
            self._ee.set(q)
            error = self._task_error(target)
        if not np.linalg.norm(error) <= 1e-6:
            when = "" if time is None else f" at t = {time:.6g} s"
            raise UnreachableError(f"differential IK: end-effector target {np.round(target, 6).tolist()} m (input "
                                   f"next_position){when} not reached: task error {np.linalg.norm(error):.3g}")
        return q

    def _state(self, context: Context) -> tuple[np.ndarray, np.ndarray]:
        value = context.get_discrete_state(self._state_index).value()
        return value[:self.n], value[self.n:]

    def _calc_reference(self, context: Context, output: BasicVector) -> None:
        previous, current = self._state(context)
        output.SetFromVector(np.concatenate([current, (current - previous) / self.T]))

    def _calc_next_reference(self, context: Context, output: BasicVector) -> None:
        _, current = self._state(context)
        q_next = self.solve(self._next_position.Eval(context), current, context.get_time())
        output.SetFromVector(np.concatenate([q_next, (q_next - current) / self.T]))

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        _, current = self._state(context)
        q_next = self._next_out.Eval(context)[:self.n]
        discrete_state.set_value(self._state_index, np.concatenate([current, q_next]))


class PlantInteractionTorque(LeafSystem):
    """``J_v(q)^T fe`` (n) [N m]: the generalised force of the environment force fe (3,) [N] (world)
    at the end-effector origin. Inputs ``state`` [q; v] (2n), ``interaction_force`` (3); output
    ``generalized_force`` (n). Kinematics of ``plant`` (the controller's model)."""

    def __init__(self, plant, frame_name: str):
        super().__init__()
        self._ee = _EndEffector(plant, frame_name)
        n = self.n = self._ee.n
        self._state = self.DeclareVectorInputPort("state", 2 * n)
        self._force = self.DeclareVectorInputPort("interaction_force", 3)
        self.DeclareVectorOutputPort("generalized_force", n, self._calc,
                                     prerequisites_of_calc={self._state.ticket(), self._force.ticket()})

    def _calc(self, context: Context, output: BasicVector) -> None:
        self._ee.set(self._state.Eval(context)[:self.n])
        output.SetFromVector(self._ee.translational_jacobian().T @ self._force.Eval(context))


class EndEffectorSpatialForce(LeafSystem):
    """fe (3,) [N] (world) as an ``ExternallyAppliedSpatialForce`` at the end-effector origin of
    ``plant``, for its ``applied_spatial_force`` input (same generalised force as
    :class:`PlantInteractionTorque`, formed by Drake at every integrator stage)."""

    def __init__(self, plant, frame_name: str):
        super().__init__()
        frame = plant.GetFrameByName(frame_name)
        self.body_index = frame.body().index()
        self.p_BoFo_B = np.array(frame.GetFixedPoseInBodyFrame().translation(), dtype=float)
        self._force = self.DeclareVectorInputPort("interaction_force", 3)
        self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]), self._calc,
            prerequisites_of_calc={self._force.ticket()})

    def _calc(self, context: Context, output) -> None:
        force = ExternallyAppliedSpatialForce()
        force.body_index = self.body_index
        force.p_BoBq_B = self.p_BoFo_B
        force.F_Bq_W = SpatialForce(np.zeros(3), np.asarray(self._force.Eval(context), dtype=float))
        output.set_value([force])

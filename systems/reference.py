"""Joint-space reference from the environment position (eq. 2/3) and the interaction torque tau = J^T fe.

:class:`JointReference` turns the environment coordinate ``x`` (the tip's displacement from the
environment rest point ``p_rest``, docs/theory.md §1-2) into the joint reference::

    q_r(k)     = phi(p_rest + x(k))                 closed-form 2-link IK, elbow branch of q0,
                                                    q1 (and q2) unwrapped near the previous q_r
    qdot_r(k)  = (q_r(k) - q_r(k-1)) / T            backward difference (consistent with the
    qdot_r(k+1)= (q_r(k+1) - q_r(k)) / T            discrete model, docs/theory.md §5)
    q_bar_r    = [q_r; qdot_r]

Outputs ``reference`` q_bar_r(k) (from the input ``position`` x(k)) and ``next_reference``
q_bar_r(k+1) (from ``next_position`` x(k+1)), the latter needed by the DOB for Lambda(k) (eq. 48).
Both are direct feedthrough from the inputs; their only other prerequisite is the block's discrete
state ``[q_r(k-1); started; memo]``, updated once per period T (offset 0) with q_r(k). Before the first
update ``started = 0`` and the previous sample is taken as q_r(0) itself, so qdot_r(0) = 0.

``memo = [valid; x(k+1); q_r(k+1)]``: the update also keeps the IK that ``next_reference`` solved at k.
At k+1 ``reference`` solves IK(x(k+1)) near q_r(k), the same call, so it takes the kept q_r(k+1)
when its ``position`` input is exactly the kept x(k+1) (always, in the diagrams: the position is the
state that ``next_position`` became) and solves it otherwise: one IK per tick instead of two, same bits.

:class:`InteractionTorque` maps the force the environment exerts on the tip, ``fe`` (world x-y), to
the generalised force on the arm ``J(q)^T fe`` (virtual work), for the controllers'
``interaction_torque`` input (sign convention: see ``systems/dob.py``).
:class:`TipSpatialForce` applies the same force to the plant itself, as an
``ExternallyAppliedSpatialForce`` at the tip frame: Drake forms J^T fe in C++ at every integrator
stage, while the Python block runs once per change of its (held) input.
"""
from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.framework import BasicVector, Context, Diagram, DiagramBuilder, DiscreteValues, LeafSystem
from pydrake.systems.primitives import Demultiplexer, LinearSystem

from systems.arm import UnreachableError, inverse_kinematics_2link, tip_frame, tip_jacobian_rows
from systems.validation import require_positive, require_shape

_TWO_PI = 2.0 * math.pi


class JointReference(LeafSystem):
    """Joint reference q_bar_r(k), q_bar_r(k+1) from the environment positions x(k), x(k+1).

    Args:
        p_rest: world position of the environment rest point [m], (2,).
        lengths: link lengths (l1, l2) [m].
        q0: initial configuration (2,) [rad]: its elbow branch is kept (unless ``elbow_sign`` is
            given) and q_r(0) is unwrapped nearest to it.
        T: sample period [s].
        elbow_sign: sign of q2 on the branch to keep; default ``sign(sin(q0[1]))``.

    Inputs ``position`` x(k) (2,), ``next_position`` x(k+1) (2,); outputs ``reference`` (4,),
    ``next_reference`` (4,). Raises :class:`systems.arm.UnreachableError` naming the target, the
    input and the time when ``p_rest + x`` is outside the workspace.
    """

    def __init__(self, p_rest, lengths, q0, T: float, elbow_sign: float | None = None):
        super().__init__()
        self.p_rest = require_shape("p_rest", p_rest, (2,)).copy()
        self.lengths = tuple(float(v) for v in require_shape("lengths", require_positive("lengths", lengths), (2,)))
        self.q0 = require_shape("q0", q0, (2,)).copy()
        self.T = float(require_shape("T", require_positive("T", T), ()))
        if elbow_sign is None:
            s = math.sin(self.q0[1])
            if abs(s) < 1e-9:
                raise ValueError(f"q0 = {tuple(self.q0)} is at the elbow singularity (sin q2 = 0); "
                                 "pass elbow_sign explicitly")
            elbow_sign = math.copysign(1.0, s)
        elbow_sign = float(require_shape("elbow_sign", elbow_sign, ()))
        if elbow_sign == 0:
            raise ValueError("elbow_sign must be nonzero (the sign of q2 of the branch to keep), got 0")
        self.elbow_sign = math.copysign(1.0, elbow_sign)

        self._position = self.DeclareVectorInputPort("position", 2)
        self._next_position = self.DeclareVectorInputPort("next_position", 2)
        # discrete state: [q_r(k-1) (2); started (1); memo: valid (1), x(k) (2), IK of x(k) (2)]
        self._state_index = self.DeclareDiscreteState(np.concatenate([self.q0, np.zeros(6)]))
        self.DeclarePeriodicDiscreteUpdateEvent(self.T, 0.0, self._update)
        state_ticket = self.discrete_state_ticket(self._state_index)
        self._reference_out = self.DeclareVectorOutputPort(
            "reference", 4, self._calc_reference,
            prerequisites_of_calc={self._position.ticket(), state_ticket})
        self._next_reference_out = self.DeclareVectorOutputPort(
            "next_reference", 4, self._calc_next_reference,
            prerequisites_of_calc={self._position.ticket(), self._next_position.ticket(), state_ticket})

    # -- math ------------------------------------------------------------------------------------
    def joint_target(self, x, near, time: float | None = None) -> np.ndarray:
        """q_r = IK(p_rest + x) on the kept elbow branch, both angles unwrapped nearest ``near``."""
        target = (self.p_rest[0] + float(x[0]), self.p_rest[1] + float(x[1]))
        try:
            q = inverse_kinematics_2link(target, self.lengths, self.elbow_sign, q1_near=float(near[0]))
        except UnreachableError as error:
            when = "" if time is None else f" at t = {time:.6g} s"
            raise UnreachableError(
                f"JointReference: target p_rest + x = ({target[0]:.6g}, {target[1]:.6g}) m "
                f"(x = ({float(x[0]):.6g}, {float(x[1]):.6g}) m){when} is unreachable: {error}") from error
        q[1] += _TWO_PI * round((float(near[1]) - q[1]) / _TWO_PI)
        return q

    def _previous_and_current(self, context: Context) -> tuple[np.ndarray, np.ndarray]:
        """(q_r(k-1), q_r(k)); before the first update q_r(k-1) := q_r(0). q_r(k) is the kept IK of the
        last update when the position input is exactly the x(k) it was solved for (see module doc)."""
        state = context.get_discrete_state(self._state_index).value()
        previous = state[:2]
        x = self._position.Eval(context)
        if state[3] == 1.0 and x[0] == state[4] and x[1] == state[5]:
            current = state[6:8].copy()
        else:
            current = self.joint_target(x, previous, context.get_time())
        if state[2] == 0.0:
            previous = current
        return previous, current

    # -- Drake callbacks -------------------------------------------------------------------------
    def _calc_reference(self, context: Context, output: BasicVector) -> None:
        previous, current = self._previous_and_current(context)
        output.SetFromVector(np.concatenate([current, (current - previous) / self.T]))

    def _calc_next_reference(self, context: Context, output: BasicVector) -> None:
        current = self._reference_out.Eval(context)[:2]
        following = self.joint_target(self._next_position.Eval(context), current, context.get_time() + self.T)
        output.SetFromVector(np.concatenate([following, (following - current) / self.T]))

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        current = self._reference_out.Eval(context)[:2]
        try:   # the IK of x(k+1) that next_reference solved at this tick (cached), kept for reference at k+1
            following = self._next_reference_out.Eval(context)[:2]
        except UnreachableError:   # raised where a reader of next_reference reads it, not here
            memo = (0.0, 0.0, 0.0, 0.0, 0.0)
        else:
            x_next = self._next_position.Eval(context)
            memo = (1.0, x_next[0], x_next[1], following[0], following[1])
        discrete_state.set_value(self._state_index, np.array((current[0], current[1], 1.0) + memo))


class InteractionTorque(LeafSystem):
    """Generalised force of the environment on the arm, ``J(q)^T fe`` (virtual work).

    Inputs ``state`` (plant state [q; v], 2n) and ``interaction_force`` fe (2,) [N], the force the
    environment exerts on the tip (world x-y); output ``generalized_force`` (n) [N m] with J from
    :func:`systems.arm.tip_jacobian_rows` (closed form).
    """

    def __init__(self, lengths):
        super().__init__()
        lengths = require_positive("lengths", lengths)
        if lengths.ndim != 1 or lengths.size < 1:
            raise ValueError(f"lengths must be a vector of link lengths, got shape {lengths.shape}")
        self.lengths = tuple(float(v) for v in lengths)
        n = self.n = len(self.lengths)
        self._state = self.DeclareVectorInputPort("state", 2 * n)
        self._force = self.DeclareVectorInputPort("interaction_force", 2)
        self.DeclareVectorOutputPort("generalized_force", n, self._calc,
                                     prerequisites_of_calc={self._state.ticket(), self._force.ticket()})

    def _calc(self, context: Context, output: BasicVector) -> None:
        q = self._state.Eval(context)
        fe = self._force.Eval(context)
        # J(q)^T fe with J from systems.arm.tip_jacobian_rows (the one implementation); the product stays
        # a numpy matmul on the transposed (2, n) array, bit-identical to ``tip_jacobian(q).T @ fe``.
        output.SetFromVector(np.array(tip_jacobian_rows(q[:self.n], self.lengths)).T @ fe)


class TipSpatialForce(LeafSystem):
    """The interaction force fe (world x-y) [N] as a spatial force on the arm's tip, for the plant's
    ``applied_spatial_force`` input: same generalised force J(q)^T fe as :class:`InteractionTorque`.

    Input ``interaction_force`` (2,); abstract output ``spatial_forces`` (a list of one
    ``ExternallyAppliedSpatialForce``: body of the ``"tip"`` frame, point = tip, F = [0; fe; 0]).
    The output depends on the input alone (no time, no plant state): fed from a zero-order hold it
    is computed once per sample and cached through the integrator's stages.
    """

    def __init__(self, plant, model_instance=None):
        super().__init__()
        self.body_index, self.p_BoTip_B = self._tip(plant, model_instance)
        self._force = self.DeclareVectorInputPort("interaction_force", 2)
        self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]), self._calc,
            prerequisites_of_calc={self._force.ticket()})

    @staticmethod
    def _tip(plant, model_instance=None) -> tuple:
        """(body index, tip point in that body's frame [m]) of ``plant``'s ``"tip"`` frame."""
        frame = tip_frame(plant, model_instance)
        return frame.body().index(), np.array(frame.GetFixedPoseInBodyFrame().translation(), dtype=float)

    def matches(self, plant, model_instance=None) -> bool:
        """Whether this block's force also applies to ``plant``'s tip (same body index and point):
        copies of one arm can share one block."""
        body_index, point = self._tip(plant, model_instance)
        return body_index == self.body_index and np.array_equal(point, self.p_BoTip_B)

    def _calc(self, context: Context, output) -> None:
        fe = self._force.Eval(context)
        force = ExternallyAppliedSpatialForce()
        force.body_index = self.body_index
        force.p_BoBq_B = self.p_BoTip_B
        force.F_Bq_W = SpatialForce(np.zeros(3), np.array((fe[0], fe[1], 0.0)))
        output.set_value([force])


class ReferenceSmoother(Diagram):
    """Critically damped second-order low-pass (two cascaded first-order sections) on the Cartesian
    reference, between the environment and :class:`JointReference` (a project decision, see
    ``docs/decisions.md``: the exploration dither of the learner moves the environment by ~2 mm per
    sample, white; fed raw to the arm it becomes acceleration demands of hundreds of rad/s^2 that
    no joint controller can follow and that swamp the slowly varying disturbance the DOB models).

    With ``a = exp(-2 pi f_c T)``, per axis::

        y1(k+1) = a y1(k) + (1 - a) x(k+1),   y2(k+1) = a y2(k) + (1 - a) y1(k+1)

    A linear system, so two cascaded Drake ``LinearSystem`` sections, period T (no Python per tick):
    section 1 (state y1, input x(k+1)) outputs ``y1(k+1) = a y1 + (1 - a) x(k+1)``; section 2
    (state y2, input y1(k+1)) outputs ``[y2(k); a y2 + (1 - a) y1(k+1)]``, split by a
    ``Demultiplexer``. Each section rounds exactly like the two lines above.

    Input ``next_position`` x(k+1) (n_axes); outputs ``position`` y2(k) and ``next_position``
    y2(k+1) (direct feedthrough from the input), the port names of the environment so the block
    drops in between. State starts at ``x0``.
    """

    def __init__(self, cutoff_hz: float, T: float, x0=(0.0, 0.0)):
        super().__init__()
        self.T = float(require_positive("T", T))
        self.cutoff_hz = float(require_positive("reference_filter_hz", cutoff_hz))
        if self.cutoff_hz >= 0.5 / self.T:
            raise ValueError(f"reference_filter_hz must be below the Nyquist frequency {0.5 / self.T:g} Hz, "
                             f"got {self.cutoff_hz:g}")
        x0 = np.atleast_1d(np.asarray(x0, dtype=float))
        self.n_axes = n = x0.size
        self.a = a = math.exp(-2.0 * math.pi * self.cutoff_hz * self.T)
        eye, zero = np.eye(n), np.zeros((n, n))
        builder = DiagramBuilder()
        first = builder.AddNamedSystem("first_section", LinearSystem(a * eye, (1.0 - a) * eye, a * eye,
                                                                     (1.0 - a) * eye, self.T))
        second = builder.AddNamedSystem("second_section", LinearSystem(
            a * eye, (1.0 - a) * eye, np.vstack([eye, a * eye]), np.vstack([zero, (1.0 - a) * eye]), self.T))
        for section in (first, second):
            section.configure_default_state(x0)
        split = builder.AddNamedSystem("split", Demultiplexer([n, n]))
        builder.Connect(first.get_output_port(), second.get_input_port())
        builder.Connect(second.get_output_port(), split.get_input_port())
        builder.ExportInput(first.get_input_port(), "next_position")
        builder.ExportOutput(split.get_output_port(0), "position")
        builder.ExportOutput(split.get_output_port(1), "next_position")
        builder.BuildInto(self)

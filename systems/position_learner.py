"""Contact-mode policy blocks: the Q-learning position policy and its oracle twin (docs/theory.md §10).

Per Cartesian axis i, at every sample k (period T, offset 0) the blocks read the measured tip
penetration x_i(k), the exosystem state sigma_i(k) and output the task-space reference for the joint
loop::

    target(k)   = K_i eta_i(k) + e_i(k)              eta = [x; sigma], a = K eta (greedy policy)
    xr_i(k+1)   = limit(target)                      |xr(k+1) - xr(k)| <= max_step,
                                                     |step(k) - step(k-1)| <= max_step_change

:class:`FixedPositionPolicy` (``learner.method = "fixed"``) applies one constant K with the same limits and
exploration (docs/adaptation_study.md). :class:`PositionLearner` learns K with :class:`~systems.contact_learning.ContactAxisLearner` from
the relabelled transition (eta(k-1), a(k-1) := x(k), fm(k-1), eta(k)), fm being the sensor's
average of the true force over [(k-1)T, kT] (input ``measured_force`` at kT); its exploration
e(k) comes from :class:`~systems.contact_learning.ContactExploration`. :class:`OraclePositionPolicy`
applies the frozen-time oracle gain of the environment's current (Ce, Ke) (input ``parameters``)
with the exploration it is given (input ``exploration``, wired from the learner: the same
exploration), for the cost comparison.

Ports (n = number of axes, m = exosystem dimension): inputs ``position`` (n), ``sigma`` (n m),
``measured_force`` (n) [learner] or ``parameters`` [Ce..., Ke...] (2n) and ``exploration`` (n)
[oracle]; outputs ``reference`` xr(k) (n), ``next_reference`` xr(k+1) (n; direct feedthrough),
``gain`` K (n (1+m); the greedy gain without exploration), ``exploration`` e(k) (n).
Discrete state per axis: ``[learner | exploration gain (2) | xr(k) | step(k-1) | eta(k-1) | valid]``.
"""
from __future__ import annotations

import functools

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from systems.contact_learning import (ContactAxisLearner, ContactConfig, ContactExploration, contact_oracle_gain,
                                      limit_reference)
from systems.environment import sample_index
from systems.exosystem import ExosystemConfig
from systems.impedance import LearnerDivergedError, constant_gain_text
from systems.qlearning import LearnerConfig
from systems.validation import require_positive, require_shape


class _PositionPolicyBlock(LeafSystem):
    """Shared ports, reference limits and transition memory of the two contact policy blocks."""

    def __init__(self, exosystem: ExosystemConfig, contact: ContactConfig, T: float, learner_size: int,
                 initial_learner_state, x0=None):
        super().__init__()
        self.T = float(require_positive("T", T))
        contact.check_sample_period(self.T)
        self.contact = contact
        self.exosystem = exosystem
        self.n_axes = n = exosystem.n_axes
        self.m = m = exosystem.m
        self.eta_size = 1 + m
        self.exploration = ContactExploration(contact, self.T, n)
        self._learner_size = learner_size
        e = self.eta_size
        self._axis_size = learner_size + ContactExploration.state_size + 2 + e + 1
        x0 = np.zeros(n) if x0 is None else np.asarray(x0, float).reshape(n)
        blocks = []
        for axis in range(n):
            blocks.append(np.concatenate([initial_learner_state(), self.exploration.initial_state(),
                                          [x0[axis], 0.0], np.zeros(e), [0.0]]))
        self._position = self.DeclareVectorInputPort("position", n)
        self._sigma = self.DeclareVectorInputPort("sigma", n * m)
        self._declare_inputs()
        self.DeclareDiscreteState(np.concatenate(blocks))
        self.DeclarePeriodicDiscreteUpdateEvent(self.T, 0.0, self._update)
        tickets = {self.xd_ticket(), self.time_ticket(), self._position.ticket(), self._sigma.ticket(),
                   *self._policy_tickets()}
        self._exploration_out = self.DeclareVectorOutputPort(
            "exploration", n, self._calc_exploration,
            prerequisites_of_calc={self.xd_ticket(), self.time_ticket(), *self._exploration_tickets()})
        self._gain_out = self.DeclareVectorOutputPort("gain", n * e, self._calc_gain,
                                                      prerequisites_of_calc={self.xd_ticket(), *self._gain_tickets()})
        self.DeclareVectorOutputPort("reference", n, self._calc_reference, prerequisites_of_calc={self.xd_ticket()})
        self._next_out = self.DeclareVectorOutputPort("next_reference", n, self._calc_next,
                                                      prerequisites_of_calc=tickets)

    # -- layout -------------------------------------------------------------------------------------
    def _base(self, axis: int) -> int:
        return axis * self._axis_size

    def _slots(self, axis: int) -> dict:
        base = self._base(axis)
        learner = slice(base, base + self._learner_size)
        explore = slice(learner.stop, learner.stop + ContactExploration.state_size)
        xr, step = explore.stop, explore.stop + 1
        eta = slice(step + 1, step + 1 + self.eta_size)
        return {"learner": learner, "explore": explore, "xr": xr, "step": step, "eta": eta, "valid": eta.stop}

    # -- hooks --------------------------------------------------------------------------------------
    def _declare_inputs(self) -> None:
        pass

    def _policy_tickets(self) -> tuple:
        return ()

    def _exploration_tickets(self) -> tuple:
        return ()

    def _gain_tickets(self) -> tuple:
        return ()

    def _gains(self, context: Context) -> list[np.ndarray]:
        raise NotImplementedError

    def _explorations(self, context: Context) -> np.ndarray:
        raise NotImplementedError

    def _learn(self, context: Context, state: np.ndarray, new: np.ndarray, etas: list[np.ndarray]) -> None:
        """Process the transitions ending at k into ``new`` (learner only)."""

    # -- shared -------------------------------------------------------------------------------------
    def _etas(self, context: Context) -> list[np.ndarray]:
        x = self._position.Eval(context)
        sigma = self._sigma.Eval(context)
        m = self.m
        return [np.concatenate([[x[i]], sigma[i * m:(i + 1) * m]]) for i in range(self.n_axes)]

    def _calc_exploration(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._explorations(context))

    def _calc_gain(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(np.concatenate(self._gains(context)))

    def _calc_reference(self, context: Context, output: BasicVector) -> None:
        state = context.get_discrete_state_vector().value()
        output.SetFromVector([state[self._slots(i)["xr"]] for i in range(self.n_axes)])

    def _calc_next(self, context: Context, output: BasicVector) -> None:
        state = context.get_discrete_state_vector().value()
        gains = self._gains(context)
        exploration = self._exploration_out.Eval(context)
        contact = self.contact
        values = []
        for i, eta in enumerate(self._etas(context)):
            slots = self._slots(i)
            target = float(gains[i] @ eta) + float(exploration[i])
            values.append(limit_reference(state[slots["xr"]], state[slots["step"]], target, contact.max_step_m,
                                          contact.max_step_change_m))
        output.SetFromVector(values)

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        state = context.get_discrete_state_vector().value()
        new = state.copy()
        etas = self._etas(context)
        self._learn(context, state, new, etas)
        following = self._next_out.Eval(context)
        for i, eta in enumerate(etas):
            slots = self._slots(i)
            new[slots["step"]] = following[i] - state[slots["xr"]]
            new[slots["xr"]] = following[i]
            new[slots["eta"]] = eta
            new[slots["valid"]] = 1.0
        if not np.all(np.isfinite(new)):
            raise LearnerDivergedError(f"{type(self).__name__}: non-finite memory at t = {context.get_time():.2f} s")
        discrete_state.set_value(new)


class PositionLearner(_PositionPolicyBlock):
    """Model-free position policy: one :class:`ContactAxisLearner` per Cartesian axis.

    Raises :class:`systems.impedance.LearnerDivergedError` (naming the axis, time and reason) when a
    learner fails: non-finite memory, |x| beyond ``contact.max_state``, or no admissible greedy
    policy for ``contact.max_rejections`` samples.
    """

    def __init__(self, exosystem: ExosystemConfig | None = None, contact: ContactConfig | None = None,
                 T: float = 0.01, gamma: float = 0.99, S: float = 1.0, R: float = 0.2, x0=None):
        exosystem = exosystem if exosystem is not None else ExosystemConfig()
        contact = contact if contact is not None else ContactConfig()
        self.learner = ContactAxisLearner(contact, gamma, S, R, exosystem.Wd_matrix, exosystem.Ud_matrix)
        super().__init__(exosystem, contact, T, self.learner.state_size, self.learner.initial_state, x0)

    def _declare_inputs(self) -> None:
        self._force = self.DeclareVectorInputPort("measured_force", self.n_axes)

    def _gains(self, context):
        state = context.get_discrete_state_vector().value()
        return [self.learner.gain(state[self._slots(i)["learner"]]) for i in range(self.n_axes)]

    def _explorations(self, context):
        state = context.get_discrete_state_vector().value()
        gains = [state[self._slots(i)["explore"].start] for i in range(self.n_axes)]
        return self.exploration.values(sample_index(context.get_time(), self.T), gains)

    def _learn(self, context, state, new, etas):
        forces = self._force.Eval(context)
        for i, eta in enumerate(etas):
            slots = self._slots(i)
            if state[slots["valid"]] < 0.5:
                continue
            eta_prev = state[slots["eta"]]
            learner_state = self.learner.update(state[slots["learner"]], eta_prev, eta[0], forces[i], eta)
            problem = self.learner.diverged(learner_state)
            if problem:
                raise LearnerDivergedError(
                    f"PositionLearner axis {i} at t = {context.get_time():.2f} s: {problem}")
            new[slots["learner"]] = learner_state
            w_u = self.learner.force_coefficients(learner_state)[1]
            new[slots["explore"]] = self.exploration.update(state[slots["explore"]], eta[0] - eta_prev[0], w_u)

    def force_coefficients(self, context: Context) -> list[np.ndarray]:
        """Fitted (w_x, w_u) per axis from the block's state in ``context``."""
        state = context.get_discrete_state_vector().value()
        return [self.learner.force_coefficients(state[self._slots(i)["learner"]]) for i in range(self.n_axes)]


class OraclePositionPolicy(_PositionPolicyBlock):
    """The oracle twin: frozen-time gain :func:`contact_oracle_gain` of the current (Ce, Ke), the
    exploration of its ``exploration`` input, the same reference limits. Knows the environment."""

    def __init__(self, exosystem: ExosystemConfig | None = None, contact: ContactConfig | None = None,
                 T: float = 0.01, gamma: float = 0.99, S: float = 1.0, R: float = 0.2, x0=None):
        exosystem = exosystem if exosystem is not None else ExosystemConfig()
        contact = contact if contact is not None else ContactConfig()
        self.gamma, self.S, self.R = float(gamma), float(S), float(R)
        # A bounded memo of a pure function of (Ce, Ke) (the rest is fixed at construction), not tied to
        # a context; functools.lru_cache is thread-safe.
        self._oracle_gain = functools.lru_cache(maxsize=64)(self._solve_oracle_gain)
        super().__init__(exosystem, contact, T, 0, lambda: np.zeros(0), x0)

    def _declare_inputs(self) -> None:
        self._parameters = self.DeclareVectorInputPort("parameters", 2 * self.n_axes)
        self._exploration_in = self.DeclareVectorInputPort("exploration", self.n_axes)

    def _policy_tickets(self):
        return (self._parameters.ticket(), self._exploration_in.ticket())

    def _exploration_tickets(self):
        return (self._exploration_in.ticket(),)

    def _gain_tickets(self):
        return (self._parameters.ticket(),)

    def oracle_gain(self, Ce: float, Ke: float) -> np.ndarray:
        """Frozen-time oracle gain of (Ce, Ke) (memoised: the last 64 pairs; do not modify it)."""
        return self._oracle_gain(float(Ce), float(Ke))

    def _solve_oracle_gain(self, Ce: float, Ke: float) -> np.ndarray:
        return contact_oracle_gain(Ce, Ke, self.T, self.S, self.R, self.gamma,
                                   self.exosystem.Wd_matrix, self.exosystem.Ud_matrix)

    def _gains(self, context):
        p = self._parameters.Eval(context)
        n = self.n_axes
        return [self.oracle_gain(p[i], p[n + i]) for i in range(n)]

    def _explorations(self, context):
        return self._exploration_in.Eval(context).copy()


class FixedPositionPolicy(_PositionPolicyBlock):
    """A constant position policy in place of the learner (``learner.method = "fixed"``,
    docs/adaptation_study.md): ``a = K eta + e(k)`` with one constant K for every axis, ``learner.fixed_gain``
    or the oracle gain of the environment guess ``learner.fixed_design`` (:func:`contact_oracle_gain` with the
    section's gamma, S, R): the constant impedance of a fixed-gain controller in contact.

    The ports and the reference limits are the learner's (``measured_force`` is read by nothing); the exploration is the learner's sum of sines at its initial gain
    (1: ``contact.exploration_rms_m``; there is no force fit to adapt it), wired to the oracle twin like the
    learner's, so both run under the same exploration. ``gain`` logs K at every sample. When |x| exceeds
    ``contact.max_state`` the run stops with :class:`systems.impedance.LearnerDivergedError`.
    """

    def __init__(self, exosystem: ExosystemConfig | None = None, contact: ContactConfig | None = None,
                 T: float = 0.01, learner: LearnerConfig | None = None, x0=None):
        exosystem = exosystem if exosystem is not None else ExosystemConfig()
        contact = contact if contact is not None else ContactConfig()
        if learner is None or learner.method != "fixed":
            raise ValueError(f"FixedPositionPolicy needs learner.method 'fixed' (with learner.fixed_gain or "
                             f"learner.fixed_design), got {None if learner is None else learner.method!r}")
        if learner.fixed_design is not None:
            guess = learner.fixed_design
            K = contact_oracle_gain(guess.Ce, guess.Ke, float(T), learner.S, learner.R, learner.gamma,
                                    exosystem.Wd_matrix, exosystem.Ud_matrix)
        else:
            K = require_shape("learner.fixed_gain", learner.fixed_gain, (1 + exosystem.m,))
        self.fixed_gain = np.array(K, dtype=float)
        self.fixed_gain.setflags(write=False)
        self.learner = learner
        super().__init__(exosystem, contact, T, 0, lambda: np.zeros(0), x0)

    def _declare_inputs(self) -> None:
        # the learner's input, read by nothing here: the block takes the learner's place in every wiring
        self.DeclareVectorInputPort("measured_force", self.n_axes)

    def _gains(self, context):
        return [self.fixed_gain] * self.n_axes

    def _explorations(self, context):
        state = context.get_discrete_state_vector().value()
        gains = [state[self._slots(i)["explore"].start] for i in range(self.n_axes)]
        return self.exploration.values(sample_index(context.get_time(), self.T), gains)

    def _learn(self, context, state, new, etas):
        limit = self.contact.max_state
        for axis, eta in enumerate(etas):
            if not abs(float(eta[0])) <= limit:
                raise LearnerDivergedError(
                    f"FixedPositionPolicy axis {axis} at t = {context.get_time():.2f} s: closed loop unstable: |x| = "
                    f"{abs(float(eta[0])):.3g} m exceeded contact.max_state = {limit:g} m: "
                    f"{constant_gain_text(self.fixed_gain, self.learner)} does not stabilise this environment")


def learned_position_policy(exosystem: ExosystemConfig, contact: ContactConfig, T: float, learner: LearnerConfig,
                            x0=None) -> PositionLearner | FixedPositionPolicy:
    """The learned loop's policy of ``learner.method``: :class:`FixedPositionPolicy` for "fixed", else
    :class:`PositionLearner` (cost weights gamma, S, R of ``learner``). Same ports: one wiring for both."""
    if learner.method == "fixed":
        return FixedPositionPolicy(exosystem, contact, T, learner, x0)
    return PositionLearner(exosystem, contact, T, learner.gamma, learner.S, learner.R, x0)

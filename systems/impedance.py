"""Impedance blocks: Q-learning (model-free), its LQR twin (knows the environment) and a constant impedance.

Both blocks see, per Cartesian axis i, the augmented state ``eta_i(k) = [x_i(k); sigma_i(k)]``
(eq. 12) and command the interaction force ``fe_i(k) = -Lbar_i eta_i(k) + e_i(k)`` (eq. 16, 39),
where ``e_i(k) = a_i(k) w_i(k)`` is exploration: ``w`` comes from one seeded
:class:`~systems.qlearning.ExplorationSignal` shared by both blocks, ``a`` from each block's own
:class:`~systems.qlearning.ExplorationScheduler` (fit on that loop's own measurements). Built the
same way, the two loops can run side by side on the same environment profile and exploration.

:class:`FixedImpedance` (``learner.method = "fixed"``) has the same ports and exploration with one constant
gain: the constant impedance adapting is measured against (docs/adaptation_study.md).

The blocks are thin: learning is :class:`~systems.qlearning.AxisLearner`, the DARE is
:func:`~systems.qlearning.axis_lqr_gain`. Memory is one flat discrete-state vector per
block, updated at period ``T``; per axis it holds ``[learner | scheduler | eta(k-1) | fe(k-1) | valid]``.

Ports (n = number of axes, m = exosystem dimension):
- inputs ``position`` x(k) (n), ``sigma`` (n m), and for :class:`LqrImpedance` ``oracle``
  [Ae..., Be...] (2n);
- outputs ``interaction_force`` fe(k) (n; direct feedthrough from ``position``), ``gain`` (n (1+m),
  Lbar per axis), ``cost_to_go`` (n; z'Hz of Fig. 5, eta'P eta for LQR).
"""
from __future__ import annotations

import functools
import math

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from systems.environment import sample_index
from systems.exosystem import ExosystemConfig
from systems.qlearning import (
    AxisLearner,
    ExplorationConfig,
    ExplorationScheduler,
    ExplorationSignal,
    LearnerConfig,
    axis_lqr_gain,
)
from systems.sampled_cascade import cascade_design
from systems.validation import require_positive, require_shape


class LearnerDivergedError(RuntimeError):
    """Raised when a learner's memory becomes unusable (non-finite, or H_uu never positive)."""


class _ImpedanceBlock(LeafSystem):
    """Shared ports, exploration and transition memory of the two impedance blocks.

    Speed (docs/performance.md): fe(k) is computed once per tick by the ``interaction_force``
    output (Drake caches it); ``cost_to_go`` and the discrete update read that cached value
    instead of recomputing it, and the hot callbacks use plain-float math on lists.
    """

    def __init__(self, exosystem: ExosystemConfig, exploration: ExplorationConfig, learner: LearnerConfig,
                 T: float, learner_state_size: int, initial_learner_state):
        super().__init__()
        self.T = float(require_positive("T", T))
        self.exosystem = exosystem
        self.exploration = exploration
        self.learner_config = learner
        self.n_axes = n = exosystem.n_axes
        self.m = m = exosystem.m
        self.eta_size = 1 + m
        self._Wd = exosystem.Wd_matrix
        self._Ud = exosystem.Ud_matrix
        self._signal = ExplorationSignal(exploration, n)
        self._scheduler = ExplorationScheduler(exploration)
        self._learner_size = learner_state_size
        self._sched_size = self._scheduler.state_size
        self._axis_size = learner_state_size + self._sched_size + self.eta_size + 2
        self._bases = [axis * self._axis_size for axis in range(n)]
        self._slice_table = [self._make_slices(axis) for axis in range(n)]
        axis_state = []
        for _ in range(n):
            axis_state.append(np.concatenate([
                np.asarray(initial_learner_state(), dtype=float),
                self._scheduler.initial_state(),
                np.zeros(self.eta_size), [0.0, 0.0]]))
        self._position = self.DeclareVectorInputPort("position", n)
        self._sigma = self.DeclareVectorInputPort("sigma", n * m)
        self.DeclareDiscreteState(np.concatenate(axis_state))
        self.DeclarePeriodicDiscreteUpdateEvent(self.T, 0.0, self._update)
        self._declare_extra_inputs()
        self._force_out = self.DeclareVectorOutputPort(
            "interaction_force", n, self._calc_force,
            prerequisites_of_calc={self.xd_ticket(), self.time_ticket(), self._position.ticket(),
                                   self._sigma.ticket(), *self._extra_tickets()})
        self.DeclareVectorOutputPort("gain", n * self.eta_size, self._calc_gain,
                                     prerequisites_of_calc={self.xd_ticket(), *self._gain_tickets()})
        self.DeclareVectorOutputPort(
            "cost_to_go", n, self._calc_cost_to_go,
            prerequisites_of_calc={self.xd_ticket(), self.time_ticket(), self._position.ticket(),
                                   self._sigma.ticket(), *self._extra_tickets()})

    # -- hooks ------------------------------------------------------------------------------------
    def _declare_extra_inputs(self) -> None:
        """Subclasses declare further input ports here (before the output ports)."""

    def _extra_tickets(self) -> tuple:
        return ()

    def _gain_tickets(self) -> tuple:
        """Prerequisites of the gain besides the discrete state (the LQR gain reads the oracle)."""
        return ()

    def _axis_gains(self, context: Context, state: list) -> list[list[float]]:
        """Lbar_i per axis as lists of floats (state = the block's discrete state as a list)."""
        raise NotImplementedError

    def _axis_gains_arrays(self, context: Context) -> list[np.ndarray]:
        """Lbar_i per axis as numpy vectors (for the policy dot product)."""
        raise NotImplementedError

    def _axis_costs_to_go(self, context: Context, state: list, etas: list, forces: list) -> list[float]:
        raise NotImplementedError

    def _axis_learn(self, context: Context, axis: int, learner_state: np.ndarray, eta_prev: np.ndarray,
                    fe_prev: float, eta: np.ndarray) -> np.ndarray:
        return learner_state

    # -- shared math ------------------------------------------------------------------------------
    def _make_slices(self, axis: int) -> tuple[slice, slice, slice, int]:
        base = axis * self._axis_size
        learner = slice(base, base + self._learner_size)
        sched = slice(learner.stop, learner.stop + self._sched_size)
        eta = slice(sched.stop, sched.stop + self.eta_size)
        return learner, sched, eta, eta.stop

    def _slices(self, axis: int) -> tuple[slice, slice, slice, int]:
        return self._slice_table[axis]

    def _etas(self, context: Context) -> list[list[float]]:
        x = self._position.Eval(context).tolist()
        sigma = self._sigma.Eval(context).tolist()
        m = self.m
        return [[x[i]] + sigma[i * m:(i + 1) * m] for i in range(self.n_axes)]

    def _compute_forces(self, context: Context, state: list, etas: list) -> list[float]:
        """fe_i(k) = -Lbar_i eta_i(k) + a_i(k) w_i(k) for every axis (eq. 16 plus exploration).

        The policy term stays a numpy dot: BLAS's (fused multiply-add) rounding differs from a
        Python sum in the last bit, and the learner's statistics amplify such differences.
        """
        k = sample_index(context.get_time(), self.T)
        w = self._signal.unit_list(k)
        gains = self._axis_gains_arrays(context)
        amplitude = self._scheduler.amplitude
        forces = []
        for i in range(self.n_axes):
            sched = self._slice_table[i][1]
            policy = float(gains[i] @ np.array(etas[i]))
            forces.append(-policy + amplitude(state[sched]) * w[i])
        return forces

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        values = context.get_discrete_state_vector().value()
        state = values.tolist()
        new_state = values.copy()
        forces = self._force_out.Eval(context).tolist()      # cached fe(k) of this tick
        etas = self._etas(context)
        scheduler_update = self._scheduler.update
        for i in range(self.n_axes):
            learner, sched, eta_slice, fe_index = self._slice_table[i]
            eta = etas[i]
            if state[fe_index + 1] > 0.5:  # a previous transition exists
                eta_prev = values[eta_slice]
                fe_prev = state[fe_index]
                if self._learner_size:
                    new_state[learner] = self._axis_learn(context, i, values[learner], eta_prev, fe_prev,
                                                          np.array(eta))
                new_state[sched] = scheduler_update(values[sched], eta_prev[0], fe_prev, eta[0])
            new_state[eta_slice] = eta
            new_state[fe_index] = forces[i]
            new_state[fe_index + 1] = 1.0
        if not math.isfinite(float(new_state.sum())) and not np.all(np.isfinite(new_state)):
            raise LearnerDivergedError(
                f"{type(self).__name__}: non-finite memory at t = {context.get_time():.2f} s "
                f"(sample {sample_index(context.get_time(), self.T)})")
        discrete_state.set_value(new_state)

    def _calc_force(self, context: Context, output: BasicVector) -> None:
        state = context.get_discrete_state_vector().value().tolist()
        output.SetFromVector(self._compute_forces(context, state, self._etas(context)))

    def _calc_gain(self, context: Context, output: BasicVector) -> None:
        state = context.get_discrete_state_vector().value().tolist()
        gains = self._axis_gains(context, state)
        output.SetFromVector([v for L in gains for v in L])

    def _calc_cost_to_go(self, context: Context, output: BasicVector) -> None:
        state = context.get_discrete_state_vector().value().tolist()
        forces = self._force_out.Eval(context).tolist()
        output.SetFromVector(self._axis_costs_to_go(context, state, self._etas(context), forces))

    def learner_states(self, context: Context) -> list[np.ndarray]:
        """Per-axis learner memory (views of the block's discrete state in ``context``)."""
        state = context.get_discrete_state_vector().value()
        return [state[self._slices(i)[0]] for i in range(self.n_axes)]


class QLearningImpedance(_ImpedanceBlock):
    """Model-free impedance adaptation (Section 3.2): one :class:`AxisLearner` per Cartesian axis."""

    def __init__(self, exosystem: ExosystemConfig | None = None, learner: LearnerConfig | None = None,
                 exploration: ExplorationConfig | None = None, T: float = 0.01):
        exosystem = exosystem if exosystem is not None else ExosystemConfig()
        learner = learner if learner is not None else LearnerConfig()
        exploration = exploration if exploration is not None else ExplorationConfig()
        self.learner = AxisLearner(learner, exosystem.Wd_matrix, exosystem.Ud_matrix)
        super().__init__(exosystem, exploration, learner, T, self.learner.state_size, self.learner.initial_state)

    def _axis_gains(self, context, state):
        L = self.learner._L
        return [state[base + L.start:base + L.stop] for base in self._bases]

    def _axis_gains_arrays(self, context):
        values = context.get_discrete_state_vector().value()
        L = self.learner._L
        return [values[base + L.start:base + L.stop] for base in self._bases]

    def _axis_costs_to_go(self, context, state, etas, forces):
        return self.learner.cost_to_go_fast(state, self._bases, etas, forces)

    def _axis_learn(self, context, axis, learner_state, eta_prev, fe_prev, eta):
        new = self.learner.update(learner_state, eta_prev, fe_prev, eta)
        problem = self.learner.diverged(new)
        if problem:
            raise LearnerDivergedError(
                f"QLearningImpedance axis {axis} at t = {context.get_time():.2f} s: {problem}")
        return new


class LqrImpedance(_ImpedanceBlock):
    """Baseline that knows the environment: reads ``oracle`` (Ae(k), Be(k)) and solves the discounted
    DARE (19) on (sqrt(gamma) A, sqrt(gamma) B) at every sample (eq. 20)."""

    def __init__(self, exosystem: ExosystemConfig | None = None, learner: LearnerConfig | None = None,
                 exploration: ExplorationConfig | None = None, T: float = 0.01):
        exosystem = exosystem if exosystem is not None else ExosystemConfig()
        learner = learner if learner is not None else LearnerConfig()
        exploration = exploration if exploration is not None else ExplorationConfig()
        # A bounded memo of a pure function of its arguments (Ae, Be) (the block's configuration is
        # fixed at construction), not tied to a context: functools.lru_cache is thread-safe.
        self._lqr_entry = functools.lru_cache(maxsize=64)(self._solve_lqr)
        super().__init__(exosystem, exploration, learner, T, 0, lambda: np.zeros(0))

    def _declare_extra_inputs(self) -> None:
        self._oracle = self.DeclareVectorInputPort("oracle", 2 * self.n_axes)

    def _extra_tickets(self) -> tuple:
        return (self._oracle.ticket(),)

    def lqr(self, Ae: float, Be: float) -> tuple[np.ndarray, np.ndarray]:
        """Frozen-time discounted LQR gain and value matrix for one axis (memoised on (Ae, Be))."""
        L, P, _, _ = self._lqr_entry(float(Ae), float(Be))
        return L.copy(), P.copy()

    def _solve_lqr(self, Ae: float, Be: float) -> tuple:
        """(L, P, L as a list, P as nested lists) for one axis (pure in (Ae, Be); memoised by
        ``_lqr_entry``, the last 64 pairs; callers must not modify the arrays):
        :func:`~systems.qlearning.axis_lqr_gain` (the closed form when gamma < 1)."""
        config = self.learner_config
        L, P = axis_lqr_gain(Ae, Be, self._Wd, self._Ud, config.S, config.R, config.gamma)
        L = np.asarray(L, dtype=float).reshape(-1)
        return L, P, L.tolist(), P.tolist()

    def _gain_tickets(self) -> tuple:
        return (self._oracle.ticket(),)

    def _oracle_lqr(self, context) -> list:
        oracle = self._oracle.Eval(context).tolist()
        n = self.n_axes
        return [self._lqr_entry(oracle[i], oracle[n + i]) for i in range(n)]

    def _axis_gains(self, context, state):
        return [value[2] for value in self._oracle_lqr(context)]

    def _axis_gains_arrays(self, context):
        return [value[0] for value in self._oracle_lqr(context)]

    def _axis_costs_to_go(self, context, state, etas, forces):
        costs = []
        for (_, _, _, P), eta in zip(self._oracle_lqr(context), etas):
            total = 0.0
            for i, row in enumerate(P):
                inner = 0.0
                for j, value in enumerate(row):
                    inner += value * eta[j]
                total += eta[i] * inner
            costs.append(total)
        return costs


def constant_gain_text(gain, learner: LearnerConfig) -> str:
    """How a refusal names a constant gain: its values (4 digits) and where it came from."""
    values = ", ".join(f"{v:.4g}" for v in np.asarray(gain, dtype=float))
    guess = learner.fixed_design
    source = ("learner.fixed_gain" if guess is None else
              f"learner.fixed_design Ke = {guess.Ke:g} N/m, Ce = {guess.Ce:g} N s/m")
    return f"the constant gain [{values}] ({source})"


class FixedImpedance(_ImpedanceBlock):
    """A constant impedance in place of the learner (``learner.method = "fixed"``, docs/adaptation_study.md):
    ``fe_i(k) = -Lbar eta_i(k) + a_i(k) u_i(k)`` with one constant Lbar for every axis, ``learner.fixed_gain`` or
    the LQR gain of the environment guess ``learner.fixed_design`` (:func:`systems.sampled_cascade.cascade_design`
    with the section's gamma, S, R): what a user of a fixed-gain impedance controller runs.

    The ports and the exploration are :class:`QLearningImpedance`'s (the shared u, its own scheduler), so it
    runs beside the LQR twin under the same exploration; ``gain`` logs Lbar at every sample, ``cost_to_go`` is
    ``eta' P eta`` with P the design's value matrix in the guessed environment (0 for a given gain: no model,
    nothing predicted). A constant that does not stabilise the environment it meets stops the run with
    :class:`LearnerDivergedError` once |x| exceeds ``learner.max_state``; the baselines of the run say where
    its frozen closed loops are unstable (``systems.constant_policy``).
    """

    def __init__(self, exosystem: ExosystemConfig | None = None, learner: LearnerConfig | None = None,
                 exploration: ExplorationConfig | None = None, T: float = 0.01):
        exosystem = exosystem if exosystem is not None else ExosystemConfig()
        exploration = exploration if exploration is not None else ExplorationConfig()
        if learner is None or learner.method != "fixed":
            raise ValueError(f"FixedImpedance needs learner.method 'fixed' (with learner.fixed_gain or "
                             f"learner.fixed_design), got {None if learner is None else learner.method!r}")
        size = 1 + exosystem.m
        if learner.fixed_design is not None:
            guess = learner.fixed_design
            L, P = cascade_design(guess.Ce, guess.Ke, T, learner.S, learner.R, learner.gamma, exosystem.Wd_matrix,
                                  exosystem.Ud_matrix)
        else:
            L, P = require_shape("learner.fixed_gain", learner.fixed_gain, (size,)), np.zeros((size, size))
        self.fixed_gain = np.array(L, dtype=float).reshape(size)
        self.fixed_gain.setflags(write=False)
        self.value_matrix = np.array(P, dtype=float)
        self.value_matrix.setflags(write=False)
        self._gain_list = self.fixed_gain.tolist()
        super().__init__(exosystem, exploration, learner, T, 0, lambda: np.zeros(0))

    def describe(self) -> str:
        """``the constant gain [-1.421, 1.909] (learner.fixed_design Ke = 0.8 N/m, Ce = 0.22 N s/m)``."""
        return constant_gain_text(self.fixed_gain, self.learner_config)

    def _axis_gains(self, context, state):
        return [list(self._gain_list) for _ in range(self.n_axes)]

    def _axis_gains_arrays(self, context):
        return [self.fixed_gain] * self.n_axes

    def _axis_costs_to_go(self, context, state, etas, forces):
        return [float(np.asarray(eta) @ self.value_matrix @ np.asarray(eta)) for eta in etas]

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        x = self._position.Eval(context)
        limit = self.learner_config.max_state
        for axis, value in enumerate(x.tolist()):
            if not abs(value) <= limit:
                raise LearnerDivergedError(
                    f"FixedImpedance axis {axis} at t = {context.get_time():.2f} s: closed loop unstable: |x| = "
                    f"{abs(value):.3g} m exceeded learner.max_state = {limit:g} m: {self.describe()} does not "
                    f"stabilise this environment")
        super()._update(context, discrete_state)


def learned_impedance(exosystem: ExosystemConfig, learner: LearnerConfig, exploration: ExplorationConfig,
                      T: float) -> QLearningImpedance | FixedImpedance:
    """The learned loop's impedance block of ``learner.method``: :class:`FixedImpedance` for "fixed", else
    :class:`QLearningImpedance`. Same ports: one wiring for both."""
    block = FixedImpedance if learner.method == "fixed" else QLearningImpedance
    return block(exosystem, learner, exploration, T)

"""Impedance adaptation blocks: Q-learning (model-free) and its LQR twin (knows the environment).

Both blocks see, per Cartesian axis i, the augmented state ``eta_i(k) = [x_i(k); sigma_i(k)]``
(eq. 12) and command the interaction force ``fe_i(k) = -Lbar_i eta_i(k) + e_i(k)`` (eq. 16, 39),
where ``e_i(k) = a_i(k) w_i(k)`` is exploration: ``w`` comes from one seeded
:class:`~systems.qlearning.ExplorationSignal` shared by both blocks, ``a`` from each block's own
:class:`~systems.qlearning.ExplorationScheduler` (fit on that loop's own measurements). Built the
same way, the two loops can run side by side on the same environment profile and exploration.

The blocks are thin: learning is :class:`~systems.qlearning.AxisLearner`, the DARE is
:func:`~systems.qlearning.discounted_lqr_gain`. Memory is one flat discrete-state vector per
block, updated at period ``T``; per axis it holds ``[learner | scheduler | eta(k-1) | fe(k-1) | valid]``.

Ports (n = number of axes, m = exosystem dimension):
- inputs ``position`` x(k) (n), ``sigma`` (n m), and for :class:`LqrImpedance` ``oracle``
  [Ae..., Be...] (2n);
- outputs ``interaction_force`` fe(k) (n; direct feedthrough from ``position``), ``gain`` (n (1+m),
  Lbar per axis), ``cost_to_go`` (n; z'Hz of Fig. 5, eta'P eta for LQR).
"""
from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem, ValueProducer

from systems.environment import sample_index
from systems.exosystem import ExosystemConfig
from systems.qlearning import (
    AxisLearner,
    ExplorationConfig,
    ExplorationScheduler,
    ExplorationSignal,
    LearnerConfig,
    augmented_system,
    augmented_weights,
    discounted_lqr_gain,
    exogenous_lqr_gain,
)
from systems.validation import require_positive


class LearnerDivergedError(RuntimeError):
    """Raised when a learner's memory becomes unusable (non-finite, or H_uu never positive)."""


class _ImpedanceBlock(LeafSystem):
    """Shared ports, exploration and transition memory of the two impedance blocks.

    The discrete state is one row per axis, read as an ``(n_axes, axis_size)`` view. Per tick
    (docs/performance.md): fe(k) is computed once by the ``interaction_force`` output (Drake caches
    it); ``cost_to_go`` and the discrete update read that cached value.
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
        # one axis row: [learner | scheduler | eta(k-1) | fe(k-1) | valid]
        self._learner_slice = slice(0, learner_state_size)
        self._sched_slice = slice(learner_state_size, learner_state_size + self._scheduler.state_size)
        self._eta_slice = slice(self._sched_slice.stop, self._sched_slice.stop + self.eta_size)
        self._fe_index = self._eta_slice.stop
        self._valid_index = self._fe_index + 1
        self._axis_size = self._valid_index + 1
        row = np.concatenate([np.asarray(initial_learner_state(), dtype=float), self._scheduler.initial_state(),
                              np.zeros(self.eta_size), [0.0, 0.0]])
        self._position = self.DeclareVectorInputPort("position", n)
        self._sigma = self.DeclareVectorInputPort("sigma", n * m)
        self.DeclareDiscreteState(np.tile(row, n))
        self.DeclarePeriodicDiscreteUpdateEvent(self.T, 0.0, self._update)
        self._declare_extra_inputs()
        # one cache entry per tick holds (eta(k), fe(k)) of every axis: the three readers (the
        # force and cost-to-go outputs, the update) evaluate it instead of the inputs and the law
        tick_tickets = {self.xd_ticket(), self.time_ticket(), self._position.ticket(), self._sigma.ticket(),
                        *self._extra_tickets()}
        self._tick = self.DeclareCacheEntry(
            description="tick", value_producer=ValueProducer(allocate=lambda: AbstractValue.Make(None),
                                                             calc=self._calc_tick),
            prerequisites_of_calc=tick_tickets)
        self.DeclareVectorOutputPort("interaction_force", n, self._calc_force,
                                     prerequisites_of_calc={self._tick.ticket()})
        self.DeclareVectorOutputPort("gain", n * self.eta_size, self._calc_gain,
                                     prerequisites_of_calc={self.xd_ticket(), *self._gain_tickets()})
        self.DeclareVectorOutputPort("cost_to_go", n, self._calc_cost_to_go,
                                     prerequisites_of_calc={self._tick.ticket()})

    # -- hooks ------------------------------------------------------------------------------------
    def _declare_extra_inputs(self) -> None:
        """Subclasses declare further input ports here (before the output ports)."""

    def _extra_tickets(self) -> tuple:
        return ()

    def _gain_tickets(self) -> tuple:
        """Prerequisites of the gain besides the discrete state (the LQR gain reads the oracle)."""
        return ()

    def _gains(self, context: Context, axes: np.ndarray) -> np.ndarray:
        """Lbar_i per axis, shape (n_axes, 1 + m) (``axes``: the state rows)."""
        raise NotImplementedError

    def _costs_to_go(self, context: Context, axes: np.ndarray, etas: np.ndarray, forces: np.ndarray) -> list:
        raise NotImplementedError

    def _axis_learn(self, context: Context, axis: int, learner_state: np.ndarray, eta_prev: np.ndarray,
                    fe_prev: float, eta: np.ndarray) -> np.ndarray:
        return learner_state

    # -- shared math ------------------------------------------------------------------------------
    def _axes(self, context: Context) -> np.ndarray:
        """The discrete state as rows per axis, shape (n_axes, axis_size) (a read-only view)."""
        return context.get_discrete_state_vector().value().reshape(self.n_axes, self._axis_size)

    def _etas(self, context: Context) -> np.ndarray:
        """eta_i(k) = [x_i(k); sigma_i(k)] per axis (eq. 12), shape (n_axes, 1 + m)."""
        etas = np.empty((self.n_axes, self.eta_size))
        etas[:, 0] = self._position.Eval(context)
        etas[:, 1:] = self._sigma.Eval(context).reshape(self.n_axes, self.m)
        return etas

    def _calc_tick(self, context: Context, value) -> None:
        """(eta(k) (n_axes, 1 + m), fe(k) (n_axes,)) with fe_i(k) = -Lbar_i eta_i(k) + a_i(k) w_i(k)
        (eq. 16 plus exploration).

        The policy term is one numpy dot per axis: BLAS's (fused multiply-add) rounding differs
        from other summation orders in the last bit, and the learner's statistics amplify such
        differences (docs/performance.md).
        """
        axes, etas = self._axes(context), self._etas(context)
        w = self._signal.unit_list(sample_index(context.get_time(), self.T))
        amplitude, sched = self._scheduler.amplitude, self._sched_slice
        forces = np.array([-float(L @ eta) + amplitude(row[sched]) * w_i
                           for L, eta, row, w_i in zip(self._gains(context, axes), etas, axes, w)])
        value.set_value((etas, forces))

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        axes = self._axes(context)
        new = axes.copy()
        etas, forces = self._tick.Eval(context)
        learner, sched, eta_slice, fe_index = self._learner_slice, self._sched_slice, self._eta_slice, self._fe_index
        for i, (row, eta) in enumerate(zip(axes, etas)):
            if row[self._valid_index] > 0.5:   # a previous transition exists
                eta_prev, fe_prev = row[eta_slice], float(row[fe_index])
                if self._learner_size:
                    new[i, learner] = self._axis_learn(context, i, row[learner], eta_prev, fe_prev, eta)
                new[i, sched] = self._scheduler.update(row[sched], eta_prev[0], fe_prev, float(eta[0]))
        new[:, eta_slice] = etas
        new[:, fe_index] = forces
        new[:, self._valid_index] = 1.0
        if not math.isfinite(float(new.sum())) and not np.all(np.isfinite(new)):
            raise LearnerDivergedError(
                f"{type(self).__name__}: non-finite memory at t = {context.get_time():.2f} s "
                f"(sample {sample_index(context.get_time(), self.T)})")
        discrete_state.set_value(new.reshape(-1))

    def _calc_force(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._tick.Eval(context)[1])

    def _calc_gain(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._gains(context, self._axes(context)).reshape(-1))

    def _calc_cost_to_go(self, context: Context, output: BasicVector) -> None:
        etas, forces = self._tick.Eval(context)
        output.SetFromVector(self._costs_to_go(context, self._axes(context), etas, forces))

    def learner_states(self, context: Context) -> list[np.ndarray]:
        """Per-axis learner memory (views of the block's discrete state in ``context``)."""
        return list(self._axes(context)[:, self._learner_slice])


class QLearningImpedance(_ImpedanceBlock):
    """Model-free impedance adaptation (Section 3.2): one :class:`AxisLearner` per Cartesian axis."""

    def __init__(self, exosystem: ExosystemConfig | None = None, learner: LearnerConfig | None = None,
                 exploration: ExplorationConfig | None = None, T: float = 0.01):
        exosystem = exosystem if exosystem is not None else ExosystemConfig()
        learner = learner if learner is not None else LearnerConfig()
        exploration = exploration if exploration is not None else ExplorationConfig()
        self.learner = AxisLearner(learner, exosystem.Wd_matrix, exosystem.Ud_matrix)
        super().__init__(exosystem, exploration, learner, T, self.learner.state_size, self.learner.initial_state)

    def _gains(self, context, axes):
        return axes[:, self.learner._L]

    def _costs_to_go(self, context, axes, etas, forces):
        return self.learner.cost_to_go_axes(axes[:, self._learner_slice], etas, forces)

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
        self._Sbar, self._R = augmented_weights(learner.S, learner.R, exosystem.Ud_matrix)
        self._memo: dict[tuple[float, float], tuple[np.ndarray, np.ndarray]] = {}
        self._last_oracle: tuple | None = None
        super().__init__(exosystem, exploration, learner, T, 0, lambda: np.zeros(0))

    def _declare_extra_inputs(self) -> None:
        self._oracle = self.DeclareVectorInputPort("oracle", 2 * self.n_axes)

    def _extra_tickets(self) -> tuple:
        return (self._oracle.ticket(),)

    def lqr(self, Ae: float, Be: float) -> tuple[np.ndarray, np.ndarray]:
        """Frozen-time discounted LQR gain and value matrix for one axis (memoised on (Ae, Be))."""
        L, P = self._lqr_entry(float(Ae), float(Be))
        return L.copy(), P.copy()

    def _lqr_entry(self, Ae: float, Be: float) -> tuple[np.ndarray, np.ndarray]:
        """(L, P) memoised on (Ae, Be) (the last 64 pairs).

        gamma < 1: the block-structured closed form :func:`~systems.qlearning.exogenous_lqr_gain`
        (stabilisability is structural there: Be != 0 and sqrt(gamma) |eig Wd| < 1, so no PBH
        test per sample); otherwise the general :func:`~systems.qlearning.discounted_lqr_gain`.
        """
        key = (Ae, Be)
        value = self._memo.get(key)
        if value is None:
            if len(self._memo) > 64:
                self._memo.clear()
            config = self.learner_config
            L = None
            if config.gamma < 1.0:
                try:
                    L, P = exogenous_lqr_gain(Ae, Be, self._Wd, self._Ud, config.S, config.R, config.gamma)
                except ValueError:
                    L = None
            if L is None:
                A, B = augmented_system(Ae, Be, self._Wd)
                L, P = discounted_lqr_gain(A, B, self._Sbar, self._R, config.gamma)
            value = self._memo[key] = (np.asarray(L, dtype=float).reshape(-1), np.asarray(P, dtype=float))
        return value

    def _gain_tickets(self) -> tuple:
        return (self._oracle.ticket(),)

    def _oracle_lqr(self, context) -> tuple[np.ndarray, np.ndarray]:
        """(L (n_axes, 1+m), P (n_axes, 1+m, 1+m)) of this sample's oracle; the oracle is read by
        three outputs per tick, so the stacked result is kept for the last oracle value."""
        oracle = tuple(self._oracle.Eval(context).tolist())
        if self._last_oracle is None or self._last_oracle[0] != oracle:
            n = self.n_axes
            entries = [self._lqr_entry(oracle[i], oracle[n + i]) for i in range(n)]
            self._last_oracle = (oracle, np.array([L for L, _ in entries]), np.array([P for _, P in entries]))
        return self._last_oracle[1], self._last_oracle[2]

    def _gains(self, context, axes):
        return self._oracle_lqr(context)[0]

    def _costs_to_go(self, context, axes, etas, forces):
        P = self._oracle_lqr(context)[1]
        return np.einsum("ai,aij,aj->a", etas, P, etas)

"""Impedance adaptation by Q-learning, per Cartesian axis (paper sections 3.1-3.2, eqs. 8-39).

Plain numpy math; the Drake block (``systems/impedance.py``) is a thin wrapper that stores the
flat state vectors of :class:`AxisLearner` and :class:`ExplorationScheduler` as discrete state.
Only :func:`discounted_lqr_gain` uses pydrake (``DiscreteAlgebraicRiccatiEquation``).

Per axis (the environment and the cost are decoupled per axis, docs/theory.md §4 / erratum E3):

- environment eq. (1): ``x(k+1) = Ae(k) x(k) + Be(k) fe(k)`` (unknown to the learner);
- exosystem eq. (7): ``sigma(k+1) = Wd sigma(k)``, ``xd = Ud sigma`` (sigma in R^m, known);
- augmented state eq. (12)-(14): ``eta = [x; sigma]`` (dim 1 + m), ``A = blkdiag(Ae, Wd)``,
  ``B = [Be; 0]``; weights eq. (13) ``Sbar = [[S, -S Ud], [-Ud' S, Ud' S Ud]]``, ``Rbar = R``;
- policy eq. (16)/(27): ``fe = -L eta`` (+ exploration), ``L = H_uu^-1 H_u,eta``;
- Q-function eq. (21): ``Q(eta, fe) = z' H z``, ``z = [eta; fe]`` (dim p = 2 + m), parametrised
  on the *unique* quadratic monomials of z (p(p+1)/2 of them, off-diagonal parameter = 2 H_ij);
  the paper's Kronecker basis z kron z has never-excited directions (erratum E3).
- discounted cost (erratum E2): ``sum gamma^i r``, ``r = eta' Sbar eta + R fe^2``, because with
  Wd = 1 the augmented pair is not stabilisable and the undiscounted cost is infinite.

Methods (:class:`LearnerConfig.method`):

- ``"lstdq"`` (default, docs/theory.md §4 / erratum E4): exponentially forgotten statistics
  ``G = sum alpha^(k-i) phi phi'``, ``F = sum alpha^(k-i) phi psi(eta_next)'``,
  ``c = sum alpha^(k-i) phi r``; each step LSTD-Q policy evaluation
  ``(G - gamma F C(L)') theta = c`` of the current greedy policy, then policy improvement with a
  low-pass ``L <- soft L + (1 - soft) L_greedy``, accepted only when ``H_uu > 0``. Default
  ``memory="adaptive"``: alpha and soft follow the measured drift of L, the step is clipped to a
  multiple of its running RMS and the low-pass carries a trend (Holt); docs/environment_study.md.
- ``"vi_stat"``: one value-iteration sweep per step on the same statistics,
  ``G theta_new = c + gamma F C(L)' theta_old``.
- ``"paper"``: the paper's per-step exponentially weighted RLS value iteration, eqs. (30)-(38),
  with the fixes of E3 (unique basis, per-axis learner, N square of the parameter dimension,
  scalar alpha in eq. 36) and the discount of E2. Fragile (docs/theory.md §4, erratum E4); kept so that users
  can see it (``scripts/study_exploration.py``, ``docs/exploration_study.md``).
- ``"fixed"``: no learning, a constant impedance (``LearnerConfig.fixed_gain``, or the frozen-time LQR
  gain of ``LearnerConfig.fixed_design``, an :class:`EnvironmentGuess`); the blocks are
  ``systems.impedance.FixedImpedance`` and ``systems.position_learner.FixedPositionPolicy``, the
  baselines it is measured by ``systems.fixed_impedance`` (docs/adaptation_study.md).

Modules, by concern (every public name is importable from ``systems.qlearning``):

- :mod:`systems.qlearning.config`: :class:`LearnerConfig`, :class:`ExplorationConfig`;
- :mod:`systems.qlearning.lqr`: the augmented problem (eqs. 12-15) and the discounted LQR reference
  (:func:`discounted_lqr_gain`, its closed form :func:`exogenous_lqr_gain`, :func:`lqr_q_matrix`);
- :mod:`systems.qlearning.qfunction`: :class:`QuadraticBasis`, the policy map C(L), the greedy policy (eq. 27);
- :mod:`systems.qlearning.exploration`: :class:`ExplorationSequence`, :class:`ExplorationSignal`,
  :class:`ExplorationScheduler`;
- :mod:`systems.qlearning.learner`: :class:`AxisLearner`.
"""
from systems.qlearning.config import (EXPLORATION_KINDS, MEMORY_KINDS, METHODS, EnvironmentGuess, ExplorationConfig,
                                      LearnerConfig)
from systems.qlearning.exploration import ExplorationScheduler, ExplorationSequence, ExplorationSignal
from systems.qlearning.learner import AxisLearner
from systems.qlearning.lqr import (
    augmented_system,
    augmented_weights,
    axis_lqr_gain,
    discounted_lqr_gain,
    exogenous_lqr_gain,
    exosystem_matrices,
    lqr_q_matrix,
    stage_cost,
)
from systems.qlearning.qfunction import PolicyMap, QuadraticBasis, greedy_gain

__all__ = [
    "EXPLORATION_KINDS",
    "METHODS",
    "MEMORY_KINDS",
    "AxisLearner",
    "EnvironmentGuess",
    "ExplorationConfig",
    "ExplorationScheduler",
    "ExplorationSequence",
    "ExplorationSignal",
    "LearnerConfig",
    "PolicyMap",
    "QuadraticBasis",
    "augmented_system",
    "augmented_weights",
    "axis_lqr_gain",
    "discounted_lqr_gain",
    "exogenous_lqr_gain",
    "exosystem_matrices",
    "greedy_gain",
    "lqr_q_matrix",
    "stage_cost",
]

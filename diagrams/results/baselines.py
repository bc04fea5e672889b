"""metrics.json's ``baselines`` of every run, per axis: what adapting buys against a constant impedance.

For each learned axis, over the run's evaluation window (``diagrams.results.metrics.evaluation_window``:
the second environment period of a sinusoid, else the second half), on the logged profile Ce(k), Ke(k):

- ``learned_loop``: the loop that ran (the learner, or ``learner.method = "fixed"``'s constant), its logged
  gains in the oracle's criterion, whether every frozen closed loop is stable, and its realized cost over the
  window relative to the LQR / oracle twin of the same run (the cascade's ``cost_ratio_vs_lqr`` and contact
  mode's ``cost_ratio_vs_oracle`` restricted to the window);
- ``best_constant``: the constant impedance best in hindsight (it needs the whole profile in advance);
- ``mean_environment``: the LQR design for the window's mean (Ke, Ce);
- ``misestimated_x0.2`` .. ``misestimated_x5``: designs for that environment misestimated by the factor
  (Ke and Ce scaled together).

Each constant has ``gain`` (the mode's convention: the cascade's Lbar with fe = -Lbar eta, contact mode's K
with a = K eta), ``oracle_criterion_ratio`` (sum_k eta0' P_k eta0 over every :data:`CRITERION_STRIDE`-th
sample of the window, over the oracle's; null where the discounted cost diverges), ``stable`` (spectral radius
< 1 of the plant's frozen closed loop at every sample of the window), ``max_spectral_radius``, and
``realized_cost_ratio``: the fixed-gain twin under the run's exploration over the oracle twin, both simulated
on the sampled model (the cascade: ``systems.sampled_cascade.twin_costs``, which reproduces the LQR twin's log;
contact mode: ``systems.fixed_impedance.stage_costs``, the tip reaching its reference), null for an unstable
constant (not simulated). The math is :mod:`systems.constant_policy`; docs/adaptation_study.md.
"""
from __future__ import annotations

import numpy as np

from diagrams.results.metrics import AXIS_NAMES, CartesianResult, evaluation_window, stage_costs
from systems.constant_policy import BaselineProblem, constant_baselines, policy_entry
from systems.fixed_impedance import SampledContact, contact_baseline_problem
from systems.qlearning import ExplorationSignal
from systems.sampled_cascade import SampledCascade, cascade_baseline_problem

#: the criterion is summed over every CRITERION_STRIDE-th sample of the window (the profile varies slowly)
CRITERION_STRIDE = 10


def baselines_table(problem: BaselineProblem, window: slice, learned_K: np.ndarray, method: str,
                    learned_ratio: float | None) -> dict:
    """The axis' ``baselines``: the window, the criterion's samples and eta0, the learned loop (its gains
    ``learned_K`` (N, n) per sample in the policy convention u = K eta, the run's ``method``, its realized cost
    over the oracle twin's ``learned_ratio``) and the constants (:func:`systems.constant_policy.constant_baselines`)."""
    learned = policy_entry(problem, learned_K[window], problem.oracle_criterion(), learned_ratio)
    return {"evaluation_window_samples": [int(window.start), int(window.stop)],
            "criterion_stride_samples": int(problem.stride), "eta0": [float(v) for v in problem.eta0],
            "learned_loop": {"method": method, **learned}, **constant_baselines(problem)}


def cascade_problem(result: CartesianResult, axis: int, unit: np.ndarray, window: slice) -> BaselineProblem:
    """The baseline problem of one cascade axis from the run's logs (``unit``: the exploration's u(k) (N,))."""
    config = result.config
    learner, log = config.learner, result.learned
    sampled = SampledCascade(log.Ce[:, axis], log.Ke[:, axis], result.sigma[:, axis, :], unit, config.T, learner.S,
                             learner.R, learner.gamma, config.exploration, config.exosystem.Wd_matrix,
                             config.exosystem.Ud_matrix, float(config.environment.x0[axis]))
    oracle = result.lqr.gain[:, axis, :] if result.lqr is not None else None
    return cascade_baseline_problem(sampled, window, CRITERION_STRIDE, oracle)


def exploration_units(config, n: int, n_axes: int) -> np.ndarray:
    """u(k) (n, n_axes): the unit exploration signal the run's loops shared (``ExplorationSignal``)."""
    signal = ExplorationSignal(config.exploration, n_axes)
    return np.array([signal.unit(k) for k in range(n)]).reshape(n, n_axes)


def cascade_axis_baselines(result: CartesianResult, axis: int, window: slice, unit: np.ndarray
                           ) -> tuple[dict, BaselineProblem]:
    """The ``baselines`` of cascade axis ``axis`` over ``window`` (``unit``: its u(k) (N,)) and its problem."""
    config = result.config
    learner, Ud = config.learner, config.exosystem.Ud_matrix
    problem = cascade_problem(result, axis, unit, window)
    learned_cost = stage_costs(result.learned, result.sigma, learner.S, learner.R, Ud)[window, axis]
    if result.lqr is not None:
        oracle_cost = np.sum(stage_costs(result.lqr, result.sigma, learner.S, learner.R, Ud)[window, axis])
    else:
        oracle_cost = problem.realized(None)
    ratio = float(np.sum(learned_cost) / oracle_cost)
    return baselines_table(problem, window, -result.learned.gain[:, axis, :], learner.method, ratio), problem


def cascade_baselines(result: CartesianResult, window: slice | None = None) -> dict:
    """axis name -> its ``baselines`` (module docstring) of a cascade run (``window`` default the run's
    evaluation window)."""
    n, n_axes = len(result.t), result.learned.position.shape[1]
    window = evaluation_window(result.config, n) if window is None else window
    unit = exploration_units(result.config, n, n_axes)
    return {AXIS_NAMES[axis]: cascade_axis_baselines(result, axis, window, unit[:, axis])[0]
            for axis in range(n_axes)}


def sampled_contact(result, axis: int) -> SampledContact:
    """Contact axis ``axis`` of a :class:`diagrams.results.contact_metrics.ContactResult` on the sampled model:
    the logged profile, the learned loop's exploration, the run's weights and reference limits."""
    config, learned, contact = result.config, result.loops["learned"], result.contact
    learner = config.learner
    return SampledContact(result.Ce[:, axis], result.Ke[:, axis], learned.exploration[:, axis],
                          result.sigma[:, axis, :], config.T, learner.S, learner.R, learner.gamma,
                          config.exosystem.Wd_matrix, config.exosystem.Ud_matrix, 0.0, contact.max_step_m,
                          contact.max_step_change_m)


def contact_baselines(result, axis: int, window: slice, learned_ratio: float | None) -> dict:
    """The ``baselines`` of contact axis ``axis`` (a :class:`diagrams.results.contact_metrics.ContactResult`)
    on :func:`sampled_contact`; ``learned_ratio`` the learned loop's cost over the oracle twin's over ``window``
    (None without the twin)."""
    learned, learner = result.loops["learned"], result.config.learner
    problem = contact_baseline_problem(sampled_contact(result, axis), window, CRITERION_STRIDE,
                                       result.oracle_gain[:, axis, :])
    return baselines_table(problem, window, learned.gain[:, axis, :], learner.method, learned_ratio)


__all__ = ["CRITERION_STRIDE", "baselines_table", "cascade_axis_baselines", "cascade_baselines", "cascade_problem",
           "contact_baselines", "exploration_units", "sampled_contact"]

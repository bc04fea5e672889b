"""Fixed-impedance baselines of contact mode: does adapting beat a well-chosen constant impedance?

Plain numpy, on the sampled contact model of docs/contact.md ("The oracle"): per axis, with the
position policy a(k) = K(k) [x(k); sigma(k)] + e(k) under the run's exploration e(k) and the tip
reaching it (x(k+1) = a(k)), the force averaged over the sample and the stage cost are::

    fe(k) = -(Ce(k) (a - x) / T + Ke(k) (x + a) / 2),     r(k) = S (x - Ud sigma)^2 + R fe^2   (eq. 9)

Three policies are evaluated on the same exploration and environment profile:

- ``oracle``: the frozen-time oracle K*(k) = :func:`systems.contact_learning.contact_oracle_gain` of
  (Ce(k), Ke(k)) (knows the environment at every sample);
- ``best_constant``: the constant K minimising the run's *oracle cost* over the evaluation window,
  in hindsight from the known profile: sum_k J_k(K), J_k(K) = eta0' P_k(K) eta0 the discounted
  infinite-horizon cost of the frozen environment k under a = K eta (the criterion the oracle
  minimises at every sample; P_k from the discounted Lyapunov equation
  ``P = Qc + gamma Acl' P Acl``, Acl = A + B K, Qc = Q + N K + K' N' + K' R_a K; the criterion, the
  Lyapunov solve and the search are :mod:`systems.constant_policy`'s, shared with the cascade),
  Nelder-Mead from the mean-damping oracle;
- ``mean_damping``: the oracle gain of the profile's mean (Ce, Ke), held constant.

Each policy's accumulated stage cost under the run's exploration is reported relative to the
oracle policy's (``cost_ratio_vs_oracle``), the number the learner's run reports for itself
(``diagrams.results.contact_metrics``), and its oracle cost relative to the oracle's
(``oracle_cost_ratio``, >= 1 by construction). Not a baseline: the constant K that minimises the
realized cost *including* the exploration, which knows the exploration sequence and cancels it
(docs/contact.md).

:func:`contact_baseline_problem` poses one axis for :func:`systems.constant_policy.constant_baselines`
(metrics.json's ``baselines``: best constant, mean environment, misestimated designs; docs/adaptation_study.md).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from systems.constant_policy import BaselineProblem, best_constant, criterion, policy_values, stack_profile
from systems.contact_learning import contact_lqr_data, contact_oracle_gain, limit_reference
from systems.qlearning.config import EnvironmentGuess
from systems.validation import require_positive


@dataclass(frozen=True)
class SampledContact:
    """One axis of a run on the sampled model: profile Ce(k), Ke(k) [N s/m, N/m] (N,), exploration
    e(k) [m] (N,), exosystem state sigma(k) [m] (N, m), weights, sample period, x(0) [m] and the
    optional reference limits (max_step, max_step_change [m]; None: no limit)."""

    Ce: np.ndarray
    Ke: np.ndarray
    exploration: np.ndarray
    sigma: np.ndarray
    T: float
    S: float
    R: float
    gamma: float
    Wd: object = 1.0
    Ud: object = 1.0
    x0: float = 0.0
    max_step: float | None = None
    max_step_change: float | None = None

    def __post_init__(self) -> None:
        n = len(self.exploration)
        for name in ("Ce", "Ke", "exploration"):
            value = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if value.shape != (n,) or not np.all(np.isfinite(value)):
                raise ValueError(f"{name} must be finite with one value per sample ({n}), got shape {value.shape}")
            object.__setattr__(self, name, value)
        sigma = np.asarray(self.sigma, dtype=float).reshape(n, -1)
        object.__setattr__(self, "sigma", sigma)
        object.__setattr__(self, "Ud", np.asarray(self.Ud, dtype=float).reshape(1, sigma.shape[1]))
        require_positive("T", self.T)
        if np.any(self.Ce < 0) or np.any(self.Ke <= 0):
            raise ValueError("environment: the medium needs Ce >= 0 and Ke > 0")


def stage_costs(problem: SampledContact, gains) -> np.ndarray:
    """r(k) (N,) of the policy ``gains`` (1 + m,) constant or (N, 1 + m) per sample."""
    p = problem
    n = len(p.exploration)
    gains = np.broadcast_to(np.asarray(gains, dtype=float), (n, 1 + p.sigma.shape[1]))
    limited = p.max_step is not None
    x, xr, step = float(p.x0), float(p.x0), 0.0
    costs = np.empty(n)
    target_sigma = p.sigma @ p.Ud[0]
    for k in range(n):
        a = gains[k, 0] * x + gains[k, 1:] @ p.sigma[k] + p.exploration[k]
        if limited:
            a = limit_reference(xr, step, a, p.max_step, p.max_step_change)
            step, xr = a - xr, a
        force = -(p.Ce[k] * (a - x) / p.T + p.Ke[k] * (x + a) / 2.0)
        error = x - target_sigma[k]
        costs[k] = p.S * error * error + p.R * force * force
        x = a
    return costs


def oracle_gains(problem: SampledContact) -> np.ndarray:
    """K*(k) (N, 1 + m): the frozen-time oracle of every sample (memoised on distinct (Ce, Ke))."""
    p = problem
    memo: dict = {}
    gains = np.empty((len(p.Ce), 1 + p.sigma.shape[1]))
    for k, key in enumerate(zip(p.Ce.tolist(), p.Ke.tolist())):
        if key not in memo:
            memo[key] = contact_oracle_gain(key[0], key[1], p.T, p.S, p.R, p.gamma, p.Wd, p.Ud)
        gains[k] = memo[key]
    return gains


def mean_damping_gain(problem: SampledContact) -> np.ndarray:
    """The oracle gain of the profile's mean (Ce, Ke) (1 + m,)."""
    p = problem
    return contact_oracle_gain(float(np.mean(p.Ce)), float(np.mean(p.Ke)), p.T, p.S, p.R, p.gamma, p.Wd, p.Ud)


def lqr_profile(problem: SampledContact, index) -> tuple[np.ndarray, ...]:
    """(A, B, Q, R_a, N) of the samples ``index`` stacked (k, ., .) (``contact_lqr_data``)."""
    p = problem
    return stack_profile(contact_lqr_data(p.Ce[k], p.Ke[k], p.T, p.S, p.R, p.Wd, p.Ud) for k in index)


def oracle_costs(problem: SampledContact, K, eta0, index, profile: tuple | None = None) -> np.ndarray:
    """J_k(K) = eta0' P_k(K) eta0 at the samples ``index`` (the oracle's criterion, module docstring;
    :func:`systems.constant_policy.criterion`, inf where the discounted cost diverges)."""
    profile = lqr_profile(problem, index) if profile is None else profile
    return criterion(profile, K, problem.gamma, eta0)


def best_constant_gain(problem: SampledContact, window: slice = slice(None), eta0=None, stride: int = 10,
                       tolerance: float = 1e-10) -> np.ndarray:
    """The constant K (1 + m,) minimising sum_k J_k(K) over every ``stride``-th sample of ``window``
    (eta0 default [0; sigma(0)]: the approach to the set point), Nelder-Mead from the mean-damping oracle
    (:func:`systems.constant_policy.best_constant`)."""
    index = np.arange(len(problem.Ce))[window][::stride]
    eta0 = np.concatenate([[0.0], problem.sigma[0]]) if eta0 is None else np.asarray(eta0, dtype=float)
    return best_constant(lqr_profile(problem, index), problem.gamma, eta0, [mean_damping_gain(problem)], tolerance)


def contact_baseline_problem(problem: SampledContact, window: slice = slice(None), stride: int = 10,
                             oracle=None) -> BaselineProblem:
    """The :class:`systems.constant_policy.BaselineProblem` of one contact axis: the criterion on every
    ``stride``-th sample of ``window``, eta0 = [0; sigma(0)], the mean (Ke, Ce) of the window, the design
    :func:`contact_oracle_gain` of a guess, and realized costs over ``window`` by :func:`stage_costs` on
    the sampled model under the run's exploration (the oracle twin: ``oracle`` (N, 1 + m), the per-sample
    oracle gains when the caller has them, else :func:`oracle_gains`)."""
    p = problem
    index = np.arange(len(p.Ce))[window][::stride]
    every = oracle_gains(p) if oracle is None else np.asarray(oracle, dtype=float).reshape(len(p.Ce), -1)

    def design(guess: EnvironmentGuess) -> np.ndarray:
        return contact_oracle_gain(guess.Ce, guess.Ke, p.T, p.S, p.R, p.gamma, p.Wd, p.Ud)

    def realized(K) -> float:
        return float(np.sum(stage_costs(p, every if K is None else K)[window]))

    mean = EnvironmentGuess(float(np.mean(p.Ke[window])), float(np.mean(p.Ce[window])))
    count = len(p.Ce[window])
    plant = (np.zeros(count), np.ones(count))                            # x(k+1) = a at every sample
    return BaselineProblem(lqr_profile(p, index), p.gamma, np.concatenate([[0.0], p.sigma[0]]), every[index], plant,
                           stride, mean, design, realized, lambda K: list(K))


def fixed_impedance_baselines(problem: SampledContact, window: slice = slice(None), stride: int = 10,
                              oracle=None) -> dict:
    """Accumulated stage cost over ``window`` under the run's exploration of the oracle, best-constant
    and mean-damping policies, each one's ratio to the oracle policy's, and their oracle-cost ratios
    (JSON-ready). ``oracle``: the per-sample oracle gains (N, 1 + m) when the caller has them (the run logs
    them), else :func:`oracle_gains`."""
    every = oracle_gains(problem) if oracle is None else np.asarray(oracle, dtype=float).reshape(len(problem.Ce), -1)
    oracle_cost = float(np.sum(stage_costs(problem, every)[window]))
    index = np.arange(len(problem.Ce))[window][::stride]
    eta0 = np.concatenate([[0.0], problem.sigma[0]])
    profile = lqr_profile(problem, index)
    frozen = oracle_gains(SampledContact(problem.Ce[index], problem.Ke[index], problem.exploration[index],
                                         problem.sigma[index], problem.T, problem.S, problem.R, problem.gamma,
                                         problem.Wd, problem.Ud))
    oracle_J = float(np.sum(criterion(profile, frozen, problem.gamma, eta0)))
    result = {"oracle": {"cost": oracle_cost, "cost_ratio_vs_oracle": 1.0, "oracle_cost_ratio": 1.0}}
    for name, K in (("best_constant", best_constant_gain(problem, window, eta0, stride)),
                    ("mean_damping", mean_damping_gain(problem))):
        cost = float(np.sum(stage_costs(problem, K)[window]))
        J = float(np.sum(oracle_costs(problem, K, eta0, index, profile)))
        result[name] = {"K": K.tolist(), "cost": cost, "cost_ratio_vs_oracle": cost / oracle_cost,
                        "oracle_cost_ratio": J / oracle_J}
    return result


__all__ = ["SampledContact", "best_constant_gain", "contact_baseline_problem", "fixed_impedance_baselines", "lqr_profile",
           "mean_damping_gain", "oracle_costs", "oracle_gains", "policy_values", "stage_costs"]

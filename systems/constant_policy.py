"""A constant impedance measured against adapting: the oracle's criterion of a constant policy over a profile
of frozen environments, its stability, the best constant in hindsight and the baselines table (plain numpy).

Both modes pose, at every sample k, a frozen discounted LQ problem of one axis on ``eta = [x; sigma]``::

    eta+ = A_k eta + B_k u,    r = eta' Q_k eta + 2 eta' N_k u + u' R_k u,    cost sum gamma^t r

(the cascade: u = fe, N = 0, eqs. 12-15; contact mode: u = a the next position, with the cross term of
docs/theory.md §10). A *profile* is the tuple ``(A, B, Q, R, N)`` of such problems stacked over samples
((k, n, n), (k, n, 1), (k, n, n), (k, 1, 1), (k, n, 1)). A policy is ``u = K eta`` (the cascade's
``Lbar = -K``).

- :func:`policy_values`: ``P_k(K)`` of the discounted Lyapunov equation ``P = Qc + gamma Acl' P Acl``,
  ``Acl = A + B K``, ``Qc = Q + N K + K' N' + K' R K`` (inf where ``gamma rho(Acl)^2 >= 1``: no finite cost);
- :func:`criterion`: ``J_k(K) = eta0' P_k(K) eta0``, the oracle's own criterion (the oracle minimises it at
  every sample; inf where the discounted cost diverges);
- :func:`plant_radius`: the spectral radius of each frozen closed loop of the plant's state x, the block
  ``Acl_xx`` (``systems.linalg.spectral_radius``). The closed loop is block triangular,
  ``[[Acl_xx, *], [0, Wd]]``: the exosystem's modes (eig Wd, on the unit circle for a set point) are the
  reference's, no gain moves them, so *stable* means ``rho(Acl_xx) < 1`` at every sample;
- :func:`best_constant`: the constant K minimising ``sum_k J_k(K)`` (Nelder-Mead from the best of the
  candidates), the best constant in hindsight: it needs the whole profile in advance;
- :func:`constant_baselines`: the table of metrics.json's ``baselines`` (docs/adaptation_study.md).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.optimize import minimize

from systems.linalg import spectral_radius
from systems.qlearning.config import EnvironmentGuess

#: the environment guesses of the baselines: the mean environment scaled by these factors (Ke and Ce together)
MISESTIMATION_FACTORS = (0.2, 0.5, 2.0, 5.0)


def misestimated_name(factor: float) -> str:
    """``misestimated_x0.2``, ``misestimated_x2``: the baselines' key of a misestimation factor."""
    return f"misestimated_x{factor:g}"


def stack_profile(problems) -> tuple[np.ndarray, ...]:
    """``(A, B, Q, R, N)`` stacked over samples from an iterable of per-sample tuples (A, B, Q, R, N)."""
    problems = list(problems)
    return tuple(np.stack([np.asarray(p[i], dtype=float) for p in problems]) for i in range(5))


def _gains(K, count: int, n: int) -> np.ndarray:
    """K as (count, 1, n): one constant gain (n,) broadcast, or one per sample (count, n)."""
    K = np.asarray(K, dtype=float)
    return np.broadcast_to(K.reshape(-1, 1, n), (count, 1, n))


def closed_loops(profile: tuple, K) -> tuple[np.ndarray, np.ndarray]:
    """``(Acl, Qc)`` per sample (k, n, n) of the policy u = K eta (K (n,) or (k, n))."""
    A, B, Q, Ra, N = profile
    K = _gains(K, A.shape[0], A.shape[1])
    Acl = A + B @ K
    NK = N @ K
    Qc = Q + NK + np.swapaxes(NK, 1, 2) + np.swapaxes(K, 1, 2) @ Ra @ K
    return Acl, Qc


def policy_values(profile: tuple, K, gamma: float) -> np.ndarray:
    """P_k (k, n, n) of the policy u = K eta in each frozen environment of ``profile``: the discounted
    Lyapunov equation ``P = Qc + gamma Acl' P Acl`` as a linear system in vec(P) (inf when gamma rho(Acl)^2 >= 1)."""
    Acl, Qc = closed_loops(profile, K)
    n = Acl.shape[1]
    lhs = np.eye(n * n) - gamma * np.einsum("kij,klm->kjmil", Acl, Acl).reshape(-1, n * n, n * n)
    radius = spectral_radius(Acl)
    diverging = gamma * radius ** 2 >= 1.0
    P = np.empty((Acl.shape[0], n, n))
    finite = ~diverging
    if np.any(finite):
        P[finite] = np.linalg.solve(lhs[finite], Qc[finite].reshape(-1, n * n, 1)).reshape(-1, n, n)
    P[diverging] = np.inf
    return P


def criterion(profile: tuple, K, gamma: float, eta0) -> np.ndarray:
    """J_k(K) = eta0' P_k(K) eta0 (k,), inf where the discounted cost of the frozen loop diverges."""
    eta0 = np.asarray(eta0, dtype=float)
    P = policy_values(profile, K, gamma)
    values = np.full(P.shape[0], np.inf)
    finite = np.all(np.isfinite(P), axis=(1, 2))
    values[finite] = np.einsum("i,kij,j->k", eta0, P[finite], eta0)
    return values


def plant_radius(plant: tuple[np.ndarray, np.ndarray], K) -> np.ndarray:
    """Spectral radius (k,) of each frozen closed loop of the plant's state, ``Acl_xx = A_xx + B_x K_x``:
    ``plant`` = (A_xx, B_x) (k,) each, the x-row of the frozen problems (one plant state per axis),
    K (n,) constant or (k, n) per sample (K_x its first column)."""
    a, b = (np.asarray(v, dtype=float).reshape(-1) for v in plant)
    gains = np.asarray(K, dtype=float)
    Kx = gains[0] if gains.ndim == 1 else gains[:, 0]
    return spectral_radius((a + b * Kx).reshape(-1, 1, 1))


def best_constant(profile: tuple, gamma: float, eta0, candidates, tolerance: float = 1e-10) -> np.ndarray:
    """The constant K (n,) minimising ``sum_k J_k(K)``: Nelder-Mead (relative tolerances ``tolerance``) from
    the candidate (rows of ``candidates``) with the lowest finite sum. Raises ValueError when none is finite."""
    candidates = np.atleast_2d(np.asarray(candidates, dtype=float))
    sums = np.array([np.sum(criterion(profile, K, gamma, eta0)) for K in candidates])
    if not np.any(np.isfinite(sums)):
        raise ValueError("best_constant: no candidate gain has a finite criterion on the profile")
    start = candidates[int(np.argmin(sums))]
    scale = float(np.min(sums))

    def cost(K):
        return float(np.sum(criterion(profile, K, gamma, eta0))) / scale

    result = minimize(cost, start, method="Nelder-Mead",
                      options={"xatol": tolerance, "fatol": tolerance, "maxiter": 4000, "maxfev": 8000})
    return np.asarray(result.x, dtype=float)


@dataclass(frozen=True)
class BaselineProblem:
    """What the baselines of one axis need, for either mode.

    profile: the frozen problems of the criterion's samples (``stack_profile``: every ``stride``-th sample of
    the evaluation window); gamma; eta0 (n,) the criterion's initial state ([0; sigma(0)]: the approach to the
    set point); oracle (k, n) the oracle's K at those samples; plant: (A_xx, B_x) of *every* sample of the
    window (the x-row of its frozen problem: stability is checked at each); stride; mean: the mean environment
    of the window; design(guess) -> K (n,) the LQR gain
    of a frozen environment; realized(K) -> the window's accumulated stage cost of the fixed-gain twin under
    the run's exploration (K None: the oracle twin); report(K) -> the gain in the mode's own convention (the
    cascade's Lbar = -K, contact mode's K).
    """

    profile: tuple
    gamma: float
    eta0: np.ndarray
    oracle: np.ndarray
    plant: tuple
    stride: int
    mean: EnvironmentGuess
    design: Callable[[EnvironmentGuess], np.ndarray]
    realized: Callable[[np.ndarray | None], float]
    report: Callable[[np.ndarray], list]

    def oracle_criterion(self) -> float:
        """sum_k J_k(K*_k): the oracle's own criterion over the samples."""
        return float(np.sum(criterion(self.profile, self.oracle, self.gamma, self.eta0)))


def policy_entry(problem: BaselineProblem, K, oracle_criterion: float, realized_ratio: float | None) -> dict:
    """One row of the table for the policy K (constant (n,), or per sample of the window (N_w, n)): its
    criterion ratio to the oracle's (None where the discounted cost diverges), ``stable`` (rho(Acl_xx) < 1 at
    every sample of the window), the largest radius, and ``realized_ratio`` (its realized cost over the oracle
    twin's, None: not simulated)."""
    radius = plant_radius(problem.plant, K)
    at_criterion = K if np.ndim(K) == 1 else np.asarray(K, dtype=float)[::problem.stride]
    J = float(np.sum(criterion(problem.profile, at_criterion, problem.gamma, problem.eta0)))
    entry = {"oracle_criterion_ratio": J / oracle_criterion if np.isfinite(J) else None,
             "stable": bool(np.all(radius < 1.0)), "max_spectral_radius": float(np.max(radius)),
             "realized_cost_ratio": float(realized_ratio) if realized_ratio is not None and np.isfinite(realized_ratio)
             else None}
    if np.ndim(K) == 1:
        entry = {"gain": [float(v) for v in problem.report(np.asarray(K, dtype=float))], **entry}
    return entry


def _constant_entry(problem: BaselineProblem, K: np.ndarray, oracle_J: float, oracle_cost: float) -> dict:
    """:func:`policy_entry` of a constant K whose fixed-gain twin is simulated when it is stable."""
    stable = bool(np.all(plant_radius(problem.plant, K) < 1.0))
    return policy_entry(problem, K, oracle_J, problem.realized(K) / oracle_cost if stable else None)


def constant_baselines(problem: BaselineProblem, factors=MISESTIMATION_FACTORS) -> dict:
    """``best_constant``, ``mean_environment`` and ``misestimated_x<f>`` (designed for the mean environment
    with Ke and Ce scaled by f) as :func:`policy_entry` rows; the designed ones also give their ``design``."""
    oracle_J = problem.oracle_criterion()
    oracle_cost = problem.realized(None)
    designs = {"mean_environment": problem.mean}
    for factor in factors:
        designs[misestimated_name(factor)] = EnvironmentGuess(factor * problem.mean.Ke, factor * problem.mean.Ce)
    gains = {name: problem.design(guess) for name, guess in designs.items()}
    candidates = np.vstack([problem.oracle[:: max(1, len(problem.oracle) // 16)], *gains.values()])
    best = best_constant(problem.profile, problem.gamma, problem.eta0, candidates)
    table = {"best_constant": _constant_entry(problem, best, oracle_J, oracle_cost)}
    for name, K in gains.items():
        table[name] = {**_constant_entry(problem, K, oracle_J, oracle_cost),
                       "design": {"Ke": designs[name].Ke, "Ce": designs[name].Ce}}
    return table


__all__ = ["MISESTIMATION_FACTORS", "BaselineProblem", "best_constant", "closed_loops", "constant_baselines",
           "criterion", "misestimated_name", "plant_radius", "policy_entry", "policy_values", "stack_profile"]

"""The paper cascade's sampled model of one axis, for the constant-impedance twins and the baselines (numpy).

Per axis (eq. 1, 12-15): ``x(k+1) = Ae(k) x(k) + Be(k) fe(k)``, ``Ae = 1 - T Ke/Ce``, ``Be = -T/Ce``
(:func:`systems.environment.discrete_matrices`), ``sigma(k+1) = Wd sigma(k)``, stage cost
``r = S (x - Ud sigma)^2 + R fe^2``. A constant impedance ``Lbar`` commands ``fe(k) = -Lbar eta(k) + a(k) u(k)``:
``u(k)`` the run's unit exploration signal of this axis (``systems.qlearning.ExplorationSignal``, shared by the
learned loop and its LQR twin) and ``a(k)`` the amplitude of the twin's *own*
:class:`~systems.qlearning.ExplorationScheduler`, fitted on its own measurements with the Drake block's timing
(the update of tick k, on the transition k-1 -> k, follows the force of tick k). That is how the LQR twin
runs in the diagram (``systems.impedance.LqrImpedance``): :func:`twin_costs` with the frozen-time LQR gains
reproduces the twin's log (``tests/test_adaptation_baselines.py``).

:func:`cascade_baseline_problem` poses one axis for :func:`systems.constant_policy.constant_baselines`: the
policy there is ``u = K eta`` with ``K = -Lbar``; the gains it reports are Lbar, as the blocks log them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from systems.constant_policy import BaselineProblem, stack_profile
from systems.environment import discrete_matrices
from systems.qlearning import (EnvironmentGuess, ExplorationConfig, ExplorationScheduler, augmented_system,
                               augmented_weights, axis_lqr_gain, exosystem_matrices)
from systems.validation import require_positive


@dataclass(frozen=True)
class SampledCascade:
    """One axis of a cascade run on the sampled model: profile Ce(k) [N s/m], Ke(k) [N/m] (N,), exosystem
    state sigma(k) [m] (N, m), the exploration's unit signal u(k) (N,) and its configuration (the
    scheduler), sample period T [s], weights S, R, discount gamma, exosystem (Wd, Ud) and x(0) [m]."""

    Ce: np.ndarray
    Ke: np.ndarray
    sigma: np.ndarray
    unit: np.ndarray
    T: float
    S: float
    R: float
    gamma: float
    exploration: ExplorationConfig
    Wd: object = 1.0
    Ud: object = 1.0
    x0: float = 0.0

    def __post_init__(self) -> None:
        n = len(self.unit)
        for name in ("Ce", "Ke", "unit"):
            value = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if value.shape != (n,) or not np.all(np.isfinite(value)):
                raise ValueError(f"{name} must be finite with one value per sample ({n}), got shape {value.shape}")
            object.__setattr__(self, name, value)
        Wd, Ud = exosystem_matrices(self.Wd, self.Ud)
        object.__setattr__(self, "Wd", Wd)
        object.__setattr__(self, "Ud", Ud)
        object.__setattr__(self, "sigma", np.asarray(self.sigma, dtype=float).reshape(n, Wd.shape[0]))
        require_positive("T", self.T)
        if np.any(self.Ce <= 0) or np.any(self.Ke < 0):
            raise ValueError("environment: the cascade's medium needs Ce > 0 and Ke >= 0")


def cascade_design(Ce: float, Ke: float, T: float, S: float, R: float, gamma: float, Wd=1.0,
                   Ud=1.0) -> tuple[np.ndarray, np.ndarray]:
    """``(Lbar (1 + m,), P (1 + m, 1 + m))`` designed for the frozen environment (Ce [N s/m], Ke [N/m]): the LQR
    twin's gain and value matrix there (:func:`systems.qlearning.axis_lqr_gain` of ``discrete_matrices(Ce, Ke, T)``);
    the design of ``learner.fixed_design`` (``systems.impedance.FixedImpedance``) and of the baselines."""
    Wd, Ud = exosystem_matrices(Wd, Ud)
    Ae, Be = discrete_matrices(Ce, Ke, T)
    return axis_lqr_gain(Ae, Be, Wd, Ud, S, R, gamma)


def oracle_gains(problem: SampledCascade, index=None) -> np.ndarray:
    """Lbar*(k) (len(index), 1 + m): the frozen-time LQR gain of the samples ``index`` (default all),
    memoised on distinct (Ce, Ke)."""
    p = problem
    index = np.arange(len(p.Ce)) if index is None else np.asarray(index)
    memo: dict = {}
    gains = np.empty((len(index), 1 + p.Wd.shape[0]))
    for row, k in enumerate(index):
        key = (float(p.Ce[k]), float(p.Ke[k]))
        if key not in memo:
            memo[key] = axis_lqr_gain(*discrete_matrices(*key, p.T), p.Wd, p.Ud, p.S, p.R, p.gamma)[0]
        gains[row] = memo[key]
    return gains


def lqr_profile(problem: SampledCascade, index) -> tuple[np.ndarray, ...]:
    """(A, B, Q, R, N) of the samples ``index`` (eq. 13-14; N = 0), for :mod:`systems.constant_policy`."""
    p = problem
    Q, Rbar = augmented_weights(p.S, p.R, p.Ud)
    N = np.zeros((1 + p.Wd.shape[0], 1))
    rows = []
    for k in index:
        A, B = augmented_system(*discrete_matrices(p.Ce[k], p.Ke[k], p.T), p.Wd)
        rows.append((A, B, Q, Rbar, N))
    return stack_profile(rows)


def twin_costs(problem: SampledCascade, gains, max_state: float = 1e3) -> np.ndarray:
    """r(k) (N,) of the loop ``fe = -Lbar(k) eta + a(k) u(k)`` (module docstring), ``gains`` (1 + m,) constant
    or (N, 1 + m) per sample; inf from the sample where |x| exceeds ``max_state`` [m] (the loop is lost)."""
    p = problem
    n = len(p.unit)
    gains = np.broadcast_to(np.asarray(gains, dtype=float), (n, 1 + p.Wd.shape[0]))
    Ae, Be = discrete_matrices(p.Ce, p.Ke, p.T)
    x_gain = gains[:, 0].tolist()
    sigma_force = np.einsum("kj,kj->k", gains[:, 1:], p.sigma).tolist()
    Ae, Be, unit = Ae.tolist(), Be.tolist(), p.unit.tolist()
    scheduler = ExplorationScheduler(p.exploration)
    state, amplitude, step = scheduler.initial_state().tolist(), scheduler.amplitude, scheduler.step
    x, x_previous, fe_previous = float(p.x0), 0.0, 0.0
    xs, forces = np.full(n, np.inf), np.full(n, np.inf)
    for k in range(n):
        fe = -(x_gain[k] * x + sigma_force[k]) + amplitude(state) * unit[k]
        if k:                                   # the block's update of tick k: the transition k-1 -> k
            state = step(state, x_previous, fe_previous, x)
        xs[k], forces[k] = x, fe
        x_previous, fe_previous = x, fe
        x = Ae[k] * x + Be[k] * fe
        if not abs(x) <= max_state:
            break
    error = xs - p.sigma @ p.Ud[0]
    with np.errstate(invalid="ignore"):
        return p.S * error * error + p.R * forces * forces


def cascade_baseline_problem(problem: SampledCascade, window: slice = slice(None), stride: int = 10,
                             oracle=None) -> BaselineProblem:
    """The :class:`systems.constant_policy.BaselineProblem` of one cascade axis: the criterion on every
    ``stride``-th sample of ``window``, eta0 = [0; sigma(0)], the mean (Ke, Ce) of the window, the LQR design
    of a guess (:func:`cascade_design`), realized costs over ``window`` by :func:`twin_costs` (the oracle
    twin: ``oracle`` (N, 1 + m), the per-sample LQR gains when the caller has them, else :func:`oracle_gains`)."""
    p = problem
    index = np.arange(len(p.Ce))[window][::stride]
    every = None if oracle is None else np.asarray(oracle, dtype=float).reshape(len(p.Ce), -1)

    def design(guess: EnvironmentGuess) -> np.ndarray:
        return -cascade_design(guess.Ce, guess.Ke, p.T, p.S, p.R, p.gamma, p.Wd, p.Ud)[0]

    def realized(K) -> float:
        gains = (oracle_gains(p) if every is None else every) if K is None else -np.asarray(K, dtype=float)
        return float(np.sum(twin_costs(p, gains)[window]))

    mean = EnvironmentGuess(float(np.mean(p.Ke[window])), float(np.mean(p.Ce[window])))
    frozen = oracle_gains(p, index) if every is None else every[index]
    plant = discrete_matrices(p.Ce[window], p.Ke[window], p.T)          # x(k+1) = Ae x + Be fe at every sample
    return BaselineProblem(lqr_profile(p, index), p.gamma, np.concatenate([[0.0], p.sigma[0]]), -frozen, plant,
                           stride, mean, design, realized, lambda K: [-float(v) for v in K])


__all__ = ["SampledCascade", "cascade_baseline_problem", "cascade_design", "lqr_profile", "oracle_gains",
           "twin_costs"]

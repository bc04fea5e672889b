"""The default learner outside the paper's environment (docs/environment_study.md).

The hardest cells of the grid run in the real Cartesian diagram with the default configuration;
the gain error is recomputed from the raw logs against an independent reference: SciPy's DARE of
the discounted augmented system built from the closed form of eq. (69), not the LQR twin.
"""
import math

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from diagrams.studies.environment_study import Cell, cell_config
from diagrams.run.simulate import run_cartesian
from systems.qlearning import AxisLearner, LearnerConfig


def scipy_gain(Ce: float, Ke: float, T: float, S: float, R: float, gamma: float) -> np.ndarray:
    """L* of fe = -L* [x; sigma] for x(k+1) = (1 - T Ke/Ce) x + (-T/Ce) fe, sigma constant (Wd = Ud = 1)."""
    A = math.sqrt(gamma) * np.array([[1.0 - T * Ke / Ce, 0.0], [0.0, 1.0]])
    B = math.sqrt(gamma) * np.array([[-T / Ce], [0.0]])
    Q = S * np.array([[1.0, -1.0], [-1.0, 1.0]])
    P = solve_discrete_are(A, B, Q, np.array([[R]]))
    return np.linalg.solve(np.array([[R]]) + B.T @ P @ B, B.T @ P @ A)[0]


@pytest.mark.parametrize("cell", [
    Cell(1e-3, 0.4, 0.11),          # lag-dominated: the constant memory (alpha 0.88) misses 5 % here
    Cell(1e-3, 2.0, 0.3),           # stiff, ill-conditioned regressors
], ids=["Ke0.4-Ce0.11-rate1e-3", "Ke2-Ce0.3-rate1e-3"])
def test_default_learner_meets_targets_on_fastest_cells(cell):
    """Two periods at the fastest rate: median <= 0.5 %, max <= 5 % over the second period, steps <= 6 mm."""
    config = cell_config(cell)
    learner = config.learner
    result = run_cartesian(config, include_lqr=False)
    period = cell.period_steps
    n = len(result.t)
    assert n >= 2 * period
    k = np.arange(period, 2 * period)
    Ce = cell.Ce_offset + 0.1 * np.sin(cell.Ce_rate * k)
    L_star = np.array([scipy_gain(c, cell.Ke, config.T, learner.S, learner.R, learner.gamma) for c in Ce])
    for axis in range(2):
        L = result.learned.gain[period:2 * period, axis, :]
        error = np.linalg.norm(L - L_star, axis=1) / np.linalg.norm(L_star, axis=1)
        assert np.median(error) <= 0.005, (axis, np.median(error))
        assert np.max(error) <= 0.05, (axis, np.max(error), int(np.argmax(error)) + period)
        steps = np.abs(np.diff(result.learned.position[:, axis]))[int(round(1.0 / config.T)):]
        assert steps.max() <= 0.006, (axis, steps.max())


def _constant_loop(config: LearnerConfig, Ce: float, n: int, seed: int = 0):
    """One axis on a frozen environment (Ke 0.4) with uniform exploration; returns the learner and its state."""
    learner = AxisLearner(config, 1.0, 1.0)
    state = learner.initial_state()
    rng = np.random.default_rng(seed)
    Ae, Be, x, sigma = 1.0 - 0.01 * 0.4 / Ce, -0.01 / Ce, 0.0, 0.05
    for _ in range(n):
        eta = np.array([x, sigma])
        fe = -float(learner.gain(state) @ eta) + 0.002 / abs(Be) * rng.uniform(-1.0, 1.0)
        x_next = Ae * x + Be * fe
        state = learner.update(state, eta, fe, np.array([x_next, sigma]))
        x = x_next
    return learner, state


def test_adaptive_memory_lengthens_on_a_frozen_environment():
    """No drift: after convergence the forgetting and soft-update factors sit at their upper bounds."""
    config = LearnerConfig()
    learner, state = _constant_loop(config, 0.11, 1500)
    alpha, soft = learner.memory(state)
    assert alpha == pytest.approx(config.alpha_max, abs=1e-3)
    assert soft == pytest.approx(config.soft_max, abs=1e-3)
    L_star = scipy_gain(0.11, 0.4, 0.01, config.S, config.R, config.gamma)
    assert np.linalg.norm(learner.gain(state) - L_star) / np.linalg.norm(L_star) < 1e-3


def test_fixed_memory_keeps_the_configured_factors():
    config = LearnerConfig(memory="fixed", alpha=0.9, soft_update=0.93)
    learner, state = _constant_loop(config, 0.11, 200)
    assert learner.memory(state) == (0.9, 0.93)


@pytest.mark.parametrize("kwargs, match", [
    (dict(memory="sometimes"), "memory must be one of"),
    (dict(alpha_min=0.96, alpha_max=0.95), "alpha_max must be >= alpha_min"),
    (dict(soft_min=1.0), "soft_min must be in"),
    (dict(drift_windows=(150.0, 30.0)), "drift_windows must be"),
    (dict(lag_target=0.0), "lag_target must be"),
    (dict(step_clip=-1.0), "step_clip must be"),
    (dict(trend_gain=1.0), "trend_gain must be in"),
])
def test_bad_adaptive_memory_config(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LearnerConfig(**kwargs)

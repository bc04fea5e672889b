"""Fixed-impedance baselines: the run's cost of a constant policy against closed forms and brute force."""

import numpy as np
import pytest
from scipy.signal import lfilter

from systems.contact_learning import ContactConfig, ContactExploration
from systems.fixed_impedance import (SampledContact, best_constant_gain, fixed_impedance_baselines, mean_damping_gain,
                                     oracle_costs, oracle_gains, stage_costs)

T, S, R, GAMMA, SIGMA = 0.01, 1.0, 4e-8, 0.99, 0.005
N = 3000


def physical_problem(n=N, exploration=True):
    """Ke = 500 N/m, Ce = 10 + 8 sin(2e-3 k) N s/m (one period ~ n), 1 mm RMS exploration."""
    k = np.arange(n)
    e = np.zeros(n)
    if exploration:
        source = ContactExploration(ContactConfig(), T, 1)
        e = np.array([source.values(i, [1.0])[0] for i in range(n)])
    return SampledContact(Ce=10.0 + 8.0 * np.sin(2e-3 * k), Ke=np.full(n, 500.0), exploration=e,
                          sigma=np.full((n, 1), SIGMA), T=T, S=S, R=R, gamma=GAMMA)


def independent_cost(problem, K):
    """sum r(k) for a constant K, x(k+1) = K1 x(k) + K2 sigma + e(k) by SciPy's lfilter (x(0) = 0)."""
    u = K[1] * problem.sigma[:, 0] + problem.exploration
    x = np.concatenate([[0.0], lfilter([1.0], [1.0, -K[0]], u)])       # x(1..N)
    a, x = x[1:], x[:-1]
    force = -(problem.Ce * (a - x) / T + problem.Ke * (x + a) / 2.0)
    return np.sum(S * (x - problem.sigma[:, 0]) ** 2 + R * force ** 2)


def test_stage_costs_match_the_closed_form_of_a_constant_policy_without_exploration():
    """e = 0, constant sigma, x(0) = 0: x(k) = x* (1 - K1^k), x* = K2 sigma / (1 - K1). Tolerance
    1e-10 relative: round-off of 3000 recursions."""
    problem = physical_problem(exploration=False)
    K = np.array([0.3, 0.5])
    k = np.arange(N + 1)
    x = K[1] * SIGMA / (1 - K[0]) * (1 - K[0] ** k)
    force = -(problem.Ce * np.diff(x) / T + 500.0 * (x[:-1] + x[1:]) / 2.0)
    expected = S * (x[:-1] - SIGMA) ** 2 + R * force ** 2
    np.testing.assert_allclose(stage_costs(problem, K), expected, rtol=1e-10)


def rollout_oracle_costs(Ce, Ke, K, eta0, steps=3000):
    """J = sum_t gamma^t r(t) of a = K eta in frozen environments (Ce, Ke arrays, K (..., 2) broadcast),
    by direct rollout (gamma^3000 = 8e-14 of the sum left out)."""
    Ce, Ke = np.broadcast_arrays(np.asarray(Ce, float), np.asarray(Ke, float))
    K1, K2 = np.asarray(K, float)[..., 0], np.asarray(K, float)[..., 1]
    x = np.zeros(np.broadcast(Ce, K1).shape) + eta0[0]
    sigma, J, discount = eta0[1], np.zeros_like(x), 1.0
    for _ in range(steps):
        a = K1 * x + K2 * sigma
        force = -(Ce * (a - x) / T + Ke * (x + a) / 2.0)
        J += discount * (S * (x - sigma) ** 2 + R * force ** 2)
        discount *= GAMMA
        x = a
    return J


def test_oracle_cost_is_the_discounted_rollout_and_the_oracle_minimises_it():
    """J_k(K) = eta0' P_k eta0 equals the rollout's discounted sum (tolerance 1e-9 relative: the
    truncated tail 8e-14 and round-off); in a frozen environment no constant K of a grid around the
    oracle's gain is cheaper than the oracle (tolerance 1e-12 relative)."""
    problem = physical_problem(n=200)
    eta0 = np.array([0.0, SIGMA])
    index = [0, 50, 120]
    for K in ([0.3, 0.5], [-0.2, 1.1], [0.05, 0.95]):
        expected = rollout_oracle_costs(problem.Ce[index], problem.Ke[index], np.array(K), eta0)
        np.testing.assert_allclose(oracle_costs(problem, K, eta0, index), expected, rtol=1e-9)
    oracle = oracle_gains(problem)[120]
    grid = oracle + np.stack(np.meshgrid(np.linspace(-0.1, 0.1, 21), np.linspace(-0.1, 0.1, 21)), axis=-1)
    costs = rollout_oracle_costs(problem.Ce[120], problem.Ke[120], grid, eta0)
    assert rollout_oracle_costs(problem.Ce[120], problem.Ke[120], oracle, eta0) <= costs.min() * (1 + 1e-12)


def test_best_constant_gain_beats_every_constant_policy_of_a_brute_force_grid():
    """The hindsight-best constant K for the oracle cost summed over the profile (every 100th of 3000
    samples) against a 21 x 21 grid of constant policies evaluated here by rollout: none is cheaper
    (tolerance 1e-9 relative: Nelder-Mead's tolerance 1e-10 and the rollout's), the grid's best is
    one grid step from it, and the mean-damping oracle (a constant policy) is not cheaper either."""
    problem = physical_problem()
    eta0 = np.array([0.0, SIGMA])
    index = np.arange(0, N, 100)
    best = best_constant_gain(problem, eta0=eta0, stride=100)
    Ce, Ke = problem.Ce[index][:, None, None], problem.Ke[index][:, None, None]
    best_cost = rollout_oracle_costs(Ce[:, 0, 0], Ke[:, 0, 0], best, eta0).sum()
    steps = np.linspace(-0.02, 0.02, 21)
    grid = best + np.stack(np.meshgrid(steps, steps, indexing="ij"), axis=-1)
    costs = rollout_oracle_costs(Ce, Ke, grid, eta0).sum(axis=0)
    assert best_cost <= costs.min() * (1 + 1e-9)
    i, j = np.unravel_index(np.argmin(costs), costs.shape)
    assert abs(steps[i]) <= 0.002 + 1e-12 and abs(steps[j]) <= 0.002 + 1e-12
    mean = rollout_oracle_costs(Ce[:, 0, 0], Ke[:, 0, 0], mean_damping_gain(problem), eta0).sum()
    assert best_cost <= mean * (1 + 1e-9)


def test_baselines_report_costs_relative_to_the_oracle_policy():
    """The oracle's ratios are 1 by definition; each constant policy's realized-cost ratio is its cost
    under the exploration over the oracle's, recomputed here (lfilter); their oracle-cost ratios are
    >= 1 (the oracle minimises that criterion at every sample), the best constant's <= the mean's."""
    problem = physical_problem()
    result = fixed_impedance_baselines(problem, stride=100)
    oracle = result["oracle"]["cost"]
    assert result["oracle"]["cost_ratio_vs_oracle"] == 1.0
    for name in ("best_constant", "mean_damping"):
        K = np.array(result[name]["K"])
        assert result[name]["cost_ratio_vs_oracle"] == pytest.approx(independent_cost(problem, K) / oracle, rel=1e-10)
        assert result[name]["oracle_cost_ratio"] >= 1.0 - 1e-12
    assert result["best_constant"]["oracle_cost_ratio"] <= result["mean_damping"]["oracle_cost_ratio"] + 1e-12


def test_bad_medium_raises():
    with pytest.raises(ValueError, match="Ke > 0"):
        SampledContact(Ce=np.ones(3), Ke=np.zeros(3), exploration=np.zeros(3), sigma=np.zeros(3), T=T, S=S, R=R,
                       gamma=GAMMA)

"""The learners' compiled kernels (systems/kernels.py, numba) against the numpy code they replace.

Oracles: numpy here (the LSTD-Q system built from the statistics and solved by LAPACK) and the
learners' own numpy path (``backend="numpy"``), which stays the reference and the fallback.

Tolerances, and why:
- Element-wise steps (the statistics' ``alpha S + phi row'``, the policy map's products) are the
  same IEEE operations in the same order: equal to the last bit (measured 0).
- A dot product or matrix product of length d, summed in another order than BLAS: the textbook
  bound ``|fl(x.y) - x.y| <= gamma_d |x|.|y|``, gamma_d = d eps / (1 - d eps), applied entry-wise.
- A linear solve (Gaussian elimination with partial pivoting here, LAPACK's dgesv in numpy; both
  backward stable): relative forward error <= c n eps cond(A) for each of them, so their difference
  is bounded by 2 c n eps cond(A); c = 8 (the growth factor of partial pivoting is small for these
  diagonally dominated, ridge-regularised systems), cond(A) computed by numpy at each step.
- Whole trajectories (each backend feeding its own state back): rounding differences do not grow
  (the gains are low-passed, the statistics forget with alpha < 1), so the gains agree within the
  solve's bound at the worst conditioning the ridge allows: cond <= 1 / ridge for a positive
  semidefinite system plus ridge * trace * I, i.e. n eps / ridge (axis: ridge = 1 / (n cap),
  n = 6, cap = 1e12: 8e-3; contact: 1e-12 on the force fit: 1.3e-3). Measured: 2e-12 (axis),
  4e-5 (contact with the fitted offset, the force fit's prior of 1e12 near the start).
- Counters and flags (count, status, refusals) are integers: equal.
"""
from __future__ import annotations

import numpy as np
import pytest

numba = pytest.importorskip("numba", reason="numba is a dependency (pyproject.toml); without it the numpy path runs")

from systems import kernels                                               # noqa: E402
from systems.contact_learning import ContactAxisLearner, ContactConfig   # noqa: E402
from systems.contact_learning.force_fit import ForceFit                  # noqa: E402
from systems.qlearning import AxisLearner, LearnerConfig                 # noqa: E402
from systems.qlearning.qfunction import PolicyMap, QuadraticBasis        # noqa: E402

EPS = np.finfo(float).eps
SOLVE_C = 8.0


def gamma_d(d: int) -> float:
    return d * EPS / (1.0 - d * EPS)


def solve_tolerance(system: np.ndarray) -> float:
    """Relative bound of the difference of two backward-stable solves of ``system`` (module docstring)."""
    return 2.0 * SOLVE_C * system.shape[0] * EPS * np.linalg.cond(system)


def relative(a: np.ndarray, b: np.ndarray) -> float:
    scale = np.linalg.norm(b)
    return float(np.linalg.norm(a - b) / scale) if scale > 0 else float(np.linalg.norm(a - b))


def test_compiled_with_cache():
    for kernel in (kernels.axis_update, kernels.contact_update, kernels.lstdq_step, kernels.policy_map):
        assert isinstance(kernel, numba.core.registry.CPUDispatcher)
        assert kernel._cache.__class__.__name__ != "NullCache"          # @njit(cache=True)


def test_backend_choice(monkeypatch):
    monkeypatch.delenv(kernels.ENVIRONMENT_VARIABLE, raising=False)
    assert kernels.default_backend() == "numba"
    assert AxisLearner().backend == "numba" and AxisLearner()._kernel is not None
    monkeypatch.setenv(kernels.ENVIRONMENT_VARIABLE, "numpy")
    assert AxisLearner()._kernel is None and ContactAxisLearner()._kernel is None
    monkeypatch.setenv(kernels.ENVIRONMENT_VARIABLE, "fortran")
    with pytest.raises(ValueError, match=kernels.ENVIRONMENT_VARIABLE):
        kernels.default_backend()
    with pytest.raises(ValueError, match="backend"):
        AxisLearner(backend="fortran")
    # the kernels cover m = 1 (and the axis learner's lstdq): anything else keeps the numpy code
    assert AxisLearner(Wd=np.eye(2), Ud=np.ones((1, 2)), backend="numba")._kernel is None
    assert AxisLearner(LearnerConfig(method="vi_stat"), backend="numba")._kernel is None


@pytest.mark.parametrize("q", [2, 3])
def test_policy_map(q):
    rng = np.random.default_rng(q)
    phi, psi = QuadraticBasis(q + 1), QuadraticBasis(q)
    for _ in range(20):
        L = rng.standard_normal(q) * 10.0 ** rng.uniform(-3, 3)
        compiled = kernels.policy_map(L, phi.rows.astype(np.int64), phi.cols.astype(np.int64),
                                      psi.rows.astype(np.int64), psi.cols.astype(np.int64))
        np.testing.assert_array_equal(compiled, PolicyMap(phi, psi).matrix(L))
        # independent: phi([eta; -L eta]) = C psi(eta) for a random eta
        eta = rng.standard_normal(q)
        z = np.concatenate([eta, [-L @ eta]])
        np.testing.assert_allclose(compiled @ psi.features(eta), phi.features(z), rtol=1e-12,
                                   atol=1e-12 * np.abs(z).max() ** 2)


def lstdq_reference(stats, z, eta_next, costs, alpha, gamma, L, phi, psi, ridge_scale, weights):
    """The LSTD-Q step in numpy (module docstring of systems.kernels.lstdq_step); returns (stats, theta, system)."""
    n, n_psi = phi.size, psi.size
    f = phi.features(z)
    row = np.concatenate([f, psi.features(eta_next), costs])
    stats = alpha * stats + f[:, None] * row
    C = PolicyMap(phi, psi).matrix(L)
    system = stats[:, :n] - gamma * stats[:, n:n + n_psi] @ C.T
    system += np.trace(system) * ridge_scale * np.eye(n)
    rhs = stats[:, n + n_psi:] @ weights
    return stats, np.linalg.solve(system, rhs), system


@pytest.mark.parametrize("n_costs", [1, 5])
def test_lstdq_step(n_costs):
    rng = np.random.default_rng(n_costs)
    phi, psi = QuadraticBasis(3), QuadraticBasis(2)
    n, n_psi = phi.size, psi.size
    index = [a.astype(np.int64) for a in (phi.rows, phi.cols, psi.rows, psi.cols)]
    stats = np.zeros((n, n + n_psi + n_costs))
    stats[:, :n] = np.eye(n) / 1e12
    for _ in range(200):
        z, eta_next = rng.standard_normal(3), rng.standard_normal(2)
        costs, weights = rng.uniform(0, 2, n_costs), rng.uniform(0, 1, n_costs)
        L = np.array([1.0, -0.5]) + 0.1 * rng.standard_normal(2)
        expected, theta_ref, system = lstdq_reference(stats, z, eta_next, costs, 0.9, 0.99, L, phi, psi,
                                                      1.0 / (n * 1e12), weights)
        compiled = stats.copy()
        theta, ok = kernels.lstdq_step(compiled, z, eta_next, costs, 0.9, 0.99, L, *index, 1.0 / (n * 1e12),
                                       weights)
        assert ok
        np.testing.assert_array_equal(compiled, expected)             # element-wise: the same operations
        assert relative(theta, theta_ref) <= solve_tolerance(system)
        stats = expected


def test_lstdq_step_singular():
    phi, psi = QuadraticBasis(3), QuadraticBasis(2)
    n, n_psi = phi.size, psi.size
    index = [a.astype(np.int64) for a in (phi.rows, phi.cols, psi.rows, psi.cols)]
    stats = np.zeros((n, n + n_psi + 1))                              # z = 0: the system stays zero
    theta, ok = kernels.lstdq_step(stats, np.zeros(3), np.zeros(2), np.ones(1), 0.9, 0.99, np.ones(2), *index,
                                   0.0, np.ones(1))
    assert not ok and np.all(theta == 0.0)


@pytest.mark.parametrize("offset", [False, True])
def test_force_fit_update(offset):
    rng = np.random.default_rng(7)
    fit = ForceFit(offset=offset)
    args = (fit.shift_matrix(), np.ascontiguousarray(fit.current, dtype=np.int64))
    settings = np.zeros(len(kernels.CONTACT_SETTINGS))
    names = kernels.CONTACT_SETTINGS
    settings[names.index("memory_min")], settings[names.index("memory_max")] = fit.memory_min, fit.memory_max
    settings[names.index("target")] = fit.target
    state = fit.initial_state()
    d = fit.d
    S = fit.shift_matrix()
    for k in range(400):
        x, u = 0.3 * rng.standard_normal(), 0.1 * rng.standard_normal()
        fm = 2.0 * x + 5.0 * u + 0.3 * offset + 0.01 * rng.standard_normal()
        expected = fit.update(state, x, u, fm)
        compiled = state.copy()
        kernels.force_fit_update(compiled, x, u, fm, *args, settings)
        assert compiled[2] == expected[2]
        # M' = lam S M S' + r r': two products of length d, entry-wise bound 2 gamma_d |S| |M| |S'|
        M = state[3:3 + d * d].reshape(d, d)
        bound = 2.0 * gamma_d(d) * (np.abs(S) @ np.abs(M) @ np.abs(S).T) + EPS * np.abs(expected[3:3 + d * d]
                                                                                         .reshape(d, d))
        assert np.all(np.abs(compiled[3:3 + d * d] - expected[3:3 + d * d]).reshape(d, d) <= bound)
        b = state[3 + d * d:]
        assert np.all(np.abs(compiled[3 + d * d:] - expected[3 + d * d:])
                      <= 2.0 * gamma_d(d) * (np.abs(S) @ np.abs(b)) + EPS * np.abs(expected[3 + d * d:]))
        # memory and residual variance go through the fit's solve (cond <= 1e12, module docstring)
        assert abs(compiled[0] - expected[0]) <= 2.0 * SOLVE_C * d * EPS * 1e12 * expected[0]
        state = expected
    assert np.allclose(fit.coefficients(state), [2.0, 5.0], rtol=0.05)  # the fit is fitting (not a dead path)


def axis_transitions(steps, seed):
    """(eta, fe, eta_next) of an explored first-order loop x' = 0.9 x + 0.05 fe, sigma = 0.02 held."""
    rng = np.random.default_rng(seed)
    x, sigma, L0 = 0.0, 0.02, np.array([2.0, -1.5])
    for _ in range(steps):
        eta = np.array([x, sigma])
        fe = float(-L0 @ eta + 0.05 * rng.standard_normal())
        x = 0.9 * x + 0.05 * fe
        yield eta, fe, np.array([x, sigma])


AXIS_CONFIGS = [LearnerConfig(), LearnerConfig(memory="fixed", evaluate="greedy"),
                LearnerConfig(step_clip=float("inf"), trend_gain=0.0)]


def axis_system(learner, state_in, state_out):
    """The LSTD-Q system of the update state_in -> state_out, rebuilt in numpy (for its condition number)."""
    n, n_psi = learner.n, learner.n_psi
    stats = state_out[learner._STATS].reshape(n, -1)
    L = state_in[learner._LG] if learner.config.evaluate == "greedy" else state_in[learner._L]
    system = stats[:, :n] - learner.config.gamma * stats[:, n:n + n_psi] @ PolicyMap(learner.basis,
                                                                                      learner.eta_basis).matrix(L).T
    return system + np.trace(system) * learner._ridge_scale * np.eye(n)


@pytest.mark.parametrize("config", AXIS_CONFIGS, ids=["adaptive", "fixed_greedy", "no_clip"])
def test_axis_update_one_step(config):
    """From the same state (the numpy trajectory), one compiled and one numpy update."""
    compiled, reference = AxisLearner(config, backend="numba"), AxisLearner(config, backend="numpy")
    state, flips = reference.initial_state(), 0
    for eta, fe, eta_next in axis_transitions(1500, 3):
        expected = reference.update(state, eta, fe, eta_next)
        got = compiled.update(state, eta, fe, eta_next)
        np.testing.assert_array_equal(got[:2], expected[:2])
        np.testing.assert_array_equal(got[reference._STATS], expected[reference._STATS])
        bound = solve_tolerance(axis_system(reference, state, expected))
        assert relative(got[reference._THETA], expected[reference._THETA]) <= bound
        # the refusal test on theta (H_uu > 0, minimised Q >= -1e-12 trace^2): the kernel's decision is
        # numpy's decision on the kernel's theta; where the two thetas straddle the threshold (a
        # rounding-level flip, theta already within its bound) the counters differ by that decision
        if (reference._greedy(got[reference._THETA]) is None) == (reference._greedy(expected[reference._THETA])
                                                                   is None):
            assert got[2] == expected[2]
            assert relative(got[reference._L], expected[reference._L]) <= bound
        else:
            flips += 1
        state = expected
    assert state[0] == 1500 and state[1] == 0.0
    assert flips <= 3                                                 # at the ill-conditioned start only


@pytest.mark.parametrize("config", AXIS_CONFIGS, ids=["adaptive", "fixed_greedy", "no_clip"])
def test_axis_update_trajectory(config):
    compiled, reference = AxisLearner(config, backend="numba"), AxisLearner(config, backend="numpy")
    a, b = compiled.initial_state(), reference.initial_state()
    tolerance = reference.n * EPS / reference._ridge_scale
    for eta, fe, eta_next in axis_transitions(3000, 4):
        a, b = compiled.update(a, eta, fe, eta_next), reference.update(b, eta, fe, eta_next)
        np.testing.assert_array_equal(a[:2], b[:2])     # refusals: a rounding-level flip at the start
        assert relative(compiled.gain(a), reference.gain(b)) <= tolerance
        assert compiled.memory(a) == pytest.approx(reference.memory(b), rel=tolerance)
    assert a[2] == b[2]
    assert relative(reference.gain(b), np.array([2.0, -1.5])) > 0.1    # the gain was learned, not held


def test_axis_update_flags():
    """|x| > max_state (status 3, sticky) and unexcited refusals, on both backends."""
    for backend in ("numba", "numpy"):
        learner = AxisLearner(LearnerConfig(max_state=0.5), backend=backend)
        state = learner.initial_state()
        state = learner.update(state, np.array([0.1, 0.0]), 0.0, np.array([0.6, 0.0]))
        assert state[1] == 3.0
        state = learner.update(state, np.array([0.1, 0.0]), -0.05, np.array([0.1, 0.0]))
        assert state[1] == 3.0
    results = []
    for backend in ("numba", "numpy"):
        learner = AxisLearner(backend=backend)
        state = learner.initial_state()
        for _ in range(5):                                            # fe = -L eta: the policy's own force
            eta = np.array([0.01, 0.0])
            state = learner.update(state, eta, float(-learner.gain(state) @ eta), eta)
        results.append(state[:3])
    np.testing.assert_array_equal(results[0], results[1])


def contact_transitions(steps, seed, stiffness=1000.0, offset=0.0):
    """(eta, a, fm, eta_next) of an explored position policy against a Kelvin-Voigt medium."""
    rng = np.random.default_rng(seed)
    x, sigma = 0.0, 0.002
    for _ in range(steps):
        eta = np.array([x, sigma])
        a = 0.5 * x + 0.5 * sigma + 1e-4 * rng.standard_normal()
        fm = stiffness * a + 20.0 * (a - x) + offset + 0.01 * rng.standard_normal()
        yield eta, a, fm, np.array([a, sigma])
        x = a


CONTACT_CONFIGS = [ContactConfig(), ContactConfig(fit_offset=True), ContactConfig(force_model="measured")]


@pytest.mark.parametrize("config", CONTACT_CONFIGS, ids=["fitted", "fitted_offset", "measured"])
def test_contact_update_one_step(config):
    compiled, reference = ContactAxisLearner(config, backend="numba"), ContactAxisLearner(config, backend="numpy")
    state, flips = reference.initial_state(), 0
    n, n_psi = reference.n, reference.n_psi
    policy_map = PolicyMap(reference.basis, reference.eta_basis)
    for eta, a, fm, eta_next in contact_transitions(1500, 5, offset=0.5 if config.fit_offset else 0.0):
        expected = reference.update(state, eta, a, fm, eta_next)
        got = compiled.update(state, eta, a, fm, eta_next)
        np.testing.assert_array_equal(got[:2], expected[:2])
        if state[0] + 1 >= config.warmup_steps and (
                (reference.greedy(got[reference._THETA]) is None) != (reference.greedy(expected[reference._THETA])
                                                                      is None)):
            flips += 1                                                # as in test_axis_update_one_step
        else:
            assert got[2] == expected[2]
        stats = expected[reference._STATS].reshape(n, -1)
        system = stats[:, :n] - reference.gamma * stats[:, n:n + n_psi] @ policy_map.matrix(-state[reference._K]).T
        system += np.trace(system) * config.ridge * np.eye(n)
        # the cost columns go through the force fit's solve when its offset is fitted
        cost_bound = 0.0 if not config.fit_offset else 2.0 * SOLVE_C * reference.fit.d * EPS * 1e12
        assert relative(got[reference._STATS], expected[reference._STATS]) <= cost_bound
        fit_bound = 2.0 * SOLVE_C * reference.fit.d * EPS * 1e12
        assert relative(got[reference._THETA], expected[reference._THETA]) <= solve_tolerance(system) + fit_bound
        state = expected
    assert state[0] == 1500 and flips <= 3


@pytest.mark.parametrize("config", CONTACT_CONFIGS, ids=["fitted", "fitted_offset", "measured"])
def test_contact_update_trajectory(config):
    compiled, reference = ContactAxisLearner(config, backend="numba"), ContactAxisLearner(config, backend="numpy")
    a, b = compiled.initial_state(), reference.initial_state()
    tolerance = reference.fit.d * EPS / 1e-12               # the force fit's ridge (module docstring)
    for eta, act, fm, eta_next in contact_transitions(3000, 6, offset=0.5 if config.fit_offset else 0.0):
        a = compiled.update(a, eta, act, fm, eta_next)
        b = reference.update(b, eta, act, fm, eta_next)
        np.testing.assert_array_equal(a[:2], b[:2])
        assert relative(compiled.gain(a), reference.gain(b)) <= tolerance
    assert a[2] == b[2]
    assert np.linalg.norm(reference.gain(b) - np.array(config.initial_gain)) > 1e-3     # learned, not held
    np.testing.assert_allclose(compiled.force_coefficients(a), reference.force_coefficients(b), rtol=tolerance)

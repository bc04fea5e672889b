"""Tests of systems/qlearning/: basis, LQR reference, learner convergence, errata E2-E4, bad input.

References are independent of the code under test: scipy's DARE, numpy value iteration written
here, closed loops simulated here in numpy. Seeded throughout.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from systems.qlearning import (
    AxisLearner,
    ExplorationConfig,
    ExplorationScheduler,
    ExplorationSequence,
    ExplorationSignal,
    LearnerConfig,
    QuadraticBasis,
    augmented_system,
    augmented_weights,
    discounted_lqr_gain,
    greedy_gain,
    lqr_q_matrix,
    stage_cost,
)

T, KE, GAMMA = 0.01, 0.4, 0.99
ROOT = Path(__file__).resolve().parents[1]


def _study():
    from diagrams.studies import exploration_study

    return exploration_study


def _env(Ce: float) -> tuple[float, float]:
    return 1.0 - T * KE / Ce, -T / Ce


def _scipy_gain(A, B, Q, R, gamma):
    """Independent reference: scipy DARE on the sqrt(gamma)-scaled pair, gain from its P."""
    P = scipy.linalg.solve_discrete_are(math.sqrt(gamma) * A, math.sqrt(gamma) * B, Q, R)
    L = np.linalg.solve(R + gamma * B.T @ P @ B, gamma * B.T @ P @ A)
    return L[0], P


# ---------------------------------------------------------------------------------------------
# LQR reference, weights, basis
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("Ce", [0.01, 0.05, 0.11, 0.21])
def test_discounted_lqr_gain_matches_scipy(Ce):
    A, B = augmented_system(*_env(Ce), 1.0)
    Q, R = augmented_weights(1.0, 0.2, 1.0)
    L, P = discounted_lqr_gain(A, B, Q, R, GAMMA)
    L_ref, P_ref = _scipy_gain(A, B, Q, R, GAMMA)
    np.testing.assert_allclose(L, L_ref, rtol=0, atol=1e-8)
    np.testing.assert_allclose(P, P_ref, rtol=1e-8, atol=1e-8)


def test_lqr_gain_at_paper_point_and_closed_loop_pole():
    """docs/theory.md §4: L ~ [-1.64, +1.96] at Ce = 0.11, gamma = 0.99, pole Ae - Be L1 ~ 0.81."""
    Ae, Be = _env(0.11)
    A, B = augmented_system(Ae, Be, 1.0)
    L, _ = discounted_lqr_gain(A, B, *augmented_weights(1.0, 0.2, 1.0), GAMMA)
    assert L == pytest.approx([-1.64, 1.96], abs=0.01)
    assert Ae - Be * L[0] == pytest.approx(0.81, abs=0.01)


def test_lqr_gain_with_sine_exosystem_matches_scipy():
    omega = 2 * math.pi * 0.5 * T
    Wd = np.array([[math.cos(omega), -math.sin(omega)], [math.sin(omega), math.cos(omega)]])
    Ud = np.array([[1.0, 0.0]])
    A, B = augmented_system(*_env(0.11), Wd)
    assert A.shape == (3, 3) and B.shape == (3, 1)
    Q, R = augmented_weights(1.0, 0.2, Ud)
    L, _ = discounted_lqr_gain(A, B, Q, R, GAMMA)
    np.testing.assert_allclose(L, _scipy_gain(A, B, Q, R, GAMMA)[0], atol=1e-8)


def test_augmented_weights_and_stage_cost():
    Ud = np.array([[0.5, 2.0]])
    Sbar, Rbar = augmented_weights(3.0, 0.2, Ud)
    rng = np.random.default_rng(1)
    eta = rng.normal(size=3)
    fe = 0.7
    expected = 3.0 * (eta[0] - Ud[0] @ eta[1:]) ** 2 + 0.2 * fe**2
    assert stage_cost(eta, fe, Sbar, Rbar) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("p", [3, 4, 6])
def test_quadratic_basis(p):
    basis = QuadraticBasis(p)
    assert basis.size == p * (p + 1) // 2
    rng = np.random.default_rng(p)
    H = rng.normal(size=(p, p))
    H = H + H.T
    theta = basis.from_matrix(H)
    np.testing.assert_allclose(basis.to_matrix(theta), H, atol=1e-14)
    np.testing.assert_allclose(basis.from_matrix(basis.to_matrix(theta)), theta, atol=1e-14)
    for _ in range(5):
        z = rng.normal(size=p)
        assert basis.features(z) @ theta == pytest.approx(z @ H @ z, rel=1e-12)


@pytest.mark.parametrize("m", [1, 2])
def test_greedy_gain_is_the_policy_whose_cost_to_go_is_the_dare_solution(m):
    """eq. (27) on the optimal H of eq. (23), built here from scipy's P: the policy fe = -L eta it returns
    satisfies its own discounted Bellman equation P = Q + L'RL + gamma (A - BL)' P (A - BL). Tolerance: the
    DARE residual of scipy (~1e-13 of |P|), amplified by one product with A - BL, so 1e-10 of |P|."""
    omega = 2 * math.pi * 0.5 * T
    Wd = 1.0 if m == 1 else np.array([[math.cos(omega), -math.sin(omega)], [math.sin(omega), math.cos(omega)]])
    A, B = augmented_system(*_env(0.11), Wd)
    Q, R = augmented_weights(1.0, 0.2, np.ones((1, m)))
    _, P = _scipy_gain(A, B, Q, R, GAMMA)
    H = np.block([[Q + GAMMA * A.T @ P @ A, GAMMA * A.T @ P @ B], [GAMMA * B.T @ P @ A, R + GAMMA * B.T @ P @ B]])
    L = greedy_gain(H, 1e-12)
    assert L is not None and L.shape == (1 + m,)
    closed = A - B @ L[None, :]
    residual = Q + R[0, 0] * np.outer(L, L) + GAMMA * closed.T @ P @ closed - P
    assert np.max(np.abs(residual)) <= 1e-10 * np.max(np.abs(P))


def test_greedy_gain_refuses_unusable_estimates():
    """H_uu <= 0, a non-finite H and an indefinite minimised Q-function are refused; a rank-deficient
    (positive semidefinite) minimised Q-function is accepted (its zero eigenvalue comes out of the
    elimination and eigvalsh at about -1e-17 here: the relative tolerance 1e-12 is for that round-off)."""
    selector = np.array([1.0, -1.0 / 3.0])
    psd = np.zeros((3, 3))
    psd[:2, :2] = np.outer(selector, selector)            # minimised Q: rank 1, eigenvalues {10/9, 0}
    gain = np.array([0.7, -0.2])
    H = psd.copy()
    H[:2, :2] += 0.4 * np.outer(gain, gain)                # H_uu = 0.4, H_u,eta = 0.4 gain: L = gain
    H[2, :2] = H[:2, 2] = 0.4 * gain
    H[2, 2] = 0.4
    np.testing.assert_allclose(greedy_gain(H, 1e-12), gain, rtol=1e-15)
    for h_uu in (0.0, -0.4):
        refused = H.copy()
        refused[2, 2] = h_uu
        assert greedy_gain(refused, 1e-12) is None
    not_finite = H.copy()
    not_finite[0, 1] = not_finite[1, 0] = math.nan
    assert greedy_gain(not_finite, 1e-12) is None
    indefinite = H.copy()
    indefinite[1, 1] -= 0.1                                # minimised Q: determinant -0.1, indefinite
    assert greedy_gain(indefinite, 1e-12) is None


def test_axis_learner_scalar_greedy_equals_the_general_one():
    """For m = 1 AxisLearner writes eq. (27) and its guard out on the six parameters (the Drake block's hot
    path): the same gains as greedy_gain, and the same refusals, on estimates near and far from the optimum."""
    learner = AxisLearner(LearnerConfig())
    rng = np.random.default_rng(5)
    outcomes = {"accepted": 0, "refused": 0}
    for _ in range(200):
        root = rng.normal(size=(3, 3))
        H = root @ root.T + rng.normal(scale=0.5, size=(3, 3))   # often indefinite, sometimes H_uu <= 0
        theta = learner.basis.from_matrix(H)
        fast, general = learner._greedy(theta), greedy_gain(learner.basis.to_matrix(theta), 1e-12)
        assert (fast is None) == (general is None)
        if fast is not None:
            np.testing.assert_allclose(fast, general, rtol=1e-13)
        outcomes["accepted" if fast is not None else "refused"] += 1
    assert min(outcomes.values()) > 20


# ---------------------------------------------------------------------------------------------
# Exploration
# ---------------------------------------------------------------------------------------------
def test_exploration_sequence_is_order_independent_and_uniform():
    forward = ExplorationSequence(7, 2, chunk=100)
    backward = ExplorationSequence(7, 2, chunk=100)
    ks = list(range(0, 1000, 3))
    a = np.array([forward.value(k) for k in ks])
    b = np.array([backward.value(k) for k in reversed(ks)])[::-1]
    np.testing.assert_array_equal(a, b)
    other = ExplorationSequence(8, 2, chunk=100)
    assert not np.allclose(a, [other.value(k) for k in ks])
    values = ExplorationSequence(0, 1).values(0, 20000)[:, 0]
    assert values.min() >= -1 and values.max() <= 1
    assert np.var(values) == pytest.approx(1 / 3, rel=0.03)                 # uniform, not binary
    assert np.mean(np.abs(values) > 0.99) < 0.02


def test_scheduler_identifies_be_and_sets_amplitude():
    config = ExplorationConfig()
    scheduler = ExplorationScheduler(config)
    state = scheduler.initial_state()
    Ae, Be = _env(0.11)
    rng = np.random.default_rng(3)
    x = 0.0
    assert scheduler.amplitude(state) == config.min_amplitude
    for k in range(200):
        fe = -(-1.6 * x + 0.1) + scheduler.amplitude(state) * rng.uniform(-1, 1)
        x_next = Ae * x + Be * fe
        new = scheduler.update(state, x, fe, x_next)
        assert new is not state
        state, x = new, x_next
    assert scheduler.be_estimate(state) == pytest.approx(Be, rel=1e-6)
    assert scheduler.amplitude(state) == pytest.approx(config.target_step_m / abs(Be), rel=1e-6)
    # clipping at both ends
    low = dataclasses.replace(config, target_step_m=1e-6)
    assert ExplorationScheduler(low).amplitude(state) == low.min_amplitude
    high = dataclasses.replace(config, target_step_m=1.0)
    assert ExplorationScheduler(high).amplitude(state) == high.max_amplitude


def test_exploration_signal_kinds():
    for kind in ("white", "sines"):
        signal = ExplorationSignal(ExplorationConfig(kind=kind, seed=2), 2)
        u = np.array([signal.unit(k) for k in range(20000)])
        assert np.sqrt(np.mean(u**2, axis=0)) == pytest.approx([1.0, 1.0], rel=0.05)
        assert ExplorationScheduler(ExplorationConfig(kind=kind, std=0.03)).amplitude(np.zeros(13)) == 0.03
    none = ExplorationSignal(ExplorationConfig(kind="none"), 2)
    assert np.all(none.unit(5) == 0)


# ---------------------------------------------------------------------------------------------
# Learner: purity, frozen environment
# ---------------------------------------------------------------------------------------------
def test_update_is_pure():
    learner = AxisLearner(LearnerConfig(), 1.0, 1.0)
    state = learner.initial_state()
    before = state.copy()
    new = learner.update(state, np.array([0.01, 0.05]), 0.02, np.array([0.012, 0.05]))
    np.testing.assert_array_equal(state, before)
    assert new.shape == (learner.state_size,) and new is not state
    again = learner.update(state, np.array([0.01, 0.05]), 0.02, np.array([0.012, 0.05]))
    np.testing.assert_array_equal(new, again)


def _frozen_loop(Ce, n_steps, config=None, seed=0, Wd=1.0, Ud=1.0, sigma0=0.05):
    """Learned loop on a constant environment, simulated here; returns the relative gain errors."""
    config = config or LearnerConfig()
    learner = AxisLearner(config, Wd, Ud)
    scheduler = ExplorationScheduler(ExplorationConfig(seed=seed))
    sequence = ExplorationSequence(seed, 1)
    Ae, Be = _env(Ce)
    A, B = augmented_system(Ae, Be, Wd)
    L_star, _ = _scipy_gain(A, B, *augmented_weights(config.S, config.R, Ud), config.gamma)
    state, s_state = learner.initial_state(), scheduler.initial_state()
    Wd = np.atleast_2d(Wd)
    eta = np.concatenate(([0.0], np.atleast_1d(sigma0)))
    errors = []
    for k in range(n_steps):
        L = learner.gain(state)
        errors.append(np.linalg.norm(L - L_star) / np.linalg.norm(L_star))
        fe = -L @ eta + scheduler.amplitude(s_state) * sequence.value(k)[0]
        eta_next = np.concatenate(([Ae * eta[0] + Be * fe], Wd @ eta[1:]))
        s_state = scheduler.update(s_state, eta[0], fe, eta_next[0])
        state = learner.update(state, eta, fe, eta_next)
        eta = eta_next
    return np.array(errors), learner, state, (A, B)


@pytest.mark.parametrize("Ce", [0.11, 0.03])
def test_lstdq_frozen_environment_converges_to_lqr(Ce):
    errors, learner, state, (A, B) = _frozen_loop(Ce, 1500)
    assert np.all(errors[300:] < 0.01), f"not within 1 % after 300 samples: max {errors[300:].max():.3g}"
    assert np.all(errors[1000:] < 1e-4), f"not within 1e-4 eventually: {errors[-1]:.3g}"
    assert learner.diverged(state) is None
    # the learned Q-function is the LQR one (eq. 23 with the discount)
    H_star = lqr_q_matrix(A, B, learner.Sbar, learner.R, learner.config.gamma)
    np.testing.assert_allclose(learner.q_matrix(state), H_star, rtol=1e-3, atol=1e-3 * np.abs(H_star).max())


def test_lstdq_frozen_environment_sine_exosystem():
    """m = 2: sigma rotates (0.5 Hz sine reference); p = 4, 10 basis functions."""
    omega = 2 * math.pi * 0.5 * T
    Wd = np.array([[math.cos(omega), -math.sin(omega)], [math.sin(omega), math.cos(omega)]])
    errors, learner, state, _ = _frozen_loop(0.11, 2000, Wd=Wd, Ud=np.array([[1.0, 0.0]]),
                                             sigma0=np.array([0.0, 0.03]))
    assert learner.n == 10 and learner.gain(state).shape == (3,)
    assert np.all(errors[1000:] < 1e-3), errors[1000:].max()


def test_vi_stat_frozen_environment_converges():
    errors, _, _, _ = _frozen_loop(0.11, 2000, LearnerConfig(method="vi_stat"))
    assert np.all(errors[1500:] < 1e-3), errors[1500:].max()


# ---------------------------------------------------------------------------------------------
# Paper environment (eq. 69), default method and exploration, through the study harness
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def paper_runs():
    study = _study()
    L_star = study.lqr_gains(2 * study.PERIOD, LearnerConfig())
    return {seed: study.simulate(LearnerConfig(), ExplorationConfig(seed=seed), L_star=L_star) for seed in (0, 1, 2)}


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_paper_environment_default_design(paper_runs, seed):
    result = paper_runs[seed]
    assert result["diverged"] is None
    assert result["median_error"] <= 0.005, result["median_error"]
    assert result["max_error"] <= 0.05, result["max_error"]
    assert result["max_step"] <= 0.006, result["max_step"]
    assert result["cost_ratio"] <= 1.05, result["cost_ratio"]
    assert result["us_per_update"] < 1000


# ---------------------------------------------------------------------------------------------
# Errata
# ---------------------------------------------------------------------------------------------
def test_e2_undiscounted_problem_has_no_dare_solution_but_vi_gain_converges():
    Ae, Be = _env(0.11)
    A, B = augmented_system(Ae, Be, 1.0)
    Q, R = augmented_weights(1.0, 0.2, 1.0)
    with pytest.raises(np.linalg.LinAlgError):
        scipy.linalg.solve_discrete_are(A, B, Q, R)
    with pytest.raises(ValueError, match="stabilisable"):
        discounted_lqr_gain(A, B, Q, R, 1.0)
    # PBH: the set-point mode lambda = 1 is uncontrollable
    assert np.linalg.matrix_rank(np.hstack([A - np.eye(2), B])) == 1
    # undiscounted value iteration (eq. 19-20) from P = 0
    P = np.zeros((2, 2))
    gains, p_ss = [], []
    for _ in range(3000):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ A - A.T @ P @ B @ K
        gains.append(K[0])
        p_ss.append(P[1, 1])
    assert np.abs(gains[-1] - gains[-2]).max() < 1e-12                       # the gain converges
    increment = np.diff(p_ss)[-100:]
    expected = 0.2 * KE**2 / (1 + 0.2 * KE**2)                              # R Ke^2 / (1 + R Ke^2), S = 1
    np.testing.assert_allclose(increment, expected, rtol=1e-9)               # P_ss grows without bound
    # the discounted gains approach the undiscounted VI limit as gamma -> 1
    L99, _ = discounted_lqr_gain(A, B, Q, R, 0.99)
    L999, _ = discounted_lqr_gain(A, B, Q, R, 0.999)
    limit = gains[-1]
    assert np.linalg.norm(L99 - limit) / np.linalg.norm(limit) < 0.05
    assert np.linalg.norm(L999 - limit) / np.linalg.norm(limit) < 0.005


def _closed_loop_regressors(n_axes: int, n_steps: int = 400, seed: int = 5) -> np.ndarray:
    """z(k) = [x (n_axes); sigma (n_axes, constant); fe (n_axes)] of independent axes under exploration."""
    rng = np.random.default_rng(seed)
    Ae, Be = _env(0.11)
    x = np.zeros(n_axes)
    sigma = np.full(n_axes, 0.05)
    rows = []
    for _ in range(n_steps):
        fe = 1.6 * x - 1.9 * sigma + 0.02 * rng.uniform(-1, 1, n_axes)
        rows.append(np.concatenate([x, sigma, fe]))
        x = Ae * x + Be * fe
    return np.array(rows)


def _rank(matrix: np.ndarray) -> int:
    scaled = matrix / np.linalg.norm(matrix, axis=0)
    return int(np.linalg.matrix_rank(scaled, tol=1e-9 * np.sqrt(matrix.shape[0])))


def test_e3_kronecker_basis_and_joint_learner_are_rank_deficient():
    # single axis: unique basis has full rank 6; z kron z has 9 columns but rank 6
    z = _closed_loop_regressors(1)
    unique = np.array([QuadraticBasis(3).features(row) for row in z])
    kron = np.array([np.kron(row, row) for row in z])
    assert unique.shape[1] == 6 and _rank(unique) == 6
    assert kron.shape[1] == 9 and _rank(kron) == 6
    # joint 2-axis learner with constant sigma in R^2: 21 monomials, 15 independent
    z2 = _closed_loop_regressors(2)
    joint = np.array([QuadraticBasis(6).features(row) for row in z2])
    assert joint.shape[1] == 21
    assert _rank(joint) == 15
    # Kronecker basis with forgetting EWRLS (eq. 35-37): the never-excited directions of the
    # covariance grow as c0 alpha^-k
    alpha, c0 = 0.88, 1e4
    N = c0 * np.eye(9)
    for row in z[:150]:
        phi = np.kron(row, row)
        Nphi = N @ phi
        gain = Nphi / (alpha + phi @ Nphi)
        N = (N - np.outer(gain, Nphi)) / alpha
    largest = np.linalg.eigvalsh(0.5 * (N + N.T))[-1]
    assert largest == pytest.approx(c0 * alpha**-150, rel=1e-6)


@pytest.mark.slow
def test_e4_paper_method_loses_the_loop_at_default_exploration():
    """Measured (docs/exploration_study.md): the paper's per-step EWRLS value iteration applies
    destabilising greedy gains within ~100 samples on every seed at the default exploration."""
    study = _study()
    for seed in (0, 1, 2):
        result = study.simulate(LearnerConfig(method="paper"), ExplorationConfig(seed=seed),
                                n_steps=1000, baseline=False)
        x = result["learned"]["x"]
        first_bad = int(np.argmax(~(np.abs(x) < 1.0)))
        assert 0 < first_bad < 200, (seed, first_bad)                       # |x| > 1 m: loop unstable
        assert result["max_error"] == math.inf
        # the default lstdq learner on the same exploration stays bounded
        good = study.simulate(LearnerConfig(), ExplorationConfig(seed=seed), n_steps=1000, baseline=False)
        assert np.all(np.abs(good["learned"]["x"]) < 0.1)


def test_e4_paper_method_diverged_flag():
    learner = AxisLearner(LearnerConfig(method="paper"))
    state = learner.initial_state()
    state = learner.update(state, np.array([0.01, 0.05]), 0.01, np.array([50.0, 0.05]))
    assert "unstable" in learner.diverged(state)


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("gamma", [0.0, 1.0, 1.5, -0.2])
def test_bad_gamma(gamma):
    with pytest.raises(ValueError, match=r"gamma must be in \(0, 1\)"):
        LearnerConfig(gamma=gamma)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(alpha=0.0), "alpha must be in"),
        (dict(alpha=1.01), "alpha must be in"),
        (dict(R=0.0), "R must be > 0"),
        (dict(R=-1.0), "R must be > 0"),
        (dict(S=-1.0), "S must be >= 0"),
        (dict(soft_update=1.0), "soft_update must be in"),
        (dict(prior=0.0), "prior must be > 0"),
        (dict(gamma=float("nan")), "gamma must be finite"),
        (dict(R=float("inf")), "R must be finite"),
        (dict(method="rls"), "method must be one of"),
        (dict(warmup_steps=-1), "warmup_steps must be >= 0"),
        (dict(covariance_cap=0.0), "covariance_cap must be"),
        (dict(initial_gain=(0.0, float("nan"))), "initial_gain must be finite"),
        (dict(initial_gain=((0.0, 1.0),)), "initial_gain must be a 1-D"),
    ],
)
def test_bad_learner_config(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LearnerConfig(**kwargs)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(kind="binary"), "kind must be one of"),
        (dict(target_step_m=0.0), "target_step_m must be > 0"),
        (dict(min_amplitude=0.3), "max_amplitude must be >= min_amplitude"),
        (dict(rls_forgetting=0.0), "rls_forgetting must be in"),
        (dict(std=float("nan")), "std must be finite"),
        (dict(seed=-1), "seed must be >= 0"),
    ],
)
def test_bad_exploration_config(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ExplorationConfig(**kwargs)


def test_bad_shapes():
    with pytest.raises(ValueError, match="Wd must have shape"):
        AxisLearner(LearnerConfig(), np.ones((2, 3)), np.ones((1, 2)))
    with pytest.raises(ValueError, match="Ud must have shape"):
        AxisLearner(LearnerConfig(), np.eye(2), np.ones((1, 3)))
    with pytest.raises(ValueError, match="Wd must be finite"):
        AxisLearner(LearnerConfig(), np.array([[np.nan]]), 1.0)
    with pytest.raises(ValueError, match=r"initial_gain must have shape \(2,\)"):
        AxisLearner(LearnerConfig(initial_gain=(1.0, 2.0, 3.0)), 1.0, 1.0)
    with pytest.raises(ValueError, match="Be must be finite"):
        augmented_system(0.9, float("inf"), 1.0)


def _feed(learner, a, b, exploration_std, steps, rng):
    """Transitions of x(k+1) = a x + b fe at random x (a non-stabilising policy when gamma a^2 > 1)."""
    state = learner.initial_state()
    for _ in range(steps):
        eta = np.array([rng.normal() * 0.01, 0.05])
        fe = -float(learner.gain(state) @ eta) + exploration_std * rng.normal()
        state = learner.update(state, eta, fe, np.array([a * eta[0] + b * fe, eta[1]]))
        if learner.diverged(state):
            return state
    return state


def test_excited_learner_with_no_admissible_h_uu_is_reported_diverged():
    # L0 = 0 on an unstable environment (gamma a^2 = 1.43 > 1): its Q-function does not exist, every
    # candidate is refused while the data are excited, and the learner says so after max_rejections
    learner = AxisLearner(LearnerConfig(max_rejections=50))
    state = _feed(learner, 1.2, 0.1, 1e-3, 300, np.random.default_rng(0))
    message = learner.diverged(state)
    assert message is not None and "H_uu <= 0" in message and "50 consecutive" in message
    assert state[2] == 50 and state[0] <= 60        # 50 refusals in a row, from (almost) the start


def test_unexcited_refusals_hold_the_gain_without_divergence():
    # the same data without exploration: fe = -L eta exactly, nothing identifies H_uu, the refusals
    # hold L0 and are not counted (exploration switched off must not end the run)
    learner = AxisLearner(LearnerConfig(max_rejections=50))
    state = _feed(learner, 1.2, 0.1, 0.0, 300, np.random.default_rng(0))
    assert learner.diverged(state) is None and state[0] == 300 and state[2] == 0
    np.testing.assert_array_equal(learner.gain(state), np.zeros(2))


def test_exosystem_checks_wd_with_the_one_spectral_radius(monkeypatch):
    """ExosystemConfig's Assumption-3.2 check uses systems.lmi.spectral_radius (one home). A rotation
    scaled by 1.001 (complex pair, |lambda| = 1.001 by construction, no eigen-solver in the test) is
    refused, the unit rotation accepted. Mutation check: replacing the shared function by one that
    returns 2 must make a stable Wd fail; an inlined copy (the defect) would ignore the replacement."""
    import systems.exosystem as exosystem_module
    import systems.lmi as lmi
    from systems.exosystem import ExosystemConfig

    angle = 0.3
    rotation = [[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]]
    ExosystemConfig(Wd=rotation, Ud=[[1.0, 0.0]], sigma0=[[1.0, 0.0], [1.0, 0.0]])
    with pytest.raises(ValueError, match="spectral radius 1.001"):
        ExosystemConfig(Wd=(1.001 * np.array(rotation)).tolist(), Ud=[[1.0, 0.0]], sigma0=[[1.0, 0.0], [1.0, 0.0]])
    assert exosystem_module.spectral_radius is lmi.spectral_radius
    monkeypatch.setattr(exosystem_module, "spectral_radius", lambda matrix: 2.0)
    with pytest.raises(ValueError, match="spectral radius 2"):
        ExosystemConfig(Wd=rotation, Ud=[[1.0, 0.0]], sigma0=[[1.0, 0.0], [1.0, 0.0]])

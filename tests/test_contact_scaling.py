"""The contact learner and its oracle in any consistent units (docs/contact.md "Physical scale").

The same physical problem written in N and m, in mN and mm, and in kN and m must give the same
policy (K is dimensionless) and the same relative policy error; the oracle is checked against
SciPy's DARE with a cross term built here from Ke, Ce, T, S, R, gamma at the paper's scale (1 mN)
and at a physical scale (several N).
"""
import math

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from systems.contact_learning import (ContactAxisLearner, ContactConfig, ContactExploration, contact_oracle_gain,
                                      limit_reference)

T, GAMMA, SIGMA = 0.01, 0.99, 0.005


def scipy_oracle(Ce, Ke, S, R, gamma=GAMMA, T=T):
    """Position policy a = K [x; sigma] of the averaged-force contact, from SciPy's DARE (test oracle).

    fe = -(Ce (a - x)/T + Ke (x + a)/2) = fx x + fa a; cost S (x - sigma)^2 + R fe^2; discount by
    scaling A, B with sqrt(gamma)."""
    fx, fa = Ce / T - Ke / 2.0, -(Ce / T + Ke / 2.0)
    A = math.sqrt(gamma) * np.array([[0.0, 0.0], [0.0, 1.0]])
    B = math.sqrt(gamma) * np.array([[1.0], [0.0]])
    Q = S * np.array([[1.0, -1.0], [-1.0, 1.0]]) + R * fx * fx * np.array([[1.0, 0.0], [0.0, 0.0]])
    N = np.array([[R * fx * fa], [0.0]])
    Ra = np.array([[R * fa * fa]])
    P = solve_discrete_are(A, B, Q, Ra, s=N)
    K = np.linalg.solve(Ra + B.T @ P @ B, B.T @ P @ A + N.T)
    return -K.reshape(-1)


# (Ce, Ke, S, R): the paper's scale (mN forces) and a physical one (N forces)
PROBLEMS = {"paper (mN)": (0.11, 0.4, 1.0, 0.2), "physical (N)": (10.0, 500.0, 1.0, 4e-8)}
TARGETS_N = {"paper (mN)": 0.008, "physical (N)": 1.0}     # exploration force signal |w_u| rms(u)


@pytest.mark.parametrize("name", sorted(PROBLEMS))
@pytest.mark.parametrize("force_unit, length_unit", [(1.0, 1.0), (1e3, 1e3), (1e-3, 1.0)])
def test_oracle_matches_scipy_in_any_units(name, force_unit, length_unit):
    """Forces in N, mN or kN, lengths in m or mm: the oracle's K (dimensionless) equals SciPy's DARE
    of the problem in SI units. Tolerance 1e-7 relative: Drake's and SciPy's DARE solvers (~1e-10)
    after the elimination of the cross term."""
    Ce, Ke, S, R = PROBLEMS[name]
    c, ell = force_unit, length_unit
    K = contact_oracle_gain(Ce * c / ell, Ke * c / ell, T, S / ell ** 2, R / c ** 2, GAMMA)
    reference = scipy_oracle(Ce, Ke, S, R)
    np.testing.assert_allclose(K, reference, rtol=1e-7, atol=1e-9 * np.abs(reference).max())


def eq69(k, offset, amplitude, rate=2e-3):
    return offset + amplitude * math.sin(rate * k)


EVERY = 20     # the policy error is evaluated every EVERY samples (one SciPy DARE each)


def run_sampled(Ce0, Ce1, Ke, S, R, target_N, force_unit=1.0, length_unit=1.0, noise=0.0, n=4000,
                fit_offset=False, offset=lambda k: 0.0):
    """The numpy learner on the sampled contact model, the physics in SI, the learner in other units.

    One-step tracker x(k+1) = xr(k+1); Ce(k) of eq. 69's form (Ce0 + Ce1 sin(2e-3 k)) [N s/m], Ke
    [N/m], S [1/m^2], R [1/N^2], exploration force target [N], force noise std [N], offset(k) [N].
    The learner sees forces in units of 1/force_unit N and lengths in 1/length_unit m (every force- or
    length-dimensioned setting converted). Returns the per-sample relative policy error against the
    SciPy oracle of the SI problem, shape (n,)."""
    c, ell = force_unit, length_unit
    base = ContactConfig()
    config = ContactConfig(warmup_steps=200, fit_offset=fit_offset, max_step_m=base.max_step_m * ell,
                           max_step_change_m=base.max_step_change_m * ell, max_state=base.max_state * ell,
                           exploration_rms_m=base.exploration_rms_m * ell, exploration_force_target_N=target_N * c)
    learner = ContactAxisLearner(config, GAMMA, S / ell ** 2, R / c ** 2)
    exploration = ContactExploration(config, T, 1)
    rng = np.random.default_rng(3)
    state, explore = learner.initial_state(), exploration.initial_state()
    x, xr, step, sigma = 0.0, 0.0, 0.0, SIGMA            # SI
    errors = np.zeros(n // EVERY)
    for k in range(n):
        Ce = eq69(k, Ce0, Ce1)
        K = learner.gain(state)
        target = K @ [x * ell, sigma * ell] + exploration.values(k, [explore[0]])[0]
        a_u = limit_reference(xr * ell, step * ell, target, config.max_step_m, config.max_step_change_m)
        a = a_u / ell
        step, xr = a - xr, a
        f = -(Ce * (a - x) / T + Ke * (x + a) / 2.0) + offset(k) + noise * rng.standard_normal()
        state = learner.update(state, [x * ell, sigma * ell], a_u, f * c, [a_u, sigma * ell])
        assert learner.diverged(state) is None
        explore = exploration.update(explore, a_u - x * ell, learner.force_coefficients(state)[1])
        if k % EVERY == 0:
            oracle = scipy_oracle(Ce, Ke, S, R)
            errors[k // EVERY] = np.linalg.norm(learner.gain(state) - oracle) / np.linalg.norm(oracle)
        x = a
    return errors


@pytest.mark.parametrize("name", sorted(PROBLEMS))
def test_the_learner_gives_the_same_relative_policy_error_in_any_units(name):
    """The same problem in (N, m), (mN, mm) and (kN, m): the relative policy error agrees to 1e-7
    absolute (it is ~1e-5 itself; the unit conversions' round-off, ~1e-16, grows through 4000 LSTD-Q
    solves to the 1e-8 measured; without the internal scaling the runs differ by 1e-6 .. 2e-5), and
    the learner is right at both scales (median <= 0.1 %, max <= 1 % after the first 1000 samples)."""
    Ce, Ke, S, R = PROBLEMS[name]
    si = run_sampled(Ce, 0.8 * Ce, Ke, S, R, TARGETS_N[name])
    for c, ell in [(1e3, 1e3), (1e-3, 1.0)]:
        other = run_sampled(Ce, 0.8 * Ce, Ke, S, R, TARGETS_N[name], c, ell)
        np.testing.assert_allclose(other, si, rtol=0.0, atol=1e-7)
    settled = si[1000 // EVERY:]
    assert np.median(settled) <= 1e-3
    assert np.max(settled) <= 1e-2

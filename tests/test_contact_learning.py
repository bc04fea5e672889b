"""Contact mode learner math: relabelling, the force fit, guards, exploration and reference limits."""
import math

import numpy as np
import pytest

from contact_surrogate import lagging_arm_transitions
from systems.contact_learning import (ContactAxisLearner, ContactConfig, ContactExploration, ForceFit,
                                      contact_oracle_gain, limit_reference)
from systems.environment import ConstantProfile
from systems.exosystem import ExosystemConfig
from systems.impedance import LearnerDivergedError
from systems.position_learner import PositionLearner

T = 0.01
SIGMA = 0.05


def behaviour_run(Ce, Ke, n=3000, noise_std=0.0):
    """A fixed exploring policy c = 0.5 x + 0.45 sigma + 2 mm sines on the lagging surrogate arm;
    returns (x (n+1,), commanded c (n,), averaged force (n,))."""
    exploration = ContactExploration(ContactConfig(), T, 1)
    x, c = np.zeros(n + 1), np.zeros(n)
    previous_x = previous_c = 0.0
    for k in range(n):
        c[k] = 0.5 * x[k] + 0.45 * SIGMA + 0.002 * exploration.signal.unit(k)[0]
        x[k + 1] = 0.63 * c[k] - 0.48 * previous_c + 1.25 * x[k] - 0.40 * previous_x
        previous_x, previous_c = x[k], c[k]
    # the same surrogate, replayed open loop from the commands: its force is the sensor's
    replay, force = lagging_arm_transitions(Ce, Ke, T, c, noise_std)
    np.testing.assert_allclose(replay, x, atol=1e-15)
    return x, c, force


def learn(x, actions, force, config):
    learner = ContactAxisLearner(config)
    state = learner.initial_state()
    for k in range(len(actions)):
        state = learner.update(state, [x[k], SIGMA], actions[k], force[k], [x[k + 1], SIGMA])
    return learner, state


@pytest.mark.parametrize("force_model", ["fitted", "measured"])
def test_relabelling_with_the_realized_position_removes_the_bias_of_the_commanded_action(force_model):
    """The arm is not a one-step tracker: labelled with the commanded reference, the transitions are
    not Markov in [x, sigma] and the learned policy is biased; labelled with the reached position
    x(k+1), the same data give the oracle's policy."""
    Ce, Ke = 0.1, 0.4
    x, commanded, force = behaviour_run(Ce, Ke)
    oracle = contact_oracle_gain(Ce, Ke, T, 1.0, 0.2, 0.99)
    config = ContactConfig(warmup_steps=50, force_model=force_model)
    learner, realized = learn(x, x[1:], force, config)
    error = np.linalg.norm(learner.gain(realized) - oracle) / np.linalg.norm(oracle)
    assert error < 1e-4
    learner, biased = learn(x, commanded, force, config)
    assert np.linalg.norm(learner.gain(biased) - oracle) / np.linalg.norm(oracle) > 0.1


def test_fitted_force_learner_is_robust_to_force_noise_on_a_frozen_environment():
    Ce, Ke = 0.05, 0.4
    x, _, force = behaviour_run(Ce, Ke, n=6000, noise_std=0.002)
    oracle = contact_oracle_gain(Ce, Ke, T, 1.0, 0.2, 0.99)
    learner, state = learn(x, x[1:], force, ContactConfig(warmup_steps=50))
    assert learner.diverged(state) is None
    assert np.linalg.norm(learner.gain(state) - oracle) / np.linalg.norm(oracle) < 0.03
    w_x, w_u = learner.force_coefficients(state)
    assert w_x == pytest.approx(-Ke, abs=0.15)
    assert w_u == pytest.approx(-(Ce / T + Ke / 2), rel=0.03)


def test_force_fit_tracks_a_drifting_force_law_without_lag():
    """fm = w_x(k) x + w_u(k) u with w_u drifting linearly: the fit at the current sample (tau = 0)
    follows it; a fit without a trend would lag by ~memory/2 samples."""
    rng = np.random.default_rng(0)
    fit = ForceFit(memory_min=200.0, memory_max=200.0)
    state = fit.initial_state()
    for k in range(3000):
        w_u = -5.0 - 0.004 * k
        x, u = 0.05 + 0.002 * rng.uniform(-1, 1), 0.002 * rng.uniform(-1, 1)
        state = fit.update(state, x, u, -0.4 * x + w_u * u)
    w = fit.coefficients(state)
    assert w[1] == pytest.approx(-5.0 - 0.004 * 2999, rel=1e-5)
    assert w[0] == pytest.approx(-0.4, rel=1e-4)


def test_force_fit_memory_grows_with_noise_and_shrinks_without():
    rng = np.random.default_rng(1)
    fit = ForceFit()
    quiet, noisy = fit.initial_state(), fit.initial_state()
    for k in range(3000):
        x, u = 0.05 + 0.002 * rng.uniform(-1, 1), 0.002 * rng.uniform(-1, 1)
        f = -0.4 * x - 5.0 * u
        quiet = fit.update(quiet, x, u, f)
        noisy = fit.update(noisy, x, u, f + 0.002 * rng.standard_normal())
    assert quiet[0] == fit.memory_min
    assert noisy[0] > 5 * fit.memory_min


def test_learner_reports_an_unstable_loop():
    learner = ContactAxisLearner()
    state = learner.update(learner.initial_state(), [0.0, SIGMA], 0.5, 0.0, [0.5, SIGMA])
    assert "max_state" in learner.diverged(state)


def test_position_learner_block_stops_with_learner_diverged_error():
    """A tip that is (measured) 0.5 m inside the environment: the block raises, it does not go on."""
    from pydrake.systems.analysis import Simulator

    block = PositionLearner(ExosystemConfig(), ContactConfig(), T)
    context = block.CreateDefaultContext()
    block.GetInputPort("position").FixValue(context, [0.5, 0.0])
    block.GetInputPort("sigma").FixValue(context, [SIGMA, SIGMA])
    block.GetInputPort("measured_force").FixValue(context, [0.0, 0.0])
    simulator = Simulator(block, context)
    with pytest.raises(LearnerDivergedError, match="axis 0 .*max_state"):
        simulator.AdvanceTo(5 * T)


def test_reference_limits_bound_step_and_step_change():
    previous, step = 0.0, 0.0
    values = []
    for target in [0.05] * 20 + [-0.05] * 20:
        new = limit_reference(previous, step, target, 0.003, 0.001)
        values.append(new)
        step, previous = new - previous, new
    steps = np.diff(np.concatenate([[0.0], values]))
    assert np.max(np.abs(steps)) <= 0.003
    assert np.max(np.abs(np.diff(np.concatenate([[0.0], steps])))) <= 0.001 + 1e-15
    assert limit_reference(0.01, 0.0, 0.0105, 0.003, 0.001) == 0.0105     # inside the limits: unchanged


def test_exploration_is_band_limited_and_its_gain_adapts_towards_the_force_target():
    config = ContactConfig()
    exploration = ContactExploration(config, T, 2)
    e = np.array([exploration.values(k, [1.0, 1.0]) for k in range(4096)])
    assert np.sqrt(np.mean(e ** 2)) == pytest.approx(config.exploration_rms_m, rel=0.1)
    spectrum = np.abs(np.fft.rfft(e[:, 0]))
    frequencies = np.fft.rfftfreq(len(e), T)
    outside = (frequencies < 0.8 * config.exploration_f_min_hz) | (frequencies > 1.2 * config.exploration_f_max_hz)
    assert np.sum(spectrum[outside] ** 2) < 0.05 * np.sum(spectrum ** 2)
    state = exploration.initial_state()
    for _ in range(2000):      # weak force signal (|w_u| rms(u) = 1 mN): more exploration
        state = exploration.update(state, 0.001, 1.0)
    assert state[0] == config.exploration_gain_max
    with pytest.raises(ValueError, match="contact.exploration_f_max_hz"):
        ContactExploration(ContactConfig(exploration_f_max_hz=25.0, exploration_f_min_hz=2.0), 0.02, 1)


def test_profile_with_nonpositive_damping_is_refused():
    with pytest.raises(ValueError, match="environment.Ce"):
        ConstantProfile(Ce=0.0)

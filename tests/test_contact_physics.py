"""Contact mode: the oracle against SciPy, the averaged-force model, the sensor average, the contact force."""
import math

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, Sine

from systems.arm import ArmParameters, PlantKinematics, build_arm_plant
from systems.contact_environment import ContactEnvironment
from systems.contact_learning import (ContactConfig, contact_lqr_data, contact_oracle_gain, contact_transition,
                                      discounted_lqr_gain_cross)
from systems.environment import ConstantProfile, SinusoidProfile
from systems.qlearning import exogenous_lqr_gain
from systems.sensors import AveragingForceSensor

T = 0.01


def scipy_gain(A, B, Q, R, N, gamma):
    """u = -K x of the discounted cross-term LQR: SciPy's DARE on (sqrt(g) A, sqrt(g) B) with s = N."""
    root = math.sqrt(gamma)
    X = scipy.linalg.solve_discrete_are(root * A, root * B, Q, R, s=N)
    return np.linalg.solve(R + gamma * B.T @ X @ B, gamma * B.T @ X @ A + N.T), X


@pytest.mark.parametrize("Ce, Ke, gamma", [(0.01, 0.4, 0.99), (0.1, 0.4, 0.99), (0.21, 0.4, 0.999),
                                           (0.05, 2.0, 0.95)])
def test_oracle_matches_scipy_dare_with_cross_term(Ce, Ke, gamma):
    A, B, Q, Ra, N = contact_lqr_data(Ce, Ke, T, 1.0, 0.2, 1.0, 1.0)
    K_ref, X = scipy_gain(A, B, Q, Ra, N, gamma)
    K, P = discounted_lqr_gain_cross(A, B, Q, Ra, N, gamma)
    np.testing.assert_allclose(K, K_ref, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(P, X, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(contact_oracle_gain(Ce, Ke, T, 1.0, 0.2, gamma), -K_ref.reshape(-1), rtol=1e-8)


def test_general_cross_term_lqr_matches_scipy_on_a_random_system():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 3)) * 0.6
    B = rng.normal(size=(3, 2))
    M = rng.normal(size=(5, 5))
    W = M @ M.T + 0.1 * np.eye(5)                 # [[Q, N], [N', R]] > 0
    Q, N, R = W[:3, :3], W[:3, 3:], W[3:, 3:]
    K_ref, _ = scipy_gain(A, B, Q, R, N, 0.97)
    K, _ = discounted_lqr_gain_cross(A, B, Q, R, N, 0.97)
    np.testing.assert_allclose(K, K_ref, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("Ce", [0.01, 0.05, 0.11, 0.21])
def test_oracle_equals_force_policy_form(Ce):
    """x+ = a = Ae' x + Be' fe: the force-policy LQR fe = -L eta gives a = (Ae' - Be' L1) x - Be' L2 sigma."""
    Ae, Be = contact_transition(Ce, 0.4, T)
    L, _ = exogenous_lqr_gain(Ae, Be, np.eye(1), np.eye(1), 1.0, 0.2, 0.99)
    K = contact_oracle_gain(Ce, 0.4, T, 1.0, 0.2, 0.99)
    np.testing.assert_allclose(K, [Ae - Be * L[0], -Be * L[1]], rtol=1e-8)


def test_oracle_with_a_two_state_exosystem_matches_scipy():
    c, s = math.cos(0.01), math.sin(0.01)
    Wd, Ud = np.array([[c, s], [-s, c]]), np.array([[1.0, 0.0]])
    A, B, Q, Ra, N = contact_lqr_data(0.08, 0.4, T, 1.0, 0.2, Wd, Ud)
    K_ref, _ = scipy_gain(A, B, Q, Ra, N, 0.99)
    np.testing.assert_allclose(contact_oracle_gain(0.08, 0.4, T, 1.0, 0.2, 0.99, Wd, Ud), -K_ref.reshape(-1),
                               rtol=1e-7, atol=1e-10)


def test_averaged_force_model_is_exact_for_linear_motion():
    """Ae', Be' against a numerical average of f = -(Ce xdot + Ke x) over x(t) = x + (a - x) t / T."""
    Ce, Ke, x, a = 0.03, 0.7, 0.012, 0.015
    force = lambda t: -(Ce * (a - x) / T + Ke * (x + (a - x) * t / T))
    average = scipy.integrate.quad(force, 0.0, T)[0] / T
    Ae, Be = contact_transition(Ce, Ke, T)
    assert a == pytest.approx(Ae * x + Be * average, rel=1e-12)


def run_sensor(force_system, n_steps, **kwargs):
    builder = DiagramBuilder()
    source = builder.AddSystem(force_system)
    sensor = builder.AddSystem(AveragingForceSensor(2, T, **kwargs))
    builder.Connect(source.get_output_port(0), sensor.GetInputPort("force"))
    measured = LogVectorOutput(sensor.GetOutputPort("measured_force"), builder, T)
    average = LogVectorOutput(sensor.GetOutputPort("average_force"), builder, T)
    simulator = Simulator(builder.Build())
    integrator = ResetIntegratorFromFlags(simulator, "runge_kutta3", T)
    integrator.set_target_accuracy(1e-10)
    simulator.AdvanceTo(n_steps * T)
    context = simulator.get_context()
    return measured.FindLog(context).data().T, average.FindLog(context).data().T


def test_sensor_average_equals_closed_form_integral_of_a_sine():
    amplitude, omega, phase = np.array([0.3, 0.1]), np.array([40.0, 170.0]), np.array([0.2, 1.0])
    measured, average = run_sensor(Sine(amplitude, omega, phase), 50, bias=(0.01, -0.02))
    k = np.arange(1, 51)[:, None]
    # at t = kT: average over [(k-1)T, kT] of A sin(w t + p) = A (cos(w (k-1)T + p) - cos(w kT + p)) / (w T)
    expected = amplitude * (np.cos(omega * (k - 1) * T + phase) - np.cos(omega * k * T + phase)) / (omega * T)
    np.testing.assert_allclose(average[1:], expected, atol=1e-7)
    np.testing.assert_allclose(measured[1:], expected + [0.01, -0.02], atol=1e-7)
    # and it is not the sample at either end of the interval
    assert np.max(np.abs(expected - amplitude * np.sin(omega * k * T + phase))) > 0.05


def test_sensor_noise_statistics_and_dropouts_hold_the_last_value():
    measured, average = run_sensor(ConstantVectorSource(np.array([0.02, -0.01])), 2000, noise_std=0.002, seed=4)
    noise = measured[1:] - average[1:]
    np.testing.assert_allclose(average[1:], [[0.02, -0.01]] * 2000, atol=1e-12)
    assert np.std(noise) == pytest.approx(0.002, rel=0.05) and abs(np.mean(noise)) < 2e-4
    held, _ = run_sensor(ConstantVectorSource(np.array([0.02, -0.01])), 500, noise_std=0.002,
                         dropout_probability=0.5, seed=4)
    repeats = np.mean(np.all(held[2:] == held[1:-1], axis=1))
    assert 0.4 < repeats < 0.6


def test_sensor_rejects_bad_parameters():
    with pytest.raises(ValueError, match="faults.force_noise_std"):
        AveragingForceSensor(2, T, noise_std=-0.001)
    with pytest.raises(ValueError, match="faults.force_dropout_probability"):
        AveragingForceSensor(2, T, dropout_probability=1.0)
    with pytest.raises(ValueError, match="contact.force_bias_N"):
        AveragingForceSensor(2, T, bias=math.nan)


def test_contact_force_and_its_generalized_force_against_the_plant():
    arm = ArmParameters()
    p_rest = (-0.09, 0.16)
    env = ContactEnvironment(ConstantProfile(Ce=(0.05, 0.2), Ke=(0.4, 1.5)), T, p_rest, arm.lengths)
    context = env.CreateDefaultContext()
    q, v = np.array([1.1, 1.9]), np.array([0.3, -0.7])
    env.GetInputPort("state").FixValue(context, np.concatenate([q, v]))
    kinematics = PlantKinematics(build_arm_plant(arm))
    x = kinematics.position(q) - p_rest
    xdot = kinematics.jacobian(q) @ v
    f = -(np.array([0.05, 0.2]) * xdot + np.array([0.4, 1.5]) * x)
    np.testing.assert_allclose(env.GetOutputPort("penetration").Eval(context), x, atol=1e-12)
    np.testing.assert_allclose(env.GetOutputPort("force").Eval(context), f, atol=1e-12)
    np.testing.assert_allclose(env.GetOutputPort("generalized_force").Eval(context),
                               kinematics.jacobian(q).T @ f, atol=1e-12)


def test_contact_profile_is_piecewise_constant_per_sample():
    env = ContactEnvironment(SinusoidProfile(Ce_rate=0.3), T, (0.0, 0.3), (0.2, 0.2))
    context = env.CreateDefaultContext()
    for t, k in ((0.0, 0), (0.0149, 1), (0.02, 2), (0.0299999, 2)):
        context.SetTime(t)
        Ce = 0.11 + 0.1 * math.sin(0.3 * k)
        np.testing.assert_allclose(env.GetOutputPort("parameters").Eval(context), [Ce, Ce, 0.4, 0.4])


@pytest.mark.parametrize("override, field", [({"exploration_f_max_hz": 60.0}, "contact.exploration_f_max_hz"),
                                             ({"alpha": 1.5}, "contact.alpha"),
                                             ({"max_step_m": 0.0}, "contact.max_step_m"),
                                             ({"initial_gain": (1.2, 0.0)}, "contact.initial_gain"),
                                             ({"force_model": "psychic"}, "contact.force_model")])
def test_contact_config_errors_name_the_field(override, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        ContactConfig(**override).check_sample_period(T)

"""Environment block: eq. (1) with the paper's Ae(k), Be(k) of eq. (69), profiles, bad input."""
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, Sine

from systems.environment import ConstantProfile, Environment, SinusoidProfile, StepProfile, CallableProfile
from systems.exosystem import ExosystemConfig, ReferenceExosystem

T = 0.01


def paper_matrices(k: int) -> tuple[float, float]:
    """Eq. (69) exactly as printed."""
    denominator = 0.1 * (math.sin(5e-4 * k) + 1.1)
    return 1.0 - 0.004 / denominator, -0.01 / denominator


def run_environment(profile, steps: int, amplitudes=(0.3, 0.2)):
    builder = DiagramBuilder()
    env = builder.AddSystem(Environment(profile, T, x0=(0.01, -0.02)))
    force = builder.AddSystem(Sine(np.array(amplitudes), np.array([3.0, 7.0]), np.array([0.2, 1.0])))
    builder.Connect(force.get_output_port(0), env.GetInputPort("interaction_force"))
    x_log = LogVectorOutput(env.GetOutputPort("position"), builder, T)
    f_log = LogVectorOutput(force.get_output_port(0), builder, T)
    next_log = LogVectorOutput(env.GetOutputPort("next_position"), builder, T)
    oracle_log = LogVectorOutput(env.GetOutputPort("oracle"), builder, T)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(steps * T)
    context = simulator.get_context()
    return [log.FindLog(context).data().T for log in (x_log, f_log, next_log, oracle_log)] + \
        [x_log.FindLog(context).sample_times()]


def test_discrete_update_equals_eq1_with_paper_matrices():
    steps = 3000
    x, fe, x_next, oracle, t = run_environment(SinusoidProfile(), steps)
    assert len(t) == steps + 1 and np.allclose(t, np.arange(steps + 1) * T)
    # independent recursion of eq. (1) with eq. (69), using the logged force samples fe(k) = force(kT)
    k = np.arange(steps + 1)
    expected_fe = np.array([0.3, 0.2]) * np.sin(np.outer(k * T, [3.0, 7.0]) + np.array([0.2, 1.0]))
    np.testing.assert_allclose(fe, expected_fe, atol=1e-12)
    xr = np.array([0.01, -0.02])
    for step in range(steps):
        Ae, Be = paper_matrices(step)
        np.testing.assert_allclose(x[step], xr, atol=1e-13, rtol=1e-11)
        np.testing.assert_allclose(oracle[step], [Ae, Ae, Be, Be], atol=1e-14)
        xr = Ae * xr + Be * expected_fe[step]
        np.testing.assert_allclose(x_next[step], xr, atol=1e-13, rtol=1e-11)
    np.testing.assert_allclose(x[steps], xr, atol=1e-13, rtol=1e-11)


def test_paper_profile_ranges():
    """docs/theory.md §2: Ce runs 0.01 .. 0.21, Ae 0.6 .. 0.981, Be -1 .. -0.048, period 12566 samples."""
    env = Environment(SinusoidProfile(), T, (0.0, 0.0))
    ks = np.arange(0, 12566)
    Ae = np.array([env.matrices(int(k))[0][0] for k in ks])
    Be = np.array([env.matrices(int(k))[1][0] for k in ks])
    assert Ae.min() == pytest.approx(0.6, abs=1e-3) and Ae.max() == pytest.approx(0.981, abs=1e-3)
    assert Be.min() == pytest.approx(-1.0, abs=1e-3) and Be.max() == pytest.approx(-0.0476, abs=1e-3)
    assert 2 * math.pi / 5e-4 == pytest.approx(12566.4, abs=0.1)


def test_step_and_callable_profiles():
    step = StepProfile(step_k=10, Ce_before=0.1, Ke_before=0.4, Ce_after=0.2, Ke_after=1.0)
    assert step(9, 2) == ((0.1, 0.1), (0.4, 0.4))
    assert step(10, 2) == ((0.2, 0.2), (1.0, 1.0))
    custom = CallableProfile(lambda k: (0.05 + 0.001 * k, (0.4, 0.8)))
    Ce, Ke = custom(3, 2)
    assert Ce == pytest.approx((0.053, 0.053), abs=1e-15) and Ke == (0.4, 0.8)
    x, fe, _, _, _ = run_environment(ConstantProfile(0.11, 0.4), 50)
    Ae, Be = 1 - T * 0.4 / 0.11, -T / 0.11
    np.testing.assert_allclose(x[1], Ae * np.array([0.01, -0.02]) + Be * fe[0], atol=1e-14)


@pytest.mark.parametrize("make, match", [
    (lambda: SinusoidProfile(Ce_offset=0.05, Ce_amplitude=0.1), "Ce_offset"),
    (lambda: SinusoidProfile(Ke=-1.0), "Ke"),
    (lambda: SinusoidProfile(Ce_rate=float("nan")), "Ce_rate"),
    (lambda: ConstantProfile(Ce=0.0), "Ce"),
    (lambda: Environment(SinusoidProfile(), T=0.0), "T"),
    (lambda: Environment(SinusoidProfile(), x0=(0.0, float("inf"))), "x0"),
    (lambda: CallableProfile(lambda k: (-1.0, 0.4))(0, 2), "Ce"),
])
def test_bad_input_names_parameter(make, match):
    with pytest.raises((ValueError, TypeError), match=match):
        make()


def test_exosystem_rotation_gives_sine():
    config = ExosystemConfig.sine(amplitude=0.02, frequency_hz=0.5, T=T)
    builder = DiagramBuilder()
    exo = builder.AddSystem(ReferenceExosystem(config, T))
    log = LogVectorOutput(exo.GetOutputPort("desired_position"), builder, T)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(2.0)
    data = log.FindLog(simulator.get_context()).data().T
    k = np.arange(len(data))
    expected = 0.02 * np.sin(2 * math.pi * 0.5 * k * T)
    np.testing.assert_allclose(data[:, 0], expected, atol=1e-12)
    np.testing.assert_allclose(data[:, 1], expected, atol=1e-12)


@pytest.mark.parametrize("kwargs, match", [
    (dict(sigma0=((0.05,), (0.0,))), "sigma0"),
    (dict(Wd=((1.0, 0.0),)), "Wd"),
    (dict(Ud=((1.0, 2.0),)), "Ud"),
    (dict(Wd=((1.5,),)), "Wd"),
])
def test_exosystem_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ExosystemConfig(**kwargs)

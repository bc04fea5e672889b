"""Drake randomness of the seeded blocks (systems/sensors.py through systems.sampling.ContextSeed):
``SetRandomContext`` with a RandomGenerator picks the noise / dropout sequence of the context, the
same generator seed the same sequence, ``SetDefaultContext`` the constructor's seed again.

The default sequence is checked against the documented formula, regenerated here with numpy
(``default_rng([seed, 0xF0CE, chunk])``: N(0, 1) noise per axis, then the dropout uniforms)."""
import numpy as np
import pytest
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import MonteCarloSimulation, RandomSimulationResult, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from systems.sensors import AveragingForceSensor, ForceSensor

T = 0.01
STEPS = 40
SEED = 5
FORCE = np.array([0.5, -0.2])


def documented_draws(seed: int, count: int) -> tuple[np.ndarray, np.ndarray]:
    """(noise (count, 2), dropout uniforms (count,)) of the first chunk of 4096 samples."""
    rng = np.random.default_rng([seed, 0xF0CE, 0])
    noise, uniform = rng.standard_normal((4096, 2)), rng.uniform(size=4096)
    return noise[:count], uniform[:count]


def sensor_diagram(sensor):
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantVectorSource(FORCE))
    block = builder.AddNamedSystem("sensor", sensor)
    builder.Connect(source.get_output_port(), block.GetInputPort("force"))
    logger = LogVectorOutput(block.GetOutputPort("measured_force"), builder, T)
    return builder.Build(), logger


def measured(diagram, logger, setup) -> np.ndarray:
    """The logged measurement after ``setup(diagram, context)``, STEPS samples."""
    simulator = Simulator(diagram)
    setup(diagram, simulator.get_mutable_context())
    simulator.AdvanceTo(STEPS * T)
    return logger.FindLog(simulator.get_context()).data().T.copy()


def default(diagram, context):
    diagram.SetDefaultContext(context)


def random(seed):
    return lambda diagram, context: diagram.SetRandomContext(context, RandomGenerator(seed))


@pytest.mark.parametrize("make_sensor", [
    lambda: ForceSensor(2, T, noise_std=0.1, dropout_probability=0.3, seed=SEED),
    lambda: AveragingForceSensor(2, T, noise_std=0.1, bias=0.0, dropout_probability=0.3, seed=SEED),
], ids=["ForceSensor", "AveragingForceSensor"])
def test_random_context_picks_the_sensor_sequence(make_sensor):
    diagram, logger = sensor_diagram(make_sensor())
    base = measured(diagram, logger, default)
    first, again, second = (measured(diagram, logger, random(s)) for s in (11, 11, 12))
    # the same generator seed: the same sequence (bit for bit: the same draws, the same simulation)
    np.testing.assert_array_equal(first, again)
    # other seeds: other sequences (noise 0.1 N: differences of order 0.1 on most samples)
    for a, b in ((first, second), (first, base), (second, base)):
        assert np.mean(np.abs(a - b) > 1e-3) > 0.5
    # SetDefaultContext after a random one: the constructor's seed again
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(11))
    diagram.SetDefaultContext(context)
    simulator.AdvanceTo(STEPS * T)
    np.testing.assert_array_equal(logger.FindLog(context).data().T, base)


def test_default_sequence_is_the_constructor_seed():
    """ForceSensor in a default context: measured(k) = fe + 0.1 n(k), or measured(k-1) when the
    dropout uniform u(k) < 0.3 (k > 0), with the draws of the constructor's seed (1e-12: round-off
    of fe + 0.1 n). Logged at kT before the update, so row k is sample k."""
    diagram, logger = sensor_diagram(ForceSensor(2, T, noise_std=0.1, dropout_probability=0.3, seed=SEED))
    log = measured(diagram, logger, default)
    noise, uniform = documented_draws(SEED, STEPS + 1)
    expected, previous = [], None
    for k in range(STEPS + 1):
        value = previous if k > 0 and uniform[k] < 0.3 else FORCE + 0.1 * noise[k]
        expected.append(value)
        previous = value
    assert np.any(uniform[1:STEPS + 1] < 0.3)            # the window holds dropouts
    np.testing.assert_allclose(log, np.array(expected), atol=1e-12)


def test_monte_carlo_simulation_varies_the_noise():
    """Drake's MonteCarloSimulation (SetRandomContext per run) gives different measurements per run."""
    diagram, logger = sensor_diagram(ForceSensor(2, T, noise_std=0.1, seed=SEED))

    def make_simulator(generator):
        return Simulator(diagram)

    sensor = diagram.GetSubsystemByName("sensor")

    def output(system, context):
        return float(sensor.GetOutputPort("measured_force").Eval(sensor.GetMyContextFromRoot(context))[0])

    results = MonteCarloSimulation(make_simulator=make_simulator, output=output, final_time=0.1, num_samples=4,
                                   generator=RandomGenerator(0))
    values = [float(result.output) for result in results]
    assert all(isinstance(result, RandomSimulationResult) for result in results)
    assert len(set(values)) == 4

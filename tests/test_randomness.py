"""Drake randomness of every noisy block (systems.sampling.ContextSeed): the force sensors of
systems/sensors.py and the joint-torque force estimate of systems/force_estimate.py.
``SetRandomContext`` with a RandomGenerator picks the noise / dropout sequence of the context, the
same generator seed the same sequence, ``SetDefaultContext`` the constructor's seed again.

The default sequence is checked against the documented formula, regenerated here with numpy
(``default_rng([seed, 0xF0CE, chunk])``: N(0, 1) noise per axis, then the dropout uniforms).
``test_every_noisy_block_is_covered`` finds the noisy blocks of systems/ by their seed argument."""
import numpy as np
import pytest
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import MonteCarloSimulation, RandomSimulationResult, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from systems.arm import ArmParameters, build_arm_plant
from systems.force_estimate import JointTorqueForceEstimate
from systems.sensors import AveragingForceSensor, ForceSensor
from tests.reference_dynamics import gravity_vector_2link

T = 0.01
STEPS = 40
SEED = 5
FORCE = np.array([0.5, -0.2])


def documented_draws(seed: int, count: int) -> tuple[np.ndarray, np.ndarray]:
    """(noise (count, 2), dropout uniforms (count,)) of the first chunk of 4096 samples."""
    rng = np.random.default_rng([seed, 0xF0CE, 0])
    noise, uniform = rng.standard_normal((4096, 2)), rng.uniform(size=4096)
    return noise[:count], uniform[:count]


# the joint-torque estimate on the two-link arm at rest at STATE [q; v], joint torque TORQUE: a constant f_hat
STATE = np.array([0.4, 1.1, 0.0, 0.0])
TORQUE = np.array([0.3, -0.2])
INPUTS = {"force": FORCE, "state": STATE, "acceleration": np.zeros(2), "joint_torque": TORQUE}


def joint_torque_estimate(seed: int = SEED, noise_std: float = 0.5):
    return JointTorqueForceEstimate(build_arm_plant(ArmParameters()), "tip", T, noise_std, seed, axes=("x", "y"))


#: every noisy block of systems/ (the test below checks that none is missing)
NOISY_BLOCKS = {
    "ForceSensor": lambda: ForceSensor(2, T, noise_std=0.1, dropout_probability=0.3, seed=SEED),
    "AveragingForceSensor": lambda: AveragingForceSensor(2, T, noise_std=0.1, bias=0.0, dropout_probability=0.3,
                                                         seed=SEED),
    "JointTorqueForceEstimate": joint_torque_estimate,
}


def sensor_diagram(sensor):
    """``sensor`` with a constant source on each of its inputs (INPUTS) and a logger on ``measured_force``."""
    builder = DiagramBuilder()
    block = builder.AddNamedSystem("sensor", sensor)
    for index in range(block.num_input_ports()):
        port = block.get_input_port(index)
        source = builder.AddSystem(ConstantVectorSource(INPUTS[port.get_name()]))
        builder.Connect(source.get_output_port(), port)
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


@pytest.mark.parametrize("name", sorted(NOISY_BLOCKS))
def test_random_context_picks_the_sensor_sequence(name):
    """Mutation check: the former JointTorqueForceEstimate (noise from ``SensorSequence(seed)``, a
    fixed key, removed) gave the same log under every generator and failed the second assertion."""
    diagram, logger = sensor_diagram(NOISY_BLOCKS[name]())
    base = measured(diagram, logger, default)
    first, again, second = (measured(diagram, logger, random(s)) for s in (11, 11, 12))
    # the same generator seed: the same sequence (bit for bit: the same draws, the same simulation)
    np.testing.assert_array_equal(first, again)
    # other seeds: other sequences (noise 0.1 N, 0.5 N m: differences of order 0.1 N on most samples)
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


def test_default_joint_torque_estimate_sequence_is_the_constructor_seed():
    """JointTorqueForceEstimate in a default context, the arm at rest at q: f0 = pinv(J^T)(G(q) - tau_J)
    (tau_model at v = vdot = 0 is the gravity torque G; Spong's G and the closed-form tip Jacobian,
    tests/reference_dynamics.py), and with a = 1 - exp(-2 pi 100 T)::

        y(0) = 0,   y(k) = y(k-1) + a (f0 + pinv(J^T) 0.5 n(k-1) - y(k-1))

    with n the documented draws of the constructor's seed (its sequence before ContextSeed, so default
    runs are unchanged). Tolerance 1e-9 N: round-off of the integrated average over 40 samples."""
    params = ArmParameters()
    diagram, logger = sensor_diagram(joint_torque_estimate())
    log = measured(diagram, logger, default)
    q, (l1, l2) = STATE[:2], params.lengths
    s1, c1, s12, c12 = np.sin(q[0]), np.cos(q[0]), np.sin(q[0] + q[1]), np.cos(q[0] + q[1])
    J = np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12], [0.0, 0.0]])
    to_force = np.linalg.pinv(J.T)
    f0 = to_force @ (gravity_vector_2link(q, params) - TORQUE)
    noise, _ = documented_draws(SEED, STEPS + 1)
    a = 1.0 - np.exp(-2.0 * np.pi * 100.0 * T)
    expected = [np.zeros(3)]
    for k in range(1, STEPS + 1):
        expected.append(expected[-1] + a * (f0 + to_force @ (0.5 * noise[k - 1]) - expected[-1]))
    assert np.std(log[1:, 0] - f0[0]) > 0.5                  # the noise is there (pinv(J^T) 0.5 N m: ~1 N)
    np.testing.assert_allclose(log, np.array(expected), rtol=0, atol=1e-9)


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


def test_every_noisy_block_is_covered():
    """Every class of systems/ whose constructor takes a ``seed`` (or that draws from numpy's
    generators) is one of NOISY_BLOCKS, or a design input that is not noise: the exploration signal
    (docs/decisions.md 54: the learner and its LQR twin must see the same sequence, a numpy function
    of (seed, k), systems/qlearning.py), or the sequences and the seed latch the blocks use."""
    import ast
    from pathlib import Path

    design_inputs = {"ExplorationSequence", "ExplorationSignal", "ContextSeed"}
    seeded = set()
    for path in sorted((Path(__file__).resolve().parents[1] / "systems").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.ClassDef) or node.name.startswith("_"):
                continue
            source = ast.unparse(node)
            init = [item for item in node.body if isinstance(item, ast.FunctionDef) and item.name == "__init__"]
            takes_seed = any(arg.arg == "seed" for item in init for arg in item.args.args + item.args.kwonlyargs)
            if takes_seed or "default_rng" in source or "np.random" in source:
                seeded.add(node.name)
    assert seeded - design_inputs == set(NOISY_BLOCKS), seeded - design_inputs

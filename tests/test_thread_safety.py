"""One diagram, several contexts: the blocks of systems/ keep nothing of a context on ``self``
(Drake cache entries per context, or bounded memos of pure functions), so two contexts advanced
alternately, or in two threads, give exactly the logs of each advanced alone.

Exact equality is expected: the same floating-point operations in the same order in each context
(every AdvanceTo ends at a sample instant n T, where the integrator stops anyway, so chunking
does not change its steps); state leaking between contexts would show as differences of the order
of the signals (the two contexts start from different states and different times, so different
samples k, or the same instants with other states)."""
import sys
import threading
from dataclasses import dataclass
from typing import Callable

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from systems.arm import ArmParameters, build_arm_plant, forward_kinematics
from systems.contact_environment import ContactEnvironment
from systems.environment import Environment, SinusoidProfile
from systems.exosystem import ExosystemConfig, ReferenceExosystem
from systems.impedance import LqrImpedance, QLearningImpedance
from systems.sensors import AveragingForceSensor, ForceSensor

T = 0.01


def race(work, arguments) -> None:
    """Run ``work(a)`` for each of ``arguments`` in its own thread at once, with the interpreter's
    switch interval at 1 us so the threads' callbacks interleave inside the blocks' methods."""
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        threads = [threading.Thread(target=work, args=(argument,)) for argument in arguments]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    finally:
        sys.setswitchinterval(interval)


def cartesian_diagram():
    """Exosystem -> (Environment <-> QLearningImpedance) and (Environment <-> LqrImpedance), a seeded
    ForceSensor on the learned force; loggers on every output the memos fed."""
    builder = DiagramBuilder()
    exosystem = builder.AddSystem(ReferenceExosystem(ExosystemConfig(), T))
    logs = {}
    for kind, block_type in (("learned", QLearningImpedance), ("lqr", LqrImpedance)):
        environment = builder.AddNamedSystem(f"environment_{kind}", Environment(SinusoidProfile(), T, (0.0, 0.0)))
        impedance = builder.AddNamedSystem(f"impedance_{kind}", block_type(T=T))
        builder.Connect(environment.GetOutputPort("position"), impedance.GetInputPort("position"))
        builder.Connect(exosystem.GetOutputPort("sigma"), impedance.GetInputPort("sigma"))
        builder.Connect(impedance.GetOutputPort("interaction_force"), environment.GetInputPort("interaction_force"))
        if kind == "lqr":
            builder.Connect(environment.GetOutputPort("oracle"), impedance.GetInputPort("oracle"))
        for name in ("parameters", "oracle", "next_position"):
            logs[f"{kind}.{name}"] = LogVectorOutput(environment.GetOutputPort(name), builder, T)
        for name in ("interaction_force", "gain", "cost_to_go"):
            logs[f"{kind}.{name}"] = LogVectorOutput(impedance.GetOutputPort(name), builder, T)
        if kind == "learned":
            sensor = builder.AddSystem(ForceSensor(2, T, noise_std=0.05, dropout_probability=0.2, seed=4))
            builder.Connect(impedance.GetOutputPort("interaction_force"), sensor.GetInputPort("force"))
            logs["sensor"] = LogVectorOutput(sensor.GetOutputPort("measured_force"), builder, T)
    return builder.Build(), logs


def cartesian_setup(diagram, context, variant: int) -> None:
    """Variant 1: start at another time (other samples k) and from another environment position."""
    if variant:
        context.SetTime(START_SAMPLE["cartesian"] * T)
        for kind in ("learned", "lqr"):
            environment = diagram.GetSubsystemByName(f"environment_{kind}")
            environment.GetMyMutableContextFromRoot(context).SetDiscreteState(0, [0.01, -0.02])


def contact_diagram():
    """A continuous two-link arm (no actuation) held by a Kelvin-Voigt contact at a point near its
    tip, an averaging force sensor with noise and dropouts; loggers on the contact's outputs."""
    params = ArmParameters()
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", build_arm_plant(params, 0.0))
    plant.SetDefaultPositions(np.asarray(params.q0, dtype=float))
    p_rest = forward_kinematics(params.q0, params.lengths) + np.array([0.01, -0.005])
    contact = builder.AddNamedSystem("contact", ContactEnvironment(SinusoidProfile(), T, p_rest, params.lengths))
    sensor = builder.AddSystem(AveragingForceSensor(2, T, noise_std=0.05, dropout_probability=0.2, seed=2))
    zero = builder.AddSystem(ConstantVectorSource(np.zeros(plant.num_actuators())))
    builder.Connect(zero.get_output_port(), plant.get_actuation_input_port())
    builder.Connect(plant.get_state_output_port(), contact.GetInputPort("state"))
    builder.Connect(contact.GetOutputPort("generalized_force"), plant.get_applied_generalized_force_input_port())
    builder.Connect(contact.GetOutputPort("force"), sensor.GetInputPort("force"))
    logs = {name: LogVectorOutput(contact.GetOutputPort(name), builder, T)
            for name in ("force", "generalized_force", "parameters", "penetration")}
    logs["measured"] = LogVectorOutput(sensor.GetOutputPort("measured_force"), builder, T)
    return builder.Build(), logs


def contact_setup(diagram, context, variant: int) -> None:
    if variant:
        context.SetTime(START_SAMPLE["contact"] * T)
        plant = diagram.GetSubsystemByName("plant")
        plant.SetVelocities(plant.GetMyMutableContextFromRoot(context), [0.3, -0.4])


# the second context's first sample: the Cartesian one at other samples k (other profile values),
# the contact one at the same instants with another arm state (a memo keyed on time alone would mix them)
START_SAMPLE = {"cartesian": 730, "contact": 0}
# (diagram, setup, samples to simulate: a multiple of CHUNKS)
CASES = {"cartesian": (cartesian_diagram, cartesian_setup, 150), "contact": (contact_diagram, contact_setup, 30)}
CHUNKS = 10


def end_time(start_sample: int, samples: int) -> float:
    """t = n T [s] of sample n = start_sample + samples (the periodic events' own instants)."""
    return (start_sample + samples) * T


def simulators(build, setup, count: int = 2):
    diagram, logs = build()
    sims = []
    for variant in range(count):
        simulator = Simulator(diagram)
        setup(diagram, simulator.get_mutable_context(), variant)
        simulator.Initialize()
        sims.append(simulator)
    return diagram, logs, sims


def read(logs, simulator) -> dict:
    return {name: logger.FindLog(simulator.get_context()).data().copy() for name, logger in logs.items()}


def alone(case: str) -> list[dict]:
    build, setup, samples = CASES[case]
    results = []
    for variant in range(2):
        _, logs, sims = simulators(build, setup, 1 + variant)
        simulator = sims[variant]
        simulator.AdvanceTo(end_time(START_SAMPLE[case] * variant, samples))
        results.append(read(logs, simulator))
    return results


def assert_same(expected: list[dict], got: list[dict]) -> None:
    for one, other in zip(expected, got):
        assert one.keys() == other.keys()
        for name in one:
            assert one[name].shape == other[name].shape, name
            np.testing.assert_array_equal(one[name], other[name], err_msg=name)


@pytest.mark.parametrize("case", sorted(CASES))
def test_two_contexts_advanced_alternately_equal_each_alone(case):
    build, setup, samples = CASES[case]
    expected = alone(case)
    _, logs, sims = simulators(build, setup)
    for i in range(1, CHUNKS + 1):
        for variant, sim in enumerate(sims):          # interleaved, a few samples at a time
            sim.AdvanceTo(end_time(START_SAMPLE[case] * variant, samples * i // CHUNKS))
    assert_same(expected, [read(logs, sim) for sim in sims])


@pytest.mark.parametrize("case", sorted(CASES))
def test_two_contexts_in_two_threads_equal_each_alone(case):
    """The same in two Python threads (switch interval 1 us: the threads' callbacks interleave
    inside the blocks' methods)."""
    build, setup, samples = CASES[case]
    expected = alone(case)
    _, logs, sims = simulators(build, setup)
    errors = []

    def advance(variant):
        try:
            sims[variant].AdvanceTo(end_time(START_SAMPLE[case] * variant, samples))
        except BaseException as error:   # noqa: BLE001 - reported below
            errors.append(error)

    race(advance, range(2))
    assert not errors, errors
    assert_same(expected, [read(logs, sim) for sim in sims])


def test_environment_parameters_in_two_threads():
    """Two threads evaluate one Environment's ``parameters`` output, each in its own context at other
    samples k, 20000 times each: every value is eq. (69) of its own k (exact: the same profile
    call). Mutation check: the former ``self._memo`` (written by one context, read back by another
    between ``matrices(k)`` and ``self._memo[3]``) failed this within the first ~50 evaluations in
    3 of 3 runs."""
    environment = Environment(SinusoidProfile(), T, (0.0, 0.0))
    profile = SinusoidProfile()
    wrong = []

    def work(offset: int) -> None:
        context = environment.CreateDefaultContext()
        environment.GetInputPort("interaction_force").FixValue(context, [0.0, 0.0])
        port = environment.GetOutputPort("parameters")
        for i in range(20000):
            k = offset + i % 50
            context.SetTime(k * T)
            Ce, Ke = profile(k, 2)
            if not np.array_equal(port.Eval(context), list(Ce) + list(Ke)):
                wrong.append(k)
                return

    race(work, (0, 5000))
    assert wrong == []


def test_plant_gravity_of_the_dob_in_two_threads():
    """The DOB block's G_hat(q) from ``ArmParameters`` sets q in a scratch plant context and reads the
    gravity back; two threads at two configurations, 5000 updates each (switch interval 1 us), give
    exactly the torques computed alone. Mutation check: one scratch context shared by the threads
    (the former ``context_float`` of the closure) mixes the two configurations."""
    from systems.dob import DobControllerT

    n = 2
    Phi, Gamma = np.eye(2 * n), np.vstack([np.zeros((n, n)), 0.01 * np.eye(n)])
    zeros = np.zeros((n, 2 * n))
    controller = DobControllerT(Phi, Gamma, zeros, zeros, np.zeros((n, 2 * n)), np.eye(n), Gamma, 1e3,
                                ArmParameters(), T)
    configurations = ([0.3, 0.9, 0.0, 0.0], [-1.2, 2.0, 0.0, 0.0])

    def make_context(q_bar):
        context = controller.CreateDefaultContext()
        for name, size in (("state", 2 * n), ("reference", 2 * n), ("next_reference", 2 * n),
                           ("interaction_torque", n)):
            controller.GetInputPort(name).FixValue(context, q_bar if name == "state" else np.zeros(size))
        return context

    def torque(context, i):
        context.SetTime(i * 1e-9)                       # invalidates the cached update
        return controller.EvalUniquePeriodicDiscreteUpdate(context).get_vector(0).CopyToVector()

    expected = [torque(make_context(np.array(q)), 0) for q in configurations]
    assert not np.allclose(expected[0], expected[1])
    wrong = []

    def work(index: int) -> None:
        context = make_context(np.array(configurations[index]))
        for i in range(5000):
            if not np.array_equal(torque(context, i), expected[index]):
                wrong.append((index, i))
                return

    race(work, range(2))
    assert wrong == []


def test_differential_ik_in_two_threads():
    """DifferentialIkReference's Gauss-Newton sets q in a scratch plant context and reads the tip
    pose and Jacobian back; two threads solving two targets 300 times each (switch interval 1 us)
    get exactly the solutions computed alone. Mutation check: one scratch context shared by the
    threads (the former ``_EndEffector.context``) mixes the two iterations."""
    from systems.task_space import DifferentialIkReference

    params = ArmParameters()
    plant = build_arm_plant(params)
    q0 = np.asarray(params.q0, dtype=float)
    p_rest = np.concatenate([forward_kinematics(q0, params.lengths), [0.0]])
    block = DifferentialIkReference(plant, "tip", q0, p_rest, T, posture_gain=0.0)
    targets = (np.array([0.02, -0.01, 0.0]), np.array([-0.03, 0.015, 0.0]))
    expected = [block.solve(x, q0) for x in targets]
    assert not np.allclose(expected[0], expected[1])
    wrong = []

    def work(index: int) -> None:
        for i in range(300):
            if not np.array_equal(block.solve(targets[index], q0), expected[index]):
                wrong.append((index, i))
                return

    race(work, range(2))
    assert wrong == []



# --------------------------------------------------------------------------------------------------
# The blocks that evaluate a plant at a state: one block, two threads, each its own inputs
# --------------------------------------------------------------------------------------------------
STATES = (np.array([0.3, 0.9, 0.5, -0.7]), np.array([-1.2, 2.0, -0.4, 1.1]))   # [q; v] of the two-link arm
ACCELERATIONS = (np.array([0.2, -0.1]), np.array([-1.5, 0.8]))
TORQUES = (np.array([0.4, -0.3]), np.array([-2.0, 1.5]))


@dataclass
class ScratchCase:
    """``work(i, j)``: the block's result for thread i's inputs (j in {0, 1}: the call's variant, for the
    blocks whose calls alternate inputs so that every Drake evaluation recomputes); ``owner``: the object
    whose attributes must not change."""

    owner: object
    work: Callable


def _arm_plant():
    return build_arm_plant(ArmParameters())


def _frame_kinematics():
    from systems.contact_medium import FrameKinematics

    kinematics = FrameKinematics(_arm_plant(), "tip")
    return ScratchCase(kinematics, lambda i, j: np.concatenate([part.ravel() for part in
                                                               kinematics.evaluate(STATES[i] * (1 + 0.1 * j))]))


def _nominal_inverse_dynamics():
    from systems.force_estimate import NominalInverseDynamics

    model = NominalInverseDynamics(_arm_plant())
    return ScratchCase(model, lambda i, j: model(STATES[i][:2], STATES[i][2:] * (1 + j), ACCELERATIONS[i]))


def _port_evaluation(block, port: str, inputs) -> ScratchCase:
    """``port`` evaluated in a context of the calling thread (one per j) with the inputs ``inputs(i, j)``
    (a new value at every call: the port's cache recomputes)."""
    local = threading.local()

    def work(i, j):
        if not hasattr(local, "contexts"):
            local.contexts = [block.CreateDefaultContext(), block.CreateDefaultContext()]
        context = local.contexts[j]
        for name, value in inputs(i, j).items():
            if name == "time":
                context.SetTime(value)
            else:
                block.GetInputPort(name).FixValue(context, value)
        return np.array(block.GetOutputPort(port).Eval(context))

    return ScratchCase(block, work)


def _joint_torque_estimate():
    from systems.force_estimate import JointTorqueForceEstimate

    block = JointTorqueForceEstimate(_arm_plant(), "tip", T, axes=("x", "y"))
    local = threading.local()

    def work(i, j):                   # the block's time derivative: f_hat of eq. above, in a context per thread
        if not hasattr(local, "context"):
            local.context = block.CreateDefaultContext()
            local.derivatives = block.AllocateTimeDerivatives()
        for name, value in (("state", STATES[i]), ("acceleration", ACCELERATIONS[i]),
                            ("joint_torque", TORQUES[i] * (1 + j))):
            block.GetInputPort(name).FixValue(local.context, value)
        block.CalcTimeDerivatives(local.context, local.derivatives)
        return local.derivatives.CopyToVector()

    return ScratchCase(block, work)


def _contact_medium():
    from systems.contact_medium import ContactMedium

    q0 = np.asarray(ArmParameters().q0, dtype=float)
    p_rest = np.concatenate([forward_kinematics(q0, ArmParameters().lengths), [0.0]]) + [0.01, -0.005, 0.0]
    medium = ContactMedium(_arm_plant(), "tip", p_rest, SinusoidProfile(), T, ("x", "y"))
    return _port_evaluation(medium, "generalized_force",
                            lambda i, j: {"state": STATES[i] * (1.0 + 0.1 * j), "time": (40 * i + 7 * j) * T})


def _external_torque_force():
    from systems.panda_lcm import ExternalTorqueForce

    block = ExternalTorqueForce(_arm_plant(), "tip", axes=("x", "y"))
    return _port_evaluation(block, "measured_force",
                            lambda i, j: {"state": STATES[i], "joint_torque_external": TORQUES[i] * (1.0 + j)})


def _robot_model():
    from systems.robot import RobotConfig, load_robot

    robot = load_robot(RobotConfig())

    def work(i, j):
        q = STATES[i][:2] * (1 + 0.1 * j)
        return np.concatenate([robot.gravity_torque(q), robot.mass_matrix(q).ravel(),
                               robot.mass_matrix(q, true_plant=True).ravel(), robot.end_effector_pose(q).translation()])

    return ScratchCase(robot, work)


def _plant_kinematics():
    from systems.arm import PlantKinematics

    kinematics = PlantKinematics(_arm_plant())
    return ScratchCase(kinematics, lambda i, j: np.concatenate([kinematics.position(STATES[i][:2] * (1 + 0.1 * j)),
                                                               kinematics.jacobian(STATES[i][:2]).ravel()]))


def _nominal_model_gravity():
    from systems.nominal_model import NominalModel

    model = NominalModel(np.eye(4), np.vstack([np.zeros((2, 2)), np.eye(2)]), T, (0.0, 0.0), params=ArmParameters())
    return ScratchCase(model, lambda i, j: model.gravity_torque(STATES[i][:2] * (1 + 0.1 * j)))


ETAS = (np.array([0.01, 0.02]), np.array([-0.03, 0.05]))        # [x; sigma] of the learners' transitions
GAINS = ((0.2, 0.1), (0.6, -0.3))                                # the learners' gains of each thread


def _axis_learner():
    """``AxisLearner.update`` (the numpy step of ``QLearningImpedance``'s update): one learner object
    serves every context of the block, its memory is the argument ``state``."""
    from systems.qlearning import AxisLearner, LearnerConfig

    learner = AxisLearner(LearnerConfig())
    # each thread's memory starts at its own gain (the policy map C(L) of each update differs)
    states = [AxisLearner(LearnerConfig(initial_gain=gain)).initial_state() for gain in GAINS]
    return ScratchCase(learner, lambda i, j: learner.update(states[i], ETAS[i] * (1 + 0.1 * j), 0.3 * (i - 0.5),
                                                            ETAS[i] * 0.9))


def _contact_axis_learner():
    """``ContactAxisLearner.update`` (``PositionLearner``'s step; its C(L) from the shared ``PolicyMap``),
    past the warm-up so the greedy gain is applied."""
    from systems.contact_learning import ContactAxisLearner, ContactConfig

    learner = ContactAxisLearner(ContactConfig(warmup_steps=1))
    states = [ContactAxisLearner(ContactConfig(warmup_steps=1, initial_gain=gain)).initial_state()
              for gain in GAINS]
    return ScratchCase(learner, lambda i, j: learner.update(states[i], ETAS[i] * 0.1, 0.002 * (1 + j) * (2 * i - 1),
                                                            0.4 * (i + 1), ETAS[i] * 0.09))


def _flattened_discrete_system():
    """The one-group adapter's discrete update (the wrapped diagram's, at the flat state of each
    thread's context): two coupled first-order systems, two groups."""
    from pydrake.systems.primitives import LinearSystem

    from diagrams.analysis.guarded_linearize import FlattenedDiscreteSystem

    builder = DiagramBuilder()
    first = builder.AddSystem(LinearSystem([[0.5]], [[1.0]], [[1.0]], [[0.0]], T))
    second = builder.AddSystem(LinearSystem([[0.2]], [[1.0]], [[1.0]], [[0.0]], T))
    builder.Connect(first.get_output_port(), second.get_input_port())
    builder.Connect(second.get_output_port(), first.get_input_port())
    flat = FlattenedDiscreteSystem(builder.Build())
    local = threading.local()

    def work(i, j):
        if not hasattr(local, "contexts"):
            local.contexts = [flat.CreateDefaultContext(), flat.CreateDefaultContext()]
        context = local.contexts[j]
        context.SetDiscreteState(0, STATES[i][:2] * (1 + 0.1 * j))     # a new state: the update recomputes
        return flat.EvalUniquePeriodicDiscreteUpdate(context).get_vector(0).CopyToVector()

    return ScratchCase(flat, work)


SCRATCH_BLOCKS = {"FrameKinematics": _frame_kinematics, "NominalInverseDynamics": _nominal_inverse_dynamics,
                  "JointTorqueForceEstimate": _joint_torque_estimate, "ContactMedium": _contact_medium,
                  "ExternalTorqueForce": _external_torque_force, "RobotModel": _robot_model,
                  "PlantKinematics": _plant_kinematics, "NominalModel.gravity_torque": _nominal_model_gravity,
                  "AxisLearner.update": _axis_learner, "ContactAxisLearner.update": _contact_axis_learner,
                  "FlattenedDiscreteSystem": _flattened_discrete_system}
SCRATCH_CALLS = 5000      # per thread (on the former code the first wrong result came within 1300 calls)
KEYS = [(i, j) for i in range(2) for j in range(2)]


@pytest.mark.parametrize("name", sorted(SCRATCH_BLOCKS))
def test_plant_evaluating_blocks_in_two_threads_equal_each_alone(name):
    """Each block (or the numpy function its calc runs) evaluated from two threads at once, each
    thread at its own states (and in its own contexts for a LeafSystem's ports), SCRATCH_CALLS times
    (switch interval 1 us): every result equals the one computed alone, exactly (the same
    operations on the same numbers). Mutation check: one scratch context of the plant shared by the
    threads (the former ``FrameKinematics.context``, ``NominalInverseDynamics.context``,
    ``RobotModel._contexts``, ``PlantKinematics._context``, the context of
    ``nominal_model._gravity_plant``, ``FlattenedDiscreteSystem._scratch``) mixes the two states and
    fails this."""
    case = SCRATCH_BLOCKS[name]()
    expected = {key: case.work(*key) for key in KEYS}
    assert not np.allclose(expected[(0, 0)], expected[(1, 0)])
    wrong = []

    def run(index: int) -> None:
        for call in range(SCRATCH_CALLS):
            key = (index, call % 2)
            if not np.array_equal(case.work(*key), expected[key]):
                wrong.append((key, call))
                return

    race(run, range(2))
    assert wrong == []


def attribute_snapshot(owner, depth: int = 2) -> dict:
    """The attributes of ``owner`` (and of the project's objects it holds, ``depth`` levels): each
    one's identity, and an array's bytes (a memo written on ``self``, or an array filled in place, shows)."""
    snapshot = {}
    for name, value in vars(owner).items():
        snapshot[name] = (id(value), value.tobytes() if isinstance(value, np.ndarray) else None)
        if depth and type(value).__module__.startswith("systems.") and hasattr(value, "__dict__"):
            snapshot.update({f"{name}.{key}": item for key, item in attribute_snapshot(value, depth - 1).items()})
    return snapshot


@pytest.mark.parametrize("name", sorted(SCRATCH_BLOCKS))
def test_evaluating_leaves_the_blocks_attributes_as_they_were(name):
    """A calc keeps nothing on ``self``: after evaluations at other states and samples every attribute
    of the block is the object it was (arrays with the same bytes). Mutation check: the former
    ``ContactMedium._memo`` / ``_stage`` (reassigned per sample / per stage; under the GIL of CPython
    3.11 their read-back was atomic, so the thread race above does not see them), the learners'
    buffers filled in place (``AxisLearner._z`` / ``_row``, ``PolicyMap.M``: the race above did not
    hit their few-bytecode window in 5000 calls)."""
    case = SCRATCH_BLOCKS[name]()
    case.work(0, 0)                       # first use: the calling thread's scratch is created
    before = attribute_snapshot(case.owner)
    for key in KEYS:
        case.work(*key)
    assert attribute_snapshot(case.owner) == before

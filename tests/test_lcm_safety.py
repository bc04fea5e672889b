"""The Panda boundary's safety rules and pacing, without a simulation (docs/hardware.md).

References are independent of the production code: hand-computed limits, Drake's inverse dynamics
for the gravity hold, the bytes of Drake's own ``PandaCommandSender``, a fake clock for pacing.
"""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from drake import lcmt_panda_command, lcmt_panda_status
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcm
from pydrake.manipulation import PandaCommandSender, PandaControlMode
from pydrake.multibody.tree import MultibodyForces
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import LcmPublisherSystem

from diagrams.run.realtime import pace, start_problem
from systems.panda_lcm import COMMAND_CHANNEL, TORQUE_MODE, PandaStatus, torque_command
from systems.panda_safety import CommandSafety, DriverCommandRule, HoldRule, command_problem, limit_command
from systems.robot import RobotConfig, load_robot
from tests.robots import needs_panda

N = 7
EFFORT = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])   # the Panda URDF's effort limits [N m]


def test_limit_command_rate_then_effort():
    previous = np.array([0.0, 0.0, 0.0, 80.0, 11.0, -5.0, 0.0])
    tau = np.array([20.0, -20.0, 3.0, 100.0, 30.0, -5.5, 0.0])
    # by hand: steps clipped to +-10 N m (1 N m per ms over 10 ms), then +-effort
    expected = np.array([10.0, -10.0, 3.0, 87.0, 12.0, -5.5, 0.0])
    np.testing.assert_allclose(limit_command(tau, previous, EFFORT, 10.0), expected, rtol=0, atol=1e-12)


def _status(q, utime=10_000, v=None) -> lcmt_panda_status:
    message = lcmt_panda_status()
    message.utime, message.num_joints = utime, N
    message.joint_position = list(q)
    message.joint_velocity = list(np.zeros(N) if v is None else v)
    for name in ("joint_position_desired", "joint_velocity_desired", "joint_acceleration_desired",
                 "joint_torque", "joint_torque_desired", "joint_torque_external"):
        setattr(message, name, [0.0] * N)
    return message


def test_driver_drops_what_the_driver_drops():
    ok = torque_command(np.ones(N), 1.0)
    assert ok.control_mode_expected == 4 and ok.num_joint_position == 0 and ok.num_joint_torque == N
    assert command_problem(ok, N, 1.0 + 0.049, 0.05) is None
    assert "expired" in command_problem(ok, N, 1.0 + 0.051, 0.05)
    assert "expired" in command_problem(ok, N, 1.0 - 0.051, 0.05)    # a stamp from the future too
    wrong_mode = torque_command(np.ones(N), 1.0)
    wrong_mode.control_mode_expected = int(PandaControlMode.kPosition)
    assert command_problem(wrong_mode, N, 1.0, 0.05) is not None
    short = torque_command(np.ones(N - 1), 1.0)
    assert command_problem(short, N, 1.0, 0.05) is not None


def test_command_encoder_bytes_equal_drakes_panda_command_sender():
    """Our wall-clock-stampable encoder writes what PandaCommandSender (torque mode) writes."""
    lcm = DrakeLcm("memq://")
    received = []
    lcm.Subscribe(COMMAND_CHANNEL, received.append)
    tau = np.array([0.5, -1.25, 3.0, 0.0, 1e-3, -2.0, 7.0])
    builder = DiagramBuilder()
    sender = builder.AddSystem(PandaCommandSender(N, PandaControlMode.kTorque))
    publisher = builder.AddSystem(LcmPublisherSystem.Make(COMMAND_CHANNEL, lcmt_panda_command, lcm, use_cpp_serializer=True))
    builder.Connect(sender.get_output_port(), publisher.get_input_port())
    builder.ExportInput(sender.get_input_port(), "torque")
    diagram = builder.Build()
    root = diagram.CreateDefaultContext()
    root.SetTime(1.25)
    diagram.get_input_port(0).FixValue(root, tau)
    publisher.ForcedPublish(publisher.GetMyContextFromRoot(root))
    lcm.HandleSubscriptions(0)
    assert len(received) == 1
    assert torque_command(tau, 1.25).encode() == received[0]
    assert lcmt_panda_command.decode(received[0]).control_mode_expected == TORQUE_MODE


@needs_panda
def test_driver_hold_is_the_robots_own_gravity_plus_the_drivers_damping():
    """A fresh command is applied as received; an expired one gives gravity(q, t) - kd v with the
    driver's kd (drake-franka-driver, SetGainsForJointStiffnessErrorToTorque: 37.5, 50, 37.5, 25, 5, 3.75,
    2.5 N m s/rad). Gravity here: the nominal model's, against Drake's inverse dynamics at rest."""
    robot = load_robot(RobotConfig(preset="panda"))
    rule = DriverCommandRule(N, lambda q, t: robot.gravity_torque(q), expire_s=0.05)
    context = rule.CreateDefaultContext()
    q, v = robot.q0 + 0.1, np.linspace(-0.3, 0.3, N)
    rule.GetInputPort("state").FixValue(context, np.concatenate([q, v]))
    rule.GetInputPort("torque_commanded").FixValue(context, np.full(N, 2.0))
    rule.GetInputPort("command").FixValue(context, AbstractValue.Make(torque_command(np.full(N, 2.0), 1.0)))
    context.SetTime(1.04)
    np.testing.assert_array_equal(rule.GetOutputPort("actuation").Eval(context), np.full(N, 2.0))
    context.SetTime(1.06)   # expired: the robot holds itself
    plant = robot.nominal_plant
    plant_context = plant.CreateDefaultContext()
    plant.SetPositions(plant_context, q)
    # gravity compensation by inverse dynamics at rest, the force elements (gravity) applied:
    # M 0 + C(q, 0) 0 - tau_g(q)
    forces = MultibodyForces(plant)
    plant.CalcForceElementsContribution(plant_context, forces)
    gravity = plant.CalcInverseDynamics(plant_context, np.zeros(N), forces)
    kd = np.array([37.5, 50.0, 37.5, 25.0, 5.0, 3.75, 2.5])
    np.testing.assert_allclose(rule.GetOutputPort("actuation").Eval(context), gravity - kd * v, rtol=0, atol=1e-9)
    log = rule.GetOutputPort("log").Eval(context)
    assert log[N] == pytest.approx(0.06, abs=1e-12) and log[N + 1] == 0.0
    rule.set_clock_offset(context, -0.02)   # the runner's wall clock 20 ms behind the context time: fresh again
    np.testing.assert_array_equal(rule.GetOutputPort("actuation").Eval(context), np.full(N, 2.0))


@needs_panda
def test_station_gravity_is_the_true_arm_with_its_payload():
    """The station's hold uses the simulated robot's own gravity: the true plant's (scaled links, welded
    0.5 kg), plus the faults' payload from its time on; reference: Drake's inverse dynamics at rest on a
    true-plant context whose end-effector body got the point mass (``systems.payload.add_point_mass``)."""
    from diagrams.wiring.station import StationGravity
    from systems.payload import add_point_mass

    robot = load_robot(RobotConfig(preset="panda"))
    gravity = StationGravity(robot, robot.end_effector_frame, payload_mass=0.7, payload_time=2.0)
    q = robot.q0 + np.array([0.1, -0.2, 0.05, 0.3, -0.1, 0.2, 0.4])

    def at_rest(plant, context):
        plant.SetPositions(context, q)
        forces = MultibodyForces(plant)
        plant.CalcForceElementsContribution(context, forces)
        return plant.CalcInverseDynamics(context, np.zeros(N), forces)

    plant = robot.true_plant
    context = plant.CreateDefaultContext()
    before = at_rest(plant, context)
    add_point_mass(plant, context, robot.end_effector_frame, 0.7)
    after = at_rest(plant, context)
    np.testing.assert_allclose(gravity(q, 1.99), before, rtol=0, atol=1e-9)
    np.testing.assert_allclose(gravity(q, 2.0), after, rtol=0, atol=1e-9)
    assert np.max(np.abs(after - before)) > 0.5 and np.max(np.abs(before - robot.gravity_torque(q))) > 1.0


def _update(system, context, t: float) -> None:
    context.SetTime(t)
    context.SetDiscreteState(system.EvalUniquePeriodicDiscreteUpdate(context).value())


def _safety(timeout: float = 0.05, limits=None):
    gravity = lambda q: 3.0 * np.asarray(q)   # noqa: E731 (a stand-in model: 3 N m per rad)
    hold = HoldRule(np.full(N, 2.0), hold_s=0.03)
    system = CommandSafety(N, 0.01, EFFORT, timeout, gravity, rate_limit_Nm_s=1000.0, hold=hold, limits=limits)
    context = system.CreateDefaultContext()
    system.GetInputPort("stop_request").FixValue(context, [0.0])
    return system, context


def _outputs(system, context):
    return (system.GetOutputPort("command").Eval(context).copy(), system.GetOutputPort("publish").Eval(context)[0],
            system.GetOutputPort("stop").Eval(context).copy())


def test_command_safety_starts_from_gravity_and_holds_on_a_stale_status():
    """First command: one rate step from G(q); no new status: a stop after the timeout, then the hold
    G(q_last) (no damping: v is not fresh) reached within the rate limit, published for stop_hold_s, then
    nothing; never a zero command."""
    system, context = _safety()
    q = np.full(N, 0.5)
    system.GetInputPort("status").FixValue(context, AbstractValue.Make(_status(q)))
    system.GetInputPort("torque").FixValue(context, np.zeros(N))
    assert np.all(np.isnan(_outputs(system, context)[0])) and _outputs(system, context)[1] == 0.0   # no status yet
    _update(system, context, 0.0)
    system.GetInputPort("torque").FixValue(context, np.full(N, 50.0))
    # previous = gravity(q) = 1.5 N m; one step of at most 10 N m
    np.testing.assert_allclose(system.GetOutputPort("command").Eval(context), np.full(N, 11.5), atol=1e-12)
    published, stop = [], None
    for k in range(1, 12):   # the status is never renewed
        _update(system, context, k * 0.01)
        command, publish, stop_now = _outputs(system, context)
        if stop_now[0] > 0.5:
            stop = stop if stop is not None else stop_now
            published.append((k, publish, command))
    # arrival 0 s: age 0.05 s at 0.05 (not older than the timeout), 0.06 s at 0.06
    assert stop[1] == pytest.approx(0.06, abs=1e-12) and stop[2] == 1
    holding = [c for _, p, c in published if p == 1.0]
    assert [k for k, p, _ in published if p == 1.0] == [6, 7, 8]   # 0.03 s of hold: 3 samples
    # by hand: the command had reached 50 N m (joints 1-4) and the effort limit 12 N m (joints 5-7); towards
    # the hold G(q) = 1.5 N m by at most 10 N m per sample
    expected = [[40.0] * 4 + [2.0] * 3, [30.0] * 4 + [1.5] * 3, [20.0] * 4 + [1.5] * 3]
    np.testing.assert_allclose(np.array(holding), np.array(expected), rtol=0, atol=1e-12)
    assert all(np.all(c != 0.0) for c in holding)
    assert published[-1][1] == 0.0


def test_command_safety_hold_damps_a_fresh_velocity_and_replaces_a_non_finite_torque():
    """A non-finite controller torque is replaced at once by the hold G(q) - D v (fresh status), and
    the stop (reason 3) latches at the next sample."""
    system, context = _safety()
    v = np.linspace(-1.0, 1.0, N)
    system.GetInputPort("status").FixValue(context, AbstractValue.Make(_status(np.zeros(N), utime=10_000, v=v)))
    system.GetInputPort("torque").FixValue(context, np.ones(N))
    _update(system, context, 0.0)
    bad = np.ones(N)
    bad[2] = math.nan
    system.GetInputPort("torque").FixValue(context, bad)
    np.testing.assert_allclose(system.GetOutputPort("command").Eval(context), -2.0 * v, atol=1e-12)
    system.GetInputPort("status").FixValue(context, AbstractValue.Make(_status(np.zeros(N), utime=20_000, v=v)))
    _update(system, context, 0.01)
    stop = system.GetOutputPort("stop").Eval(context)
    assert stop[0] == 1.0 and stop[2] == 3 and stop[1] == pytest.approx(0.01)


def test_command_safety_latches_a_requested_stop_and_a_joint_limit():
    from systems.panda_safety import JointLimits

    limits = JointLimits(np.full(N, -1.0), np.full(N, 1.0), np.full(N, 2.0), margin_rad=0.05, fraction=0.9)
    system, context = _safety(limits=limits)
    system.GetInputPort("torque").FixValue(context, np.ones(N))
    system.GetInputPort("status").FixValue(context, AbstractValue.Make(_status(np.zeros(N), utime=10_000)))
    _update(system, context, 0.0)
    system.GetInputPort("stop_request").FixValue(context, [2.0])
    _update(system, context, 0.01)
    assert list(system.GetOutputPort("stop").Eval(context)[:3]) == [1.0, 0.01, 2.0]
    # a joint limit: q3 at 0.96 rad is within 0.05 rad of its upper limit 1.0
    system, context = _safety(limits=limits)
    system.GetInputPort("torque").FixValue(context, np.ones(N))
    system.GetInputPort("status").FixValue(context, AbstractValue.Make(_status(np.zeros(N), utime=10_000)))
    _update(system, context, 0.0)
    q = np.zeros(N)
    q[2] = 0.96
    system.GetInputPort("status").FixValue(context, AbstractValue.Make(_status(q, utime=20_000)))
    _update(system, context, 0.01)
    stop = system.GetOutputPort("stop").Eval(context)
    assert stop[2] == 4 and stop[4] == 2 and stop[5] == pytest.approx(0.96)
    assert "joint 3 at q = 0.9600 rad" in system.limit_text(stop)
    # and a velocity: 1.81 rad/s > 0.9 x 2.0
    v = np.zeros(N)
    v[6] = -1.81
    assert limits.problem(np.zeros(N), v) == (N + 6, -1.81) and limits.problem(np.zeros(N), v * 0.99) is None
    assert limits.problem(np.full(N, 0.949), np.zeros(N)) is None


def test_start_checks_name_the_problem():
    q0 = np.zeros(N)
    assert start_problem(_status(q0 + 0.04), q0, 0.05) is None
    far = q0.copy()
    far[5] = 0.06
    assert "joint 6" in start_problem(_status(far), q0, 0.05)
    q = q0.copy()
    q[0] = math.nan
    assert "joint_position[0] is nan, expected a finite number" in start_problem(_status(q), q0, 0.05)


class FakeClock:
    """Time moves only when the code sleeps or a tick costs time."""

    def __init__(self):
        self.now = 100.0
        self.sleeps = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now += seconds


def test_pace_keeps_deadlines_and_does_not_drift_after_an_overrun():
    clock = FakeClock()
    starts = []

    def step(k: int, t: float) -> bool:
        starts.append(clock.now - 100.0)
        clock.now += 0.025 if k == 3 else 0.002   # tick 3 overruns by 15 ms
        return True

    log = pace(step, 0.01, 8, clock, clock.sleep)
    expected = [0.0, 0.01, 0.02, 0.03, 0.055, 0.057, 0.06, 0.07]   # late ticks run at once, then the grid again
    np.testing.assert_allclose(starts, expected, atol=1e-12)
    np.testing.assert_allclose(log.lateness_s, [s - 0.01 * k for k, s in enumerate(expected)], atol=1e-12)
    assert log.ticks == 8 and not log.stopped_early
    log = pace(lambda k, t: k < 2, 0.01, 8, clock, clock.sleep)
    assert log.ticks == 3 and log.stopped_early


def test_frozen_messages_share_on_copy_and_keep_the_wire_format():
    message = _status(np.arange(N, dtype=float), utime=123)
    data = message.encode()
    decoded = PandaStatus.decode(data)
    assert isinstance(decoded, lcmt_panda_status) and type(decoded) is PandaStatus
    assert copy.deepcopy(decoded) is decoded   # Drake's Value[object] copies share it
    assert decoded.encode() == data and list(decoded.joint_position) == list(range(N))
    plain = lcmt_panda_status.decode(data)
    assert copy.deepcopy(plain) is not plain   # the base class still copies


def test_pace_without_catch_up_moves_its_grid_after_a_stall():
    """A station's pacing: a tick 35 ms late (a stall) moves the grid by its lateness, so the ticks
    after it are not run back to back to make it up."""
    clock = FakeClock()
    starts = []

    def step(k: int, t: float) -> bool:
        starts.append(clock.now - 100.0)
        clock.now += 0.045 if k == 2 else 0.001   # tick 2 stalls: tick 3 starts 35 ms late
        return True

    log = pace(step, 0.01, 6, clock, clock.sleep, catch_up=False)
    # ticks 0-2 on the grid; tick 3 at 0.065 (35 ms late: the grid moves by 35 ms); then 0.075, 0.085
    np.testing.assert_allclose(starts, [0.0, 0.01, 0.02, 0.065, 0.075, 0.085], atol=1e-12)
    assert log.regrids == 1 and log.lateness_s[3] == pytest.approx(0.035)

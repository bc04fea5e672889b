"""The controller and the simulated Panda over one in-process ``memq://`` bus (docs/hardware.md).

References: the single robot diagram (``run_robot_once``: the same blocks with the true plant in
the loop, no messages) for the lock-step's physics; the station's own log for the stops and the
hold; a station whose driver hold uses the controller's nominal model (what the arm does without the
robot's own gravity compensation) to show the hold test can fail. Tests use ``memq://`` only.
"""
from __future__ import annotations

import csv
import json
import re

import numpy as np
import pytest
from drake import lcmt_panda_status
from pydrake.lcm import DrakeLcm

from diagrams.config import config_from_dict
from diagrams.run.lockstep import lcm_episode, run_lockstep, transport_metrics, write_lcm_stop
from diagrams.run.robot_run import robot_scenario, run_robot_once
from diagrams.run.status_gate import StatusFaults, StatusGate
from diagrams.wiring.lcm_controller import build_lcm_controller
from diagrams.wiring.station import build_station
from systems.panda_lcm import STATUS_CHANNEL
from systems.panda_stops import BadStatusError, StaleStatusError
from systems.robot import load_robot
from tests.robots import needs_panda

HOLD_BOUND_RAD = 0.05   # the bound on |q - q(stop)| after a stop, every joint


@pytest.fixture(scope="module")
def panda(panda_design):
    return (robot_scenario("panda", duration=1.0, seed=0), *panda_design)


@needs_panda
def test_lockstep_is_the_single_diagram_without_delay(panda):
    """tau(k) and fe(k) reach the station before it integrates [kT, (k+1)T): the plant's states
    equal the single diagram's (same inputs, same integrator steps: round-off only, 1e-12 rad,
    against a 0.1 rad motion); a one-sample transport delay moves them by > 1e-6 rad. The status
    passes the gate unchanged, the station publishes the driver's sign (-1 x Drake's external torque)."""
    config, robot, model, design = panda
    reference = run_robot_once(config, robot, design, model, ("dob",), include_lqr=False)
    step = lcm_episode(config, robot, design, model, "dob", 1.0, False, None, True, "test")
    log = step.station_log()
    q_ref = reference.loops["dob"].q
    assert log.q.shape == q_ref.shape == (101, 7)
    assert np.max(np.abs(q_ref - q_ref[0])) > 0.05   # the arm moves
    np.testing.assert_allclose(log.q, q_ref, rtol=0, atol=1e-12)
    transport = transport_metrics({"dob": step})
    assert transport["status_messages"] == 101 and transport["command_messages"] == 101
    assert transport["commands_dropped"] == 0 and transport["max_status_age_s"] == 0.0
    assert step.gate.accepted == 101 and step.gate.refused == 0
    # the station received exactly the commands the controller sent (row k: the one of sample k-1)
    sent = step.controller.command_log.FindLog(step.controller_context).data().T
    np.testing.assert_array_equal(log.tau_received[2:], sent[2:101])
    np.testing.assert_allclose(log.command_age_s[1:], config.T, rtol=0, atol=1e-6)   # utime in whole us
    # paper mode's external torque is d(t) (no tip force at rest... plus J^T fe): the sign is the driver's
    d0 = float(np.broadcast_to(robot.config.disturbance_offset, 7)[0])
    np.testing.assert_allclose(log.tau_external[0], -d0 * np.ones(7), rtol=0, atol=1e-12)


@needs_panda
def test_status_stop_holds_and_never_sends_a_zero_command(panda, tmp_path):
    config, robot, model, design = panda
    stop_at = 0.5
    with pytest.raises(StaleStatusError) as raised:
        lcm_episode(config, robot, design, model, "dob", 1.0, False, StatusFaults(stop_at=stop_at), True, "test")
    error = raised.value
    timeout, T = config.hardware.status_timeout_s, config.T
    # last status at 0.49 s; stale when its age exceeds the timeout: the first sample after 0.54 s
    assert stop_at < error.time <= stop_at + timeout + T + 1e-9
    assert error.age_s > timeout and "no new status for" in error.detail
    log = error.lockstep.station_log()
    after = log.t > error.time + 1e-9
    assert log.t[-1] == pytest.approx(1.0)   # the station ran on to the end
    assert not np.any(np.all(log.tau_received[after] == 0.0, axis=1))   # no zero full torque, ever
    hold_rows = int(round(config.hardware.stop_hold_s / T))
    stamps = sorted(set(log.utime[after].astype(int).tolist()))
    assert len([s for s in stamps if s > error.time * 1e6 + 1]) == hold_rows - 1   # the hold's commands after kT
    expiry = log.t[after & (log.used < 0.5)][0]   # the driver's hold: expire_s after the last hold command
    assert expiry == pytest.approx(error.time + (hold_rows - 1) * T + config.hardware.expire_s + T, abs=1e-9)
    metrics = json.loads(write_lcm_stop(error, config, tmp_path).read_text())
    assert metrics["stop"]["error"] == "StaleStatusError" and metrics["stop"]["time_s"] == pytest.approx(error.time)
    assert metrics["stop"]["hold"]["zero_command_rows_after_stop"] == 0
    assert metrics["transport"]["status_messages"] == 50 and metrics["transport"]["commands_dropped"] == 0
    with open(tmp_path / "station.csv", newline="") as handle:
        rows = list(csv.reader(handle))
    assert rows[0][:2] == ["t", "q1"] and rows[0][8] == "tau_commanded1" and rows[0][15:17] == ["command_age_s", "used"]
    assert rows[0][17:] == [f"tau_external{i}" for i in range(1, 8)] and len(rows) == 102


@needs_panda
@pytest.mark.parametrize("fault, field", [("nan_at", "joint_position[0] is nan"), ("wrong_joints_at", "num_joints is 6")])
def test_a_status_the_controller_cannot_use_never_reaches_it(panda, fault, field):
    """NaN in q or 6 joints from 0.5 s on: the gate refuses the status before any Drake block of the
    controller sees it (no exception from PandaStatusReceiver or MultibodyPlant), the stop is a
    ``BadStatusError`` naming the field at 0.5 s, and the hold follows."""
    config, robot, model, design = panda
    with pytest.raises(BadStatusError, match=re.escape(field)) as raised:
        lcm_episode(config, robot, design, model, "dob", 1.0, False, StatusFaults(**{fault: 0.5}), True, "test")
    error = raised.value
    step = error.lockstep
    assert error.time == pytest.approx(0.5) and field in error.detail
    hold_rows = int(round(config.hardware.stop_hold_s / config.T))
    assert step.gate.accepted == 50 and step.gate.refused == hold_rows + 1   # refused until the controller ended
    subscriber = step.controller.diagram.GetSubsystemByName("status_subscriber_py")
    last = subscriber.get_output_port().Eval(subscriber.GetMyContextFromRoot(step.controller_context))
    assert last.num_joints == 7 and np.all(np.isfinite(last.joint_position)) and last.utime == 490_000
    log = step.station_log()
    assert not np.any(np.all(log.tau_received[log.t > 0.5] == 0.0, axis=1))


def test_the_gate_refuses_a_utime_going_backwards_and_bytes_that_do_not_decode():
    bus, mine = DrakeLcm("memq://"), DrakeLcm("memq://")
    forwarded = []
    mine.Subscribe(STATUS_CHANNEL, forwarded.append)
    gate = StatusGate(bus, mine, 7)

    def status(stamp):
        message = lcmt_panda_status()
        message.utime, message.num_joints = stamp, 7
        for name in ("joint_position", "joint_position_desired", "joint_velocity", "joint_velocity_desired",
                     "joint_acceleration_desired", "joint_torque", "joint_torque_desired", "joint_torque_external"):
            setattr(message, name, [0.0] * 7)
        return message.encode()

    for stamp in (10_000, 20_000, 20_000):   # a repeated utime is an old status, not a bad one
        bus.Publish(STATUS_CHANNEL, status(stamp))
    gate.pump()
    assert gate.problem is None and gate.accepted == 3
    bus.Publish(STATUS_CHANNEL, status(15_000))
    bus.Publish(STATUS_CHANNEL, status(30_000))   # after a refusal nothing passes
    gate.pump()
    mine.HandleSubscriptions(0)
    assert gate.problem == "utime went backwards: 15000 after 20000 [us]" and len(forwarded) == 3
    other = StatusGate(DrakeLcm("memq://"), mine, 7)
    other.bus.Publish(STATUS_CHANNEL, b"not a status")
    other.pump()
    assert other.problem.startswith("message: cannot decode an lcmt_panda_status")


def _hold_run(config, robot, model, design, faults, hold_gravity=None):
    """A lock-step episode of 2.5 s on a station of ``config`` (optionally with another driver-hold
    gravity) stopped by ``faults``; returns (error, the station log)."""
    lcm = DrakeLcm("memq://")
    station = build_station(config, robot, lcm, hold_gravity=hold_gravity)
    controller = build_lcm_controller(config, robot, design, model, "dob", lcm, include_lqr=False)
    with pytest.raises((StaleStatusError, BadStatusError)) as raised:
        run_lockstep(config, station, controller, 2.5, faults)
    return raised.value, raised.value.lockstep.station_log()


@needs_panda
@pytest.mark.parametrize("faults", [StatusFaults(nan_at=1.5), StatusFaults(stop_at=1.5)], ids=["refused", "stale"])
def test_the_stop_holds_an_arm_that_is_not_the_controllers_model(panda, faults):
    """The hold against a plant unlike the controller's: the true Panda (links 5-7 +20 % mass and
    inertia, a welded 0.5 kg payload) plus a 0.3 kg payload picked up at 0.5 s (``faults.payload_*``,
    unknown to the controller), d(t) off (a damping-only hold cannot resist a persistent external
    torque: it drifts at v = d / kd, docs/hardware.md). After a stop at 1.5 s (refused or stale status) the
    controller's hold on its nominal model lasts ``stop_hold_s`` + the driver's expiry, then the station's
    driver hold (the robot's own gravity) takes over: every joint stays within 0.05 rad of q(stop) for
    the remaining 1 s. The same run with the driver's hold on the controller's nominal model (the old
    station) moves a joint by more than 0.05 rad: the test can fail."""
    config, robot, model, design = panda
    config = config_from_dict(type(config), {"faults": {"payload_mass": 0.3, "payload_time": 0.5},
                                             "robot": {"disturbance_offset": 0.0, "disturbance_amplitude": 0.0}},
                              base=config)
    robot = load_robot(config.robot)
    error, log = _hold_run(config, robot, model, design, faults)
    at = int(round(error.time / config.T))
    change = np.max(np.abs(log.q[at:] - log.q[at]), axis=0)
    assert np.max(change) <= HOLD_BOUND_RAD, change
    assert log.t[-1] == pytest.approx(2.5) and not np.any(np.all(log.tau_received[at + 1:] == 0.0, axis=1))
    _, nominal_log = _hold_run(config, robot, model, design, faults, hold_gravity=lambda q, t: model.gravity_torque(q))
    assert np.max(np.abs(nominal_log.q[at:] - nominal_log.q[at])) > HOLD_BOUND_RAD


def test_hardware_section_is_checked():
    from diagrams.config import ConfigError, ScenarioConfig

    with pytest.raises(ConfigError, match="hardware.status_timeout_s"):
        config_from_dict(ScenarioConfig, {"hardware": {"status_timeout_s": 0.0}})
    with pytest.raises(ConfigError, match="faults.status_stop_at"):
        config_from_dict(ScenarioConfig, {"faults": {"status_stop_at": -1.0}})
    with pytest.raises(ConfigError, match="faults.status_nan_at"):
        config_from_dict(ScenarioConfig, {"faults": {"status_nan_at": -1.0}})
    for value, expected in ((2, "hardware.external_torque_sign must be 1, -1 or null"),
                            ("1", 'hardware.external_torque_sign: expected an integer or null, got the string "1"'),
                            (1.0, "hardware.external_torque_sign: expected an integer or null")):
        with pytest.raises(ConfigError, match=expected):
            config_from_dict(ScenarioConfig, {"hardware": {"external_torque_sign": value}})
    with pytest.raises(ConfigError, match=r"hardware.velocity_limit_fraction must be in \(0, 1\]"):
        config_from_dict(ScenarioConfig, {"hardware": {"velocity_limit_fraction": 1.5}})
    assert config_from_dict(ScenarioConfig, {"hardware": {"external_torque_sign": -1}}).hardware.external_torque_sign == -1
    from diagrams.run.scenario import check_scenario

    with pytest.raises(ValueError, match=r"^faults\.status_nan_at: a fault of the Panda status, only over LCM"):
        check_scenario(config_from_dict(ScenarioConfig, {"faults": {"status_nan_at": 1.0}}), "paper", "all", "diagram")


@needs_panda
def test_the_station_runs_under_the_divergence_monitor(panda):
    """max_joint_speed below the arm's speed in its first 0.3 s: the station's monitor stops it."""
    from diagrams.errors import SimulationDiverged

    config, robot, model, design = panda
    slow = config_from_dict(type(config), {"max_joint_speed": 0.01}, base=config)
    with pytest.raises(SimulationDiverged):
        lcm_episode(slow, robot, design, model, "dob", 0.3, False, None, True, "test")

"""The controller and the simulated Panda over one in-process ``memq://`` bus (docs/hardware.md).

References: the single robot diagram (``run_robot_once``: the same blocks with the true plant in
the loop, no messages) for the lock-step's physics; the station's own log for the stop. Tests use
``memq://`` only.
"""
from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from drake import lcmt_panda_command, lcmt_panda_status
from pydrake.lcm import DrakeLcm

from diagrams.config import ConfigError, config_from_dict
from diagrams.run.lockstep import lcm_episode, transport_metrics, write_lcm_stop
from diagrams.run.realtime import realtime_controller
from diagrams.run.robot_run import design_robot_controller, robot_scenario, run_robot_once
from systems.nominal_model import nominal_model_from_robot
from systems.panda_lcm import COMMAND_CHANNEL, STATUS_CHANNEL
from systems.panda_safety import StaleStatusError
from systems.robot import load_robot
from tests.robots import needs_panda

ROOT = Path(__file__).resolve().parents[1]
# bounds of the 20 s Panda calibration (seed 1): any certified design serves these tests
WBAR, DBAR = 8.53, 0.395


@pytest.fixture(scope="module")
def panda():
    config = robot_scenario("panda", duration=1.0, seed=0)
    robot = load_robot(config.robot)
    model = nominal_model_from_robot(robot, config.T)
    return config, robot, model, design_robot_controller(config, robot, model, WBAR, DBAR)


@needs_panda
def test_lockstep_is_the_single_diagram_without_delay(panda):
    """tau(k) and fe(k) reach the station before it integrates [kT, (k+1)T): the plant's states
    equal the single diagram's (same inputs, same integrator steps: round-off only, 1e-12 rad,
    against a 0.1 rad motion); a one-sample transport delay moves them by > 1e-6 rad."""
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
    # the station received exactly the commands the controller sent (row k: the one of sample k-1)
    sent = step.controller.command_log.FindLog(step.controller_context).data().T
    np.testing.assert_array_equal(log.tau_received[2:], sent[2:101])
    np.testing.assert_allclose(log.command_age_s[1:], config.T, rtol=0, atol=1e-6)   # utime in whole us


@needs_panda
def test_status_stop_gives_zero_commands_and_stale_status_error(panda, tmp_path):
    config, robot, model, design = panda
    stop_at = 0.5
    with pytest.raises(StaleStatusError) as raised:
        lcm_episode(config, robot, design, model, "dob", 1.0, False, stop_at, True, "test")
    error = raised.value
    timeout, T = config.hardware.status_timeout_s, config.T
    # last status at 0.49 s; stale when its age exceeds the timeout: the first sample after 0.54 s
    assert stop_at < error.time <= stop_at + timeout + T + 1e-9
    assert error.age_s > timeout
    log = error.lockstep.station_log()
    after = log.t > error.time + 1e-9
    assert np.any(after)
    assert np.all(log.tau_received[after] == 0.0)
    assert np.all(log.tau_received[-1] == 0.0)
    assert np.any(log.tau_received[log.t < stop_at] != 0.0)
    assert log.used[-1] == 1.0   # the zero command is a valid command, not a drop
    metrics = json.loads(write_lcm_stop(error, config, tmp_path).read_text())
    assert metrics["stop"]["error"] == "StaleStatusError" and metrics["stop"]["time_s"] == pytest.approx(error.time)
    assert metrics["transport"]["status_messages"] == 50 and metrics["transport"]["commands_dropped"] == 0
    with open(tmp_path / "station.csv", newline="") as handle:
        rows = list(csv.reader(handle))
    assert rows[0][:2] == ["t", "q1"] and rows[0][8] == "tau_commanded1" and rows[0][-1] == "command_age_s"
    assert [float(v) for v in rows[-1][8:15]] == [0.0] * 7


def _bad_status_clock(lcm, q):
    """A monotonic clock that publishes one status with joint positions ``q`` at its first call
    (after the controller subscribed), then runs 1 ms per call."""
    state = {"now": 0.0, "sent": False}

    def clock() -> float:
        if not state["sent"]:
            message = lcmt_panda_status()
            message.num_joints = 7
            for name in ("joint_position", "joint_position_desired", "joint_velocity", "joint_velocity_desired",
                         "joint_acceleration_desired", "joint_torque", "joint_torque_desired",
                         "joint_torque_external"):
                setattr(message, name, [0.0] * 7)
            message.joint_position = list(q)
            lcm.Publish(STATUS_CHANNEL, message.encode())
            state["sent"] = True
        state["now"] += 1e-3
        return state["now"]

    return clock


@needs_panda
def test_realtime_controller_refuses_a_far_posture(panda):
    config, robot, model, design = panda
    lcm = DrakeLcm("memq://")
    q = robot.q0.copy()
    q[1] += 0.2
    with pytest.raises(ConfigError, match="from the configured q0 at joint 2"):
        realtime_controller(config, lcm, robot, design, model, 1.0, clock=_bad_status_clock(lcm, q),
                            sleep=lambda s: None)


@needs_panda
def test_realtime_controller_stops_with_a_zero_command_when_no_status_follows(panda):
    """The first status arrives, none after: stale after the timeout, zero command on the bus."""
    config, robot, model, design = panda
    lcm = DrakeLcm("memq://")
    commands = []
    lcm.Subscribe(COMMAND_CHANNEL, lambda data: commands.append(lcmt_panda_command.decode(data)))
    fake = _bad_status_clock(lcm, robot.q0)
    with pytest.raises(StaleStatusError) as raised:
        realtime_controller(config, lcm, robot, design, model, 1.0, clock=fake, sleep=lambda s: None,
                            wall_clock=lambda: 1000.0)
    lcm.HandleSubscriptions(0)
    assert raised.value.time <= config.hardware.status_timeout_s + config.T + 1e-9
    assert commands and np.all(np.asarray(commands[-1].joint_torque) == 0.0)
    assert commands[-1].utime == 1_000_000_000   # stamped with the (fake) wall clock
    assert all(np.all(np.isfinite(c.joint_torque)) for c in commands)


def _script(name: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "scripts" / name), *args], capture_output=True, text=True,
                          cwd=str(ROOT), timeout=300, env={"PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg",
                                                           "PATH": "/usr/bin:/bin"})


@needs_panda
def test_controller_script_bad_input_is_one_error_line(tmp_path):
    config = tmp_path / "bounds.json"
    config.write_text('{"dob": {"wbar": 8.5, "dbar": 0.4}, "hardware": {"first_status_timeout_s": 0.2}}')
    no_bounds = tmp_path / "nobounds.json"
    no_bounds.write_text('{"hardware": {"status_timeout_s": 0.1}}')
    for args, expected in (((str(config),), "error: --lcm-url: no lcmt_panda_status on PANDA_STATUS"),
                           ((str(no_bounds),), "dob: the real-time controller needs the calibrated bounds"),
                           ((str(tmp_path / "missing.json"),), "no such file")):
        result = _script("panda_controller.py", "--lcm-url", "memq://", "--config", *args)
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), result.stderr
        assert expected in lines[0]


def test_hardware_section_is_checked():
    from diagrams.config import ScenarioConfig

    with pytest.raises(ConfigError, match="hardware.status_timeout_s"):
        config_from_dict(ScenarioConfig, {"hardware": {"status_timeout_s": 0.0}})
    with pytest.raises(ConfigError, match="faults.status_stop_at"):
        config_from_dict(ScenarioConfig, {"faults": {"status_stop_at": -1.0}})


@needs_panda
def test_the_station_runs_under_the_divergence_monitor(panda):
    """max_joint_speed below the arm's speed in its first 0.3 s: the station's monitor stops it."""
    from diagrams.errors import SimulationDiverged

    config, robot, model, design = panda
    slow = config_from_dict(type(config), {"max_joint_speed": 0.01}, base=config)
    with pytest.raises(SimulationDiverged):
        lcm_episode(slow, robot, design, model, "dob", 0.3, False, None, True, "test")

"""The real-time sides (docs/hardware.md "Real time"): pacing both in one process on ``memq://``, the
controller's stamps, start checks and hold, the design file it loads, the scripts' bad input.

References: the wall clock itself (stamps), a fake clock whose every reading is known, Drake's own
``CalcGravityGeneralizedForces`` for the hold, numpy's re-check of the certificate (``tests.certificate_check``)
for the design file. Timing is not asserted beyond the driver's 50 ms expiry (speed is measured in the
must-show runs, not in tests). ``memq://`` only.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from drake import lcmt_panda_command, lcmt_panda_status
from pydrake.lcm import DrakeLcm

from diagrams.config import ConfigError, config_from_dict
from diagrams.run.realtime_controller import RealtimeController
from diagrams.run.realtime_runs import run_both, run_controller
from diagrams.run.robot_run import robot_scenario
from diagrams.wiring.robot_contact import robot_contact_scenario
from systems.design_file import DesignFileError, load_design
from systems.panda_lcm import COMMAND_CHANNEL, STATUS_CHANNEL
from systems.panda_stops import StaleStatusError
from tests.certificate_check import recheck_exported
from tests.robots import needs_panda

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def panda(panda_design):
    return (robot_scenario("panda", duration=2.0, seed=0), *panda_design)


@needs_panda
@pytest.mark.parametrize("mode, duration", [("paper", 2.0), ("contact", 1.5)])
def test_both_sides_paced_in_one_process(panda, mode, duration):
    """Station and controller on one memq:// bus, one tick each per 10 ms on the real clocks: the run
    ends cleanly (the end-of-run hold, then the station's idle exit), no status is stale or refused, the
    station received every command, and each command's utime is the wall clock read when it was
    published (within the driver's 50 ms expiry of the wall clock right after ``Publish``; measured
    values are in the must-show runs). Contact mode passes its force-sign check (1 s) on the way."""
    _, robot, model, design = panda
    config = (robot_contact_scenario if mode == "contact" else robot_scenario)("panda", duration=duration)
    before = time.time()
    station, controller, _, rt = run_both(config, robot, design, model, duration, mode)
    after = time.time()
    assert controller["ended_with"] == "end of run" and controller["statuses_refused"] == 0
    assert controller["max_status_age_s"] <= config.hardware.status_timeout_s
    assert station["commands_received"] == controller["commands"] >= round(duration / config.T)
    assert station["ended"].startswith("no command for") or station["ended"].endswith("after the first command")
    stamps = np.asarray(rt.commands.utime, dtype=float) * 1e-6
    assert np.all(np.diff(stamps) > 0) and before <= stamps[0] and stamps[-1] <= after
    assert np.max(np.abs(rt.commands.delays_ms())) <= 1e3 * config.hardware.expire_s


class FakeWall:
    """A wall clock that moves 3.7 ms at every reading (so each reading is known)."""

    def __init__(self):
        self.readings = []

    def __call__(self) -> float:
        value = 1000.0 + 0.0037 * len(self.readings)
        self.readings.append(value)
        return value


def _status(q, stamp: int) -> bytes:
    message = lcmt_panda_status()
    message.utime, message.num_joints = stamp, 7
    for name in ("joint_position_desired", "joint_velocity", "joint_velocity_desired", "joint_acceleration_desired",
                 "joint_torque", "joint_torque_desired", "joint_torque_external"):
        setattr(message, name, [0.0] * 7)
    message.joint_position = list(q)
    return message.encode()


class FakeMonotonic:
    """A monotonic clock that advances only when the code sleeps (ticks cost nothing); at its first
    reading (the controller subscribed by then) it publishes one status of ``q`` on ``lcm``."""

    def __init__(self, lcm, q):
        self.now, self.lcm, self.q = 0.0, lcm, q

    def __call__(self) -> float:
        if self.q is not None:
            self.lcm.Publish(STATUS_CHANNEL, _status(self.q, 1))
            self.q = None
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds


@needs_panda
def test_commands_are_stamped_when_published_and_a_stale_status_ends_in_the_hold(panda, tmp_path):
    """One status, then none: commands stamped with the wall-clock reading just before each ``Publish``
    (not k T plus an offset read at start), the stale stop after the timeout, then the hold G_hat(q0)
    (no fresh v: no damping) for ``stop_hold_s``, never a zero torque; files written."""
    config, robot, model, design = panda
    lcm = DrakeLcm("memq://")
    commands = []
    lcm.Subscribe(COMMAND_CHANNEL, lambda data: commands.append(lcmt_panda_command.decode(data)))
    wall, clock = FakeWall(), FakeMonotonic(lcm, robot.q0)
    with pytest.raises(StaleStatusError) as raised:
        run_controller(config, lcm, robot, design, model, 1.0, out=tmp_path, clock=clock, sleep=clock.sleep,
                       wall_clock=wall)
    lcm.HandleSubscriptions(0)
    T = config.T
    assert raised.value.time == pytest.approx(config.hardware.status_timeout_s + T)
    log = json.loads((tmp_path / "metrics.json").read_text())
    assert log["stop"]["error"] == "StaleStatusError" and log["controller"]["commands"] == len(commands)
    stamps = [c.utime for c in commands]
    readings = [round(r * 1e6) for r in wall.readings]
    assert all(stamp in readings for stamp in stamps)
    assert {b - a for a, b in zip(stamps, stamps[1:])} == {7400}   # two readings per command, 3.7 ms each
    hold = np.array([c.joint_torque for c in commands[-round(config.hardware.stop_hold_s / T):]])
    assert not np.any(np.all(np.array([c.joint_torque for c in commands]) == 0.0, axis=1))
    plant = robot.nominal_plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, robot.q0)
    gravity = -plant.CalcGravityGeneralizedForces(context)
    np.testing.assert_allclose(hold[-1], gravity, rtol=0, atol=1e-9)


@needs_panda
@pytest.mark.parametrize("change, expected", [(lambda q: q + np.eye(7)[1] * 0.2, "from the configured q0 at joint 2"),
                                              (lambda q: q * np.nan, "status: joint_position[0] is nan")])
def test_the_controller_refuses_to_start(panda, change, expected):
    config, robot, model, design = panda
    lcm = DrakeLcm("memq://")
    controller = RealtimeController(config, lcm, robot, design, model, 1.0)
    lcm.Publish(STATUS_CHANNEL, _status(change(robot.q0.copy()), 1))
    with pytest.raises(ConfigError, match=expected.replace("[", r"\[").replace("]", r"\]")):
        controller.wait_for_first_status(0.5)


@needs_panda
def test_a_design_file_is_rechecked_before_use(panda):
    """The run's own dob_design.json loads back to the same gains (numpy's re-check, also the test
    oracle's); a mutated K1 fails its certificate, a design of another model (T = 0.02 s) its Phi."""
    config, robot, model, design = panda
    data = json.loads(json.dumps(design.to_json_dict()))
    assert recheck_exported(data) == []
    loaded = load_design(data, model.Phi, model.Gamma)
    np.testing.assert_array_equal(loaded.K1, design.K1)
    mutated = dict(data, K1=(1.3 * np.asarray(data["K1"])).tolist())
    assert recheck_exported(mutated)
    with pytest.raises(DesignFileError, match="certificate: the re-check with numpy failed"):
        load_design(mutated, model.Phi, model.Gamma)
    from systems.nominal_model import nominal_model_from_robot

    other = nominal_model_from_robot(robot, 0.02)
    with pytest.raises(DesignFileError, match="^Phi: expected the controller's nominal model"):
        load_design(data, other.Phi, other.Gamma)
    with pytest.raises(DesignFileError, match="^K2: expected a matrix of numbers, got nothing"):
        load_design({k: v for k, v in data.items() if k != "K2"}, model.Phi, model.Gamma)


def _script(name: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "scripts" / name), *args], capture_output=True, text=True,
                          cwd=str(ROOT), timeout=300, env={"PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg",
                                                           "PATH": "/usr/bin:/bin"})


@needs_panda
def test_scripts_bad_input_is_one_error_line(panda, tmp_path):
    config, robot, model, design = panda
    good = tmp_path / "dob_design.json"
    good.write_text(json.dumps(design.to_json_dict()))
    bad = tmp_path / "bad_design.json"
    bad.write_text(json.dumps(dict(design.to_json_dict(), K1=(1.3 * design.K1).tolist())))
    quick = tmp_path / "quick.json"
    quick.write_text('{"hardware": {"first_status_timeout_s": 0.2}}')
    out = str(tmp_path / "out")
    cases = [("panda_controller.py", ("--design", str(good), "--config", str(quick)),
              "error: --lcm-url: no lcmt_panda_status on PANDA_STATUS"),
             ("panda_controller.py", ("--mode", "contact", "--design", str(bad)),
              f"error: {bad}: certificate: the re-check with numpy failed"),
             ("panda_controller.py", ("--config", str(tmp_path / "missing.json")), "no such file"),
             ("panda_station.py", ("--mode", "contact", "--wait", "0.3"),
              "error: --lcm-url: no lcmt_panda_command on PANDA_COMMAND within --wait 0.3 s")]
    for script, args, expected in cases:
        result = _script(script, "--lcm-url", "memq://", "--out", out, *args)
        lines = [line for line in result.stderr.strip().splitlines() if line.startswith("error")]
        assert result.returncode == 2 and len(lines) == 1 and expected in lines[0], result.stderr
        assert "Traceback" not in result.stderr

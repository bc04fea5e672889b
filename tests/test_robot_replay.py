"""The Panda's joint loops on a recording of their Cartesian side (diagrams.run.robot_run.record_robot_cartesian,
replay_robot_once) give the live robot diagram's logs to integrator round-off, so the calibration runs and the
certified run of ``scripts/reproduce_paper.py --robot panda`` can replay one simulation of the learners and the IK."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tests.test_replay import REPLAY_TOLERANCE, ROUND_OFF, assert_close, assert_same_loops
from tests.robots import needs_panda

# sensor noise + dropouts: the seeded ForceSensor stays live in the replay (its draws are the live run's)
OVERRIDES = {"faults": {"force_noise_std": 0.02, "force_dropout_probability": 0.2, "seed": 3}}
# wbar, dbar [N m] of the default 130 s run's design (docs/robots.md), given so no calibration runs
BOUNDS = (8.53, 0.395)


@pytest.fixture(scope="module")
def panda():
    from diagrams.run.robot_run import design_robot_controller, robot_scenario
    from systems.nominal_model import nominal_model_from_robot
    from systems.robot import load_robot

    config = robot_scenario("panda", duration=2.0, overrides=OVERRIDES)
    robot = load_robot(config.robot)
    model = nominal_model_from_robot(robot, config.T)
    return config, robot, model, design_robot_controller(config, robot, model, *BOUNDS)


@pytest.fixture(scope="module")
def live(panda):
    from diagrams.run.robot_run import run_robot_once

    config, robot, model, design = panda
    return run_robot_once(config, robot, design, model, ("dob", "no_dob", "pd"), include_lqr=True)


@needs_panda
def test_replayed_panda_joint_logs_equal_the_live_robot_diagram(panda, live):
    from diagrams.run.robot_run import record_robot_cartesian, replay_robot_once

    config, robot, model, design = panda
    recording = record_robot_cartesian(config, include_lqr=True, robot=robot)
    # the recording is what the live diagram's Cartesian side did: its gains and q_bar_r(k) to round-off
    np.testing.assert_allclose(recording.reference, live.reference, rtol=0, atol=ROUND_OFF)
    np.testing.assert_allclose(recording.cartesian.learned.gain, live.cartesian.learned.gain, rtol=ROUND_OFF,
                               atol=ROUND_OFF)
    # next_reference(k) is what the DOB controllers read at kT: the IK of x(k+1), i.e. reference(k+1)
    n = robot.n
    assert np.allclose(recording.next_reference[:-1, :n], recording.reference[1:, :n], atol=1e-12)
    replay = replay_robot_once(config, robot, design, model, recording, ("dob", "no_dob", "pd"), include_lqr=True)
    assert_same_loops(live, replay)
    # the loops moved (a replay that holds the plants at rest would pass the comparison above only if
    # the live run did too): the DOB torque changes by more than 1000x the tolerance over the run
    torque = live.loops["dob"].torque
    assert float(np.max(np.ptp(torque, axis=0))) > 1e3 * REPLAY_TOLERANCE * (1 + float(np.max(np.abs(torque))))
    assert_close(live.metrics, replay.metrics)


@needs_panda
def test_a_panda_replay_one_sample_late_differs(panda, live):
    """The comparison above can fail: the recording shifted by one sample moves the DOB torques far
    beyond REPLAY_TOLERANCE."""
    from diagrams.run.robot_run import record_robot_cartesian, replay_robot_once

    config, robot, model, design = panda
    recording = record_robot_cartesian(config, include_lqr=True, robot=robot)
    late = dataclasses.replace(recording, reference=np.vstack([recording.reference[:1], recording.reference[:-1]]),
                               next_reference=np.vstack([recording.next_reference[:1], recording.next_reference[:-1]]))
    replay = replay_robot_once(config, robot, design, model, late, ("dob",), include_lqr=True)
    a, b = live.loops["dob"].torque, replay.loops["dob"].torque
    assert float(np.max(np.abs(a - b))) > 1e3 * REPLAY_TOLERANCE * (1 + float(np.max(np.abs(a))))


@needs_panda
def test_the_urdf_side_records_with_the_robot_recorder():
    """The main job's parallel recording of a URDF arm must run the robot's Cartesian side (the
    two-link recorder would build the wrong arm): the side's recorder and its target's record."""
    from diagrams.run.robot_run import record_robot_cartesian, robot_scenario
    from diagrams.run.scenario import scenario_side
    from systems.robot import load_robot

    config = robot_scenario("panda", duration=2.0)
    side = scenario_side(config, "paper", load_robot(config.robot))
    assert side.recorder is record_robot_cartesian and side.target.record is not None

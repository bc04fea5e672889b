"""The Panda contact run with its oracle twin in a second process (diagrams.run.contact_twin) against
the one-diagram run (diagrams.run.contact_run.run_contact_once).

Tolerance of the comparison: the two runs integrate the same equations of each loop, but the
error-controlled RK3 (``integrator_accuracy`` = 1e-6, Drake's weighted error norm: relative to each
state's scale) chooses its steps from the whole diagram's state (one diagram: both plants; here: one
plant per process), so each run is within the integrator's accuracy of the exact trajectory and not
of the other run bit for bit. Over a 3 s run the measured differences are 0.01x (q) to 1.5x (x, xr,
fe) and 4.2x (the exploration, whose adaptive gain amplifies the force fit's differences) of
``accuracy x max |signal|``; the test allows ``TOLERANCE_FACTOR = 20`` times that per signal (a few x
the accuracy per step, accumulated over ~6 steps x 300 samples by stable loops) and no more: a twin
that reads e(k) one sample late (the streamed exploration's sample convention wrong) is off by the
exploration's own size (3 mm, 1e5 x the bound), and so is a twin with another noise seed or profile.
What depends on time only (sigma, Ce, Ke, the oracle gains of (Ce, Ke)) must be equal.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import diagrams.run.contact_twin as contact_twin
from diagrams.errors import SimulationDiverged
from diagrams.run.contact_run import run_contact_once
from diagrams.run.robot_run import design_robot_controller
from diagrams.run.worker import ParallelWorker
from diagrams.wiring.robot_contact import robot_contact_scenario
from systems.impedance import LearnerDivergedError
from systems.nominal_model import nominal_model_from_robot
from systems.robot import load_robot
from tests.robots import needs_panda

WBAR, DBAR = 8.53, 0.395          # the Panda cascade's calibrated design bounds (a fixed design, no calibration)
DURATION_S = 3.0
TOLERANCE_FACTOR = 20.0
LOG_FIELDS = ("x", "xr", "fe", "fe_measured", "gain", "exploration", "q_reference")
JOINT_FIELDS = ("q", "v", "torque", "disturbance_estimate", "saturation", "interaction")


@pytest.fixture(scope="module")
def panda():
    config = robot_contact_scenario(duration=DURATION_S)
    robot = load_robot(config.robot)
    model = nominal_model_from_robot(robot, config.T)
    return config, robot, model, design_robot_controller(config, robot, model, WBAR, DBAR)


@pytest.fixture(scope="module")
def runs(panda):
    config, robot, model, design = panda
    one = run_contact_once(config, config.contact, design, model, robot=robot)
    two = contact_twin.run_contact_with_twin(config, config.contact, design, model, robot=robot)
    return one, two


def _signals(log):
    yield from ((name, getattr(log, name)) for name in LOG_FIELDS)
    yield from ((f"joint.{name}", getattr(log.joint, name)) for name in JOINT_FIELDS)


def _assert_within_integrator_accuracy(one, two, accuracy: float) -> None:
    assert list(two.loops) == list(one.loops) == ["learned", "oracle"]
    for loop in one.loops:
        for (name, a), (_, b) in zip(_signals(one.loops[loop]), _signals(two.loops[loop])):
            assert a.shape == b.shape, (loop, name)
            bound = TOLERANCE_FACTOR * accuracy * max(float(np.max(np.abs(a))), 1e-9)
            difference = float(np.max(np.abs(a - b)))
            assert difference <= bound, f"{loop} {name}: {difference:.3g} > {bound:.3g}"


@needs_panda
def test_the_twin_in_a_second_process_equals_the_one_diagram_run_to_the_integrator_accuracy(panda, runs, capsys):
    config = panda[0]
    one, two = runs
    assert not [line for line in capsys.readouterr().err.splitlines() if line.startswith("note:")]   # no fallback
    _assert_within_integrator_accuracy(one, two, config.integrator_accuracy)
    for name in ("t", "sigma", "Ce", "Ke", "oracle_gain"):
        np.testing.assert_array_equal(getattr(two, name), getattr(one, name), err_msg=name)
    # the two loops ran under the same exploration (the twin's input is the learned loop's output)
    np.testing.assert_array_equal(two.loops["oracle"].exploration, two.loops["learned"].exploration)


@needs_panda
def test_the_twin_is_not_split_off_without_the_twin_or_with_pd(panda):
    config, robot, _, _ = panda
    assert contact_twin.twin_applies(config, "dob", None, robot)
    assert not contact_twin.twin_applies(config, "dob", False, robot)
    assert not contact_twin.twin_applies(config, "pd", None, robot)
    assert not contact_twin.twin_applies(config, "dob", None, None)          # the two-link arm: one diagram


def _dying_twin(scenario, design, model_key, duration, label, inbox):
    """A worker that ends its process at once and delivers nothing (as a crash or a kill would)."""
    import os

    os._exit(3)


def _diverging_twin(scenario, design, model_key, duration, label, inbox):
    """A worker whose twin stops with a documented error at 0.5 s (after reading what it is sent)."""
    while inbox.recv()[1] is None:
        pass
    error = SimulationDiverged(f"[{label}] joint speed of plant_oracle", 0.5, "plant_oracle", "v")
    return contact_twin.TwinOutcome(error=error, time=0.5)


def _twin_with(work):
    class Twin(contact_twin.ParallelTwin):
        def __init__(self, scenario, design, model, duration, label):
            ParallelWorker.__init__(self, work, (scenario, design, None, duration, label), "oracle twin's worker",
                                    "logs", "the run simulates its oracle twin in this process (one diagram)",
                                    inbox=True)
            self.sent = 0

    return Twin


@needs_panda
def test_a_worker_that_dies_falls_back_to_the_one_diagram_run_with_a_note(panda, runs, monkeypatch, capsys):
    config, robot, model, design = panda
    monkeypatch.setattr(contact_twin, "ParallelTwin", _twin_with(_dying_twin))
    result = contact_twin.run_contact_with_twin(config, config.contact, design, model, robot=robot)
    notes = [line for line in capsys.readouterr().err.splitlines() if line.startswith("note:")]
    assert len(notes) == 1 and "exit code 3" in notes[0] and "one diagram" in notes[0], notes
    one = runs[0]
    for loop in one.loops:                     # the fallback is the one-diagram run itself: the same numbers
        for (name, a), (_, b) in zip(_signals(one.loops[loop]), _signals(result.loops[loop])):
            np.testing.assert_array_equal(b, a, err_msg=f"{loop} {name}")


@needs_panda
def test_a_documented_stop_of_the_twin_is_raised_as_itself(panda, monkeypatch, capsys):
    """The twin's SimulationDiverged (pickled back from the worker with its time and block) is raised,
    not a fallback; a learned loop that stops earlier wins (as in one diagram, the earlier stop)."""
    config, robot, model, design = panda
    monkeypatch.setattr(contact_twin, "ParallelTwin", _twin_with(_diverging_twin))
    with pytest.raises(SimulationDiverged) as stop:
        contact_twin.run_contact_with_twin(config, config.contact, design, model, duration=1.0, robot=robot,
                                           label="certified run")
    assert str(stop.value).startswith("[certified run] joint speed") and stop.value.block == "plant_oracle"
    assert stop.value.time == 0.5
    assert not [line for line in capsys.readouterr().err.splitlines() if line.startswith("note:")]
    # the learned loop stops first (its state bound at 1e-9 m): its error, not the twin's
    tight = dataclasses.replace(config, contact=dataclasses.replace(config.contact, max_state=1e-9))
    with pytest.raises(LearnerDivergedError):
        contact_twin.run_contact_with_twin(tight, tight.contact, design, model, duration=1.0, robot=robot)

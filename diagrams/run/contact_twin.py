"""The contact mode's oracle twin in a second process: :func:`run_contact_with_twin`.

In the robot contact diagram (``diagrams.wiring.robot_contact``) the learned loop and the oracle twin
each have their own plant, medium, force source and controller. What they share is made by
construction: the exosystem sigma(k) and the disturbance d(t) (autonomous, rebuilt identically), the
medium's profile (a function of time), the force sources' seeds (the constructor's, in a default
context), and one signal: the twin runs under the learned loop's exploration e(k) (its adaptive gain
follows the learner's force fit, so it is not known in advance). Nothing of the twin is read by the
learned loop.

So the twin can run in a spawned worker (:class:`ParallelTwin`, the machinery of
:class:`diagrams.run.worker.ParallelWorker`) while this process simulates the learned loop: every
``STREAM_TICKS`` samples this process sends the e(k) logged so far (the row the logger takes at kT is
the value the twin's update reads at kT), the worker plays them with a
:class:`systems.sample_stream.StreamedSamples` and advances to the last sample it has. The worker
then sends the twin's :class:`diagrams.results.contact_metrics.ContactLog`, and the result is
assembled as the one-diagram run's (:func:`diagrams.run.contact_run.run_contact_once`).

Not bit-equal to the one-diagram run: the error-controlled integrator's steps depend on the whole
diagram's state, so each loop's trajectory differs at the integrator's accuracy (tests/test_contact_twin.py
states the tolerance). A documented stop of either loop (:data:`diagrams.run.replay.RECORDED_STOPS`)
is raised as in the one-diagram run: the earlier one (the learned loop's on a tie, its blocks come
first). Any failure of the worker falls back to the one-diagram run with a ``note:`` line.
"""
from __future__ import annotations

import dataclasses
import multiprocessing
import os
import time
from dataclasses import dataclass

import numpy as np

from diagrams.wiring.robot_contact import build_robot_contact_diagram
from diagrams.config import ScenarioConfig
from diagrams.results.contact_metrics import ContactLog
from diagrams.errors import SimulationDiverged
from diagrams.run.contact_run import check_finite_contact, collect_contact, contact_log, run_contact_once
from diagrams.run.monitor import Progress, Run
from diagrams.run.replay import RECORDED_STOPS
from diagrams.run.simulate import configure_integrator, labelled, start_scenario_run
from diagrams.run.worker import ParallelWorker
from systems.nominal_model import nominal_model_from_robot
from systems.robot import load_robot

STREAM_TICKS = 50      # samples of e(k) per message to the worker (0.5 s at T = 0.01 s)


def spare_core() -> bool:
    """Whether this process may put the twin on a second core: at least 2 CPUs usable by it
    (``os.sched_getaffinity``, else ``os.cpu_count``) and not itself a daemonic worker (a pool's
    scenario worker cannot start processes, and its pool already uses the cores)."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    return cpus >= 2 and not multiprocessing.current_process().daemon


@dataclass
class TwinOutcome:
    """What the worker sends back: the twin's ``log`` (``None`` when it stopped or the run ended
    early), or the documented ``error`` it stopped with at ``time`` [s]."""

    log: ContactLog | None = None
    error: Exception | None = None
    time: float | None = None


def _model_key(model) -> tuple:
    """What identifies the controllers' nominal model across processes (it holds a callable that
    does not pickle): its linearisation point and discrete matrices."""
    return tuple(model.q_design), np.asarray(model.Phi), np.asarray(model.Gamma)


def simulate_twin(scenario: ScenarioConfig, design, model_key: tuple, duration: float, label: str,
                  inbox) -> TwinOutcome:
    """The worker: the twin alone (``build_robot_contact_diagram(twin_alone=True)``) of ``scenario``
    with the DOB ``design`` and the robot's nominal model (rebuilt here and checked against
    ``model_key``), fed by ``inbox`` messages ``(rows, end)``: the next rows of e(k), and ``end`` the
    time [s] the learned loop stopped at (``None`` while it runs). Module-level: it is pickled by name."""
    robot = load_robot(scenario.robot)
    model = nominal_model_from_robot(robot, scenario.T, np.asarray(model_key[0]))
    if not all(np.array_equal(a, b) for a, b in zip(_model_key(model)[1:], model_key[1:])):
        raise ValueError("model: the worker's nominal model differs from the caller's (another robot or q_design)")
    diagram, handles = build_robot_contact_diagram(scenario, robot, design, model, twin_alone=True)
    stream, T = handles.exploration_stream, scenario.T
    run = Run.create(diagram, scenario)
    configure_integrator(run.simulator, scenario)
    context = run.simulator.get_mutable_context()
    started, end = False, None
    try:
        while end is None:
            rows, end = inbox.recv()
            count = stream.extend(stream.GetMyMutableContextFromRoot(context), rows)
            if not started:              # Initialize publishes the loggers at t = 0: e(0) is needed
                run.initialize()
                started = True
            known = (count - 1) * T        # the last sample whose e(k) has arrived
            if end is not None and end >= duration - 1e-9:
                target = duration              # the learned loop ran to the end: so does the twin
            else:
                target = known if end is None else min(known, end)
            if target > context.get_time() + 1e-12:
                run.advance(target)
    except RECORDED_STOPS as error:
        stop = labelled(error, label) if isinstance(error, SimulationDiverged) else error
        return TwinOutcome(error=stop, time=context.get_time())
    if end < duration - 1e-9:
        return TwinOutcome()
    oracle = handles.loops["oracle"]
    return TwinOutcome(log=contact_log(oracle, context, int(round(duration / T)), scenario.exosystem.m))


class ParallelTwin(ParallelWorker):
    """:func:`simulate_twin` in a spawned process, fed through :meth:`stream` by the learned loop's run."""

    def __init__(self, scenario: ScenarioConfig, design, model, duration: float, label: str):
        super().__init__(simulate_twin, (scenario, design, _model_key(model), duration, label), "oracle twin's worker",
                         "logs", "the run simulates its oracle twin in this process (one diagram)", inbox=True)
        self.sent = 0          # rows of e(k) sent so far (per run: one ParallelTwin per certified run)

    def stream(self, log, context, end: float | None = None) -> None:
        """Send the rows of the learned loop's exploration ``log`` (in ``context``) not sent yet,
        and ``end`` [s] when the learned loop's run ended (normally or not)."""
        rows = log.FindLog(context).data().T
        if self.send((rows[self.sent:].copy(), end)):
            self.sent = len(rows)


def twin_applies(config: ScenarioConfig, controller: str, include_oracle: bool | None, robot) -> bool:
    """Whether :func:`run_contact_with_twin` splits the run: a URDF arm's DOB run with the oracle twin."""
    include = config.contact.include_oracle if include_oracle is None else bool(include_oracle)
    return robot is not None and include and controller == "dob"


def run_contact_with_twin(config: ScenarioConfig, contact, design, model, controller: str = "dob",
                          include_oracle: bool | None = None, duration: float | None = None, quiet: bool = True,
                          label: str = "contact", robot=None):
    """:func:`diagrams.run.contact_run.run_contact_once` (same signature, same
    :class:`~diagrams.results.contact_metrics.ContactResult`) with the oracle twin simulated in a
    second process (module docstring) when :func:`twin_applies`; otherwise, or when the worker fails
    (a ``note:`` line says why), the one-diagram run."""
    duration = config.duration if duration is None else float(duration)
    scenario = config if contact == config.contact else dataclasses.replace(config, contact=contact)
    one_diagram = dict(include_oracle=include_oracle, duration=duration, quiet=quiet, label=label, robot=robot)
    if not twin_applies(scenario, controller, include_oracle, robot):
        return run_contact_once(config, contact, design, model, controller, **one_diagram)
    start = time.perf_counter()
    worker = ParallelTwin(scenario, design, model, duration, label)
    try:
        outcome, context, handles, stop = _learned_with_twin(worker, config, scenario, design, model, duration, quiet,
                                                             label, robot)
    finally:
        worker.close()
    if outcome is None:                                  # the worker failed: its note is printed
        return run_contact_once(config, contact, design, model, controller, **one_diagram)
    if outcome.error is not None and (stop is None or outcome.time < stop[0]):
        raise outcome.error
    if stop is not None:
        raise stop[1]
    result = collect_contact(config, contact, handles, context, int(round(duration / config.T)), design, model,
                             time.perf_counter() - start)
    result.loops["oracle"] = outcome.log
    check_finite_contact(result, config.T)
    return result


def _learned_with_twin(worker: ParallelTwin, config, scenario, design, model, duration: float, quiet: bool,
                       label: str, robot):
    """Simulate the learned loop alone, streaming its e(k) to ``worker``; returns ``(outcome, context,
    handles, stop)``: the worker's :class:`TwinOutcome` (``None``: it failed) and ``stop`` = ``(time,
    error)`` when the learned loop stopped with a documented error."""
    diagram, handles = build_robot_contact_diagram(scenario, robot, design, model, include_oracle=False)
    log = handles.loops["learned"].exploration_log
    run = start_scenario_run(diagram, config)
    context = run.simulator.get_context()
    worker.stream(log, context)
    ticks = int(round(duration / config.T))
    events = [((k * STREAM_TICKS) * config.T, lambda c: worker.stream(log, c))
              for k in range(1, ticks // STREAM_TICKS + 1) if k * STREAM_TICKS < ticks]
    stop = None
    try:
        run.advance(duration, Progress(duration, label, quiet), events)
    except RECORDED_STOPS as error:
        stop = (context.get_time(), labelled(error, label) if isinstance(error, SimulationDiverged) else error)
    worker.stream(log, context, context.get_time())
    return worker.result(), context, handles, stop


__all__ = ["ParallelTwin", "STREAM_TICKS", "TwinOutcome", "run_contact_with_twin", "simulate_twin", "spare_core",
           "twin_applies"]

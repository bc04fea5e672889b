"""Joint loops driven by a recording of their Cartesian side (docs/architecture.md, "Replay").

In the paper's cascade nothing of the Cartesian side reads the joint loops: the exosystem, the
environment, the learner, the reference smoother and the IK :class:`systems.reference.JointReference`
(:func:`diagrams.wiring.full.add_cartesian_side`) run the same whatever the arms do (each joint loop has
its own plant and the arm never touches the environment). The joint loops read three of its
signals, each at the sample instants t = kT only:

- ``reference`` q_bar_r(k) and ``next_reference`` q_bar_r(k+1) (the controllers' update at kT);
- the learned force fe(k) (``interaction_force``): held on [kT, (k+1)T) by the ``ZeroOrderHold``
  of the plants' tip force, and read at kT (directly or through the seeded ``ForceSensor``) by the
  controllers' interaction torque.

So one simulation of the Cartesian side (:func:`record_cartesian`, or any live run of the full
diagram: ``FullResult.recording``) serves every run of the same episode's joint loops
(:func:`replay_once`): a ``TrajectorySource`` of a zero-order-hold ``PiecewisePolynomial`` whose
breaks are the loggers' own sample times, then the same force paths and loops as the live diagram
(:func:`diagrams.wiring.full.add_force_paths`, :func:`diagrams.wiring.full.add_joint_loops`). The value at a
break t_k is sample k (the segment [t_k, t_(k+1)) starts there; one break after the last sample
holds it at the final time), and the replay's events happen at the same doubles t_k (Drake computes
a periodic event's time from its index), so the plants, controllers and loggers see exactly the
values of the live run: the joint logs equal the live run's to integrator round-off (tests/test_replay.py:
1e-9 x (1 + max |signal|); measured: identical).

Contact mode (the force depends on the arm) and the URDF robots stay on their live diagrams.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.trajectories import PiecewisePolynomial
from pydrake.systems.primitives import Demultiplexer, TrajectorySource

from diagrams.wiring.full import (CONTROLLERS, FullHandles, add_cartesian_side, build_full_diagram, add_force_paths, add_joint_loops,
                           check_controllers)
from diagrams.results.metrics import CartesianResult, FullResult, cartesian_metrics
from diagrams.errors import SimulationDiverged
from diagrams.run.simulate import collect_cartesian, full_result, held_rows, labelled, payload_events, run_config, run_scenario_diagram, start_scenario_run
from diagrams.run.monitor import Progress
from diagrams.run.worker import RESULT_TIMEOUT_S, WORKER_POLL_S, ParallelWorker  # noqa: F401 - WORKER_POLL_S: its docstring
from systems.arm import UnreachableError
from systems.impedance import LearnerDivergedError
from systems.sampling import GuardedHold

#: the signals a replay plays, in the order of the replay source's outputs
REPLAYED_OUTPUTS = ("reference", "next_reference", "interaction_force")
#: ScenarioConfig fields the Cartesian side does not read (the joint loops' arm, controllers,
#: disturbance, sensor faults, integrator and guards); every other field must match to replay
JOINT_SIDE_FIELDS = ("duration", "arm", "dob", "disturbance", "pd", "faults", "integrator_accuracy",
                     "max_joint_speed", "max_wall_s")
#: errors of the Cartesian side a recording keeps: its replays stop with them at the same time
RECORDED_STOPS = (LearnerDivergedError, UnreachableError, SimulationDiverged)


@dataclass(frozen=True, eq=False)
class CartesianRecording:
    """One episode's Cartesian side as the joint loops read it (rows = samples k = 0..N).

    ``config``: the episode as recorded (its ``duration`` is the recorded length); ``t`` (N+1,) [s]
    the loggers' sample times; ``reference`` / ``next_reference`` (N+1, 4) q_bar_r(k), q_bar_r(k+1);
    ``interaction_force`` (N+1, n_axes) fe(k) [N]; ``cartesian`` the Cartesian logs and metrics
    (``None`` when the episode stopped). ``error``: the documented error the Cartesian side stopped
    with at ``stop_time`` [s] (``None``: it ran to the end); ``next_reference_failure``: ``(time,
    error)`` of the first q_bar_r(k+1) the IK could not reach (a run whose controllers read it stops
    there; a PD run never reads it). A replay runs the joint loops up to the time its run stops and
    raises that error, as the live run would have unless a joint loop stopped first.
    """

    config: object
    t: np.ndarray
    reference: np.ndarray
    next_reference: np.ndarray
    interaction_force: np.ndarray
    cartesian: CartesianResult | None
    error: Exception | None = None
    stop_time: float | None = None
    next_reference_failure: tuple | None = None

    def check(self, config, duration: float, include_lqr: bool) -> None:
        """Raise ``ValueError`` naming ``recording`` unless it is the Cartesian side of ``config``
        over ``duration`` [s] (with the LQR twin when ``include_lqr``)."""
        if abs(duration - self.config.duration) > 1e-9:
            raise ValueError(f"recording: expected a recording of {duration:g} s, got {self.config.duration:g} s")
        if cartesian_side(config) != cartesian_side(self.config):
            different = [f.name for f in dataclasses.fields(config) if f.name not in JOINT_SIDE_FIELDS
                         and getattr(config, f.name) != getattr(self.config, f.name)]
            raise ValueError(f"recording: expected the Cartesian side of this scenario, got one with other "
                             f"{', '.join(different)}")
        if include_lqr and self.cartesian is not None and self.cartesian.lqr is None:
            raise ValueError("recording: expected a recording with the LQR twin (include_lqr), got none")

    def cartesian_for(self, config, include_lqr: bool) -> CartesianResult:
        """The Cartesian result of a run of ``config`` (with the LQR twin if ``include_lqr``)."""
        cartesian = self.cartesian
        lqr = cartesian.lqr if include_lqr else None
        if cartesian.config == config and lqr is cartesian.lqr:
            return cartesian
        result = dataclasses.replace(cartesian, config=config, lqr=lqr, metrics={})
        result.metrics = cartesian_metrics(result)
        return result

    def stop(self, controllers: tuple[str, ...]) -> tuple | None:
        """``(time, error)`` at which a run of ``controllers`` on this episode stops, or None: the
        earlier of the Cartesian side's stop and, when a controller reads q_bar_r(k+1) (all but
        ``"pd"``), its first failure (at the same sample the Cartesian side's error comes first: the
        learner's update precedes the controllers')."""
        stops = [] if self.error is None else [(self.stop_time, 0, self.error)]
        if self.next_reference_failure is not None and any(name != "pd" for name in controllers):
            stops.append((self.next_reference_failure[0], 1, self.next_reference_failure[1]))
        if not stops:
            return None
        time, _, error = min(stops, key=lambda stop: stop[:2])
        return time, error

    def samples(self) -> np.ndarray:
        """(N+1, 4 + 4 + n_axes) the replayed signals side by side (order of :data:`REPLAYED_OUTPUTS`)."""
        return np.hstack([self.reference, self.next_reference, self.interaction_force])


def cartesian_side(config) -> tuple:
    """The values of the ScenarioConfig fields the Cartesian side reads (all but :data:`JOINT_SIDE_FIELDS`)."""
    return tuple(getattr(config, f.name) for f in dataclasses.fields(config) if f.name not in JOINT_SIDE_FIELDS)


def _rows(sink, context) -> tuple[np.ndarray, np.ndarray]:
    log = sink.FindLog(context)
    return np.array(log.sample_times()), np.array(log.data().T)


def recording_from_context(config, handles: FullHandles, context, wall: float, error: Exception | None = None
                           ) -> CartesianRecording:
    """The :class:`CartesianRecording` of a simulated diagram built on
    :func:`diagrams.wiring.full.add_cartesian_side` (``handles``), ``config`` being the run as simulated.
    With ``error`` (the run stopped): the samples every logger has and no Cartesian result."""
    t, reference = _rows(handles.reference_log, context)
    _, force = _rows(handles.learned.force_log, context)
    n = min(len(t), len(force))
    # sample k of q_bar_r(k+1) is logged at (k+1)T; the last one (never applied) repeats the one before
    following = held_rows(handles.next_reference_log, context, n)
    cartesian = collect_cartesian(config, handles, context, wall) if error is None else None
    hold = handles.next_reference_sample
    failure = hold.failure(hold.GetMyContextFromRoot(context)) if isinstance(hold, GuardedHold) else None
    return CartesianRecording(config, t[:n], reference[:n], following, force[:n], cartesian, error,
                              None if error is None else context.get_time(), failure)


def record_cartesian(config, duration: float | None = None, include_lqr: bool = False, quiet: bool = True,
                     label: str = "Cartesian side (recorded)") -> CartesianRecording:
    """Simulate the Cartesian side of ``config`` alone (:func:`diagrams.wiring.full.add_cartesian_side`, no
    joint loop) for ``duration`` [s] (default ``config.duration``). A documented stop of the
    Cartesian side (:data:`RECORDED_STOPS`) is kept in the recording (its replays raise it), any
    other error propagates."""
    duration = config.duration if duration is None else float(duration)
    builder = DiagramBuilder()
    handles = add_cartesian_side(builder, config, include_lqr)
    diagram = builder.Build()
    diagram.set_name("cartesian_side")
    return record_diagram(diagram, handles, config, duration, label, quiet)


def record_diagram(diagram, handles, config, duration: float, label: str, quiet: bool) -> CartesianRecording:
    """Simulate a Cartesian-side ``diagram`` (its loggers in ``handles``) of ``config`` for ``duration``
    [s] and return its recording; a documented stop (:data:`RECORDED_STOPS`) after initialisation is
    kept in the recording, any other error propagates. Shared by every arm's recorder."""
    run, error, wall = None, None, 0.0
    try:
        run = start_scenario_run(diagram, config)
        wall = run.advance(duration, Progress(duration, label, quiet))
    except RECORDED_STOPS as stop:
        if run is None:   # stopped in Initialize: nothing to replay before it
            raise
        error = stop
    return recording_from_context(run_config(config, duration), handles, run.simulator.get_context(), wall, error)


def run_full_once(config, design, model, controllers=None, include_lqr: bool = True, quiet: bool = True,
                  duration: float | None = None, label: str = "full scenario") -> FullResult:
    """Build the full diagram with a given design and simulate it once (``label`` names the run in
    the progress lines). ``result.recording`` is the run's Cartesian side
    (:class:`diagrams.run.replay.CartesianRecording`): another run of the same scenario's joint loops can
    replay it (:func:`diagrams.run.replay.replay_once`)."""
    controllers = CONTROLLERS if controllers is None else tuple(controllers)
    duration = config.duration if duration is None else float(duration)
    diagram, handles = build_full_diagram(config, design, model, controllers, include_lqr)
    events = payload_events(config, handles.loops, duration)
    context, wall = run_scenario_diagram(diagram, config, duration, label, quiet, events)
    recording = recording_from_context(run_config(config, duration), handles, context, wall)
    return full_result(recording.cartesian, recording.reference, handles.loops, context, design, model, wall,
                       recording)


def replay_source(recording: CartesianRecording) -> Diagram:
    """A diagram with outputs ``reference``, ``next_reference``, ``interaction_force`` playing the
    recording: ``TrajectorySource`` of a zero-order hold whose breaks are the sample times (plus one
    after the last, so that the value at every t_k, the last included, is sample k) -> ``Demultiplexer``."""
    samples = recording.samples()
    T = recording.config.T
    breaks = np.append(recording.t, recording.t[-1] + T)
    values = np.vstack([samples, samples[-1:]]).T
    builder = DiagramBuilder()
    source = builder.AddNamedSystem("recording", TrajectorySource(PiecewisePolynomial.ZeroOrderHold(breaks, values)))
    sizes = [recording.reference.shape[1], recording.next_reference.shape[1], recording.interaction_force.shape[1]]
    split = builder.AddNamedSystem("signals", Demultiplexer(sizes))
    builder.Connect(source.get_output_port(), split.get_input_port())
    for index, name in enumerate(REPLAYED_OUTPUTS):
        builder.ExportOutput(split.get_output_port(index), name)
    diagram = builder.Build()
    diagram.set_name("replayed_cartesian_side")
    return diagram


@dataclass
class ReplayHandles:
    """Handles of a replay diagram: its source (:func:`replay_source`) and the joint loops."""

    source: Diagram
    loops: dict
    scene_graph: object = None


def build_replay_diagram(config, design, model, recording: CartesianRecording,
                         controllers: tuple[str, ...] = CONTROLLERS) -> tuple[Diagram, ReplayHandles]:
    """The joint loops of :func:`diagrams.wiring.full.build_full_diagram` (same force paths, same loops,
    same wiring) driven by :func:`replay_source` instead of the Cartesian side."""
    check_controllers(controllers)
    builder = DiagramBuilder()
    source = builder.AddSystem(replay_source(recording))
    held_force, measured_force = add_force_paths(builder, config, source.GetOutputPort("interaction_force"))
    loops, scene_graph = add_joint_loops(builder, config, design, model, controllers, source, measured_force,
                                         held_force)
    diagram = builder.Build()
    diagram.set_name("joint_loops_on_a_recording")
    return diagram, ReplayHandles(source, loops, scene_graph)


class _RecordingEnds(Exception):
    """The replay reached the time at which its recording stopped."""


def replay_once(config, design, model, recording: CartesianRecording, controllers=None, include_lqr: bool = True,
                quiet: bool = True, duration: float | None = None, label: str = "full scenario, replay"
                ) -> FullResult:
    """:func:`diagrams.run.simulate.run_full_once` of ``config`` with the Cartesian side played from
    ``recording`` (its Cartesian side over ``duration``: :meth:`CartesianRecording.check`): the same
    :class:`FullResult` (same logs, same metrics keys). A recording that stopped with an error raises
    it once the joint loops reach its time (a joint loop that stops before raises its own error)."""
    controllers = CONTROLLERS if controllers is None else tuple(controllers)
    duration = config.duration if duration is None else float(duration)
    recording.check(config, duration, include_lqr)
    diagram, handles = build_replay_diagram(config, design, model, recording, controllers)
    events = payload_events(config, handles.loops, duration)
    return simulate_replay(diagram, handles.loops, config, design, model, recording, controllers, include_lqr,
                           duration, label, quiet, events)


def simulate_replay(diagram, loops, config, design, model, recording: CartesianRecording, controllers: tuple,
                    include_lqr: bool, duration: float, label: str, quiet: bool, events=()) -> FullResult:
    """Simulate a replay ``diagram`` (joint ``loops`` driven by ``recording``) for ``duration`` [s] with
    ``events``: the :class:`FullResult` of a live run. A recording that stopped with an error raises it
    once the loops reach its time. Shared by every arm's replay."""
    events = list(events)
    stop = recording.stop(controllers)
    if stop is not None:
        events.append((stop[0], _raise_end))
    try:
        context, wall = run_scenario_diagram(diagram, config, duration, label, quiet, events)
    except _RecordingEnds:
        error = stop[1]
        raise (labelled(error, label) if isinstance(error, SimulationDiverged) else error) from None
    cartesian = recording.cartesian_for(run_config(config, duration), include_lqr)
    return full_result(cartesian, recording.reference, loops, context, design, model, wall, recording)


def _raise_end(context) -> None:
    raise _RecordingEnds()


class ParallelRecording(ParallelWorker):
    """:func:`record_cartesian` of ``config`` (with the LQR twin) in a second process, started now
    and collected by :meth:`result`: on a machine with a free core, the certified run's Cartesian
    side is simulated while this process runs the calibration loop (whose episode is another one).

    :meth:`result` returns the :class:`CartesianRecording`, or ``None`` when the worker could not
    deliver it: it could not start, raised, its recording does not pickle, it died (its process
    ended without delivering, e.g. killed or ``os._exit``: :meth:`result` checks every
    ``WORKER_POLL_S`` that it is alive), or it stayed silent ``timeout_s`` after :meth:`result` was
    called (default ``RESULT_TIMEOUT_S``, 600 s: the main job's recording takes about 8 s in all).
    The caller then runs the scenario live. Such a fallback is never silent: :meth:`result` prints
    one ``note:`` line on stderr naming the cause, and :meth:`summary` (``metrics["recording"]`` of
    the run) says where the run's Cartesian side came from and why. :meth:`close` stops a worker
    whose recording is no longer wanted (the calibration stopped with an error). The machinery is
    :class:`diagrams.run.worker.ParallelWorker`'s.
    """

    def __init__(self, config, include_lqr: bool = True, recorder=None, timeout_s: float = RESULT_TIMEOUT_S):
        """``recorder(config, duration, include_lqr, quiet)``: a module-level recording function
        (default :func:`record_cartesian`; ``diagrams.run.robot_run.record_robot_cartesian`` for a URDF
        arm). ``timeout_s`` [s]: see the class docstring."""
        super().__init__(recorder or record_cartesian, (config, None, include_lqr, True), "parallel recording worker",
                         "recording", "the run simulates its Cartesian side live", timeout_s)

    def summary(self) -> dict:
        """Where the run's Cartesian side came from: ``{"source": "parallel", ...}`` (replayed from the
        worker's recording) or ``{"source": "live", "reason": ...}`` (the worker failed)."""
        if self.delivered:
            return {"source": "parallel", "detail": "recorded by the worker process and replayed"}
        return {"source": "live", "reason": self.failure or "the recording was not collected"}

"""Joint loops on a recording of their Cartesian side (diagrams.run.replay) give the live run's logs to
integrator round-off; the calibration loop and the Monte-Carlo paper-DOB baseline use it without moving a number."""
import dataclasses
import io
import contextlib

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from diagrams.run.calibration import run_calibrated, two_link_target
from diagrams.config import FaultConfig, ScenarioConfig
from diagrams.wiring.full import nominal_model, design_controller
from diagrams.run.replay import CartesianRecording, record_cartesian, replay_once, replay_source
from diagrams.studies.robustness import fault_scenario
from diagrams.errors import SimulationDiverged
from diagrams.run.simulate import run_scenario_diagram
from diagrams.run.replay import run_full_once
from diagrams.run.calibration import run_full
import diagrams.run.calibration as calibration
from systems.impedance import LearnerDivergedError
from systems.arm import UnreachableError

# sensor noise + dropouts (the seeded ForceSensor stays live in the replay) and a payload mid-run
FAULTY = ScenarioConfig(duration=6.0, faults=FaultConfig(force_noise_std=0.05, force_dropout_probability=0.2, seed=3,
                                                         payload_mass=0.2, payload_time=3.0))
JOINT_FIELDS = ("q", "v", "torque", "disturbance_estimate", "saturation", "interaction")
# A replay integrates the same inputs over the same steps as the live run: the only legitimate
# difference is round-off, far below what the integrator itself accepts (RK3, accuracy 1e-6, max
# step T). Tolerance per signal: 1e-9 x (1 + max |signal|), i.e. 1000x below the integrator's
# accuracy (measured difference: 0). A replay one sample off moves q by |v| T ~ 1e-4 rad, the torque
# by ~1e-2 N m: far above it.
REPLAY_TOLERANCE = 1e-9
# discrete computations (Cartesian side, metrics) repeated in another process or on a recording:
# float64 round-off of the same operations, 1e-12 relative (measured difference: 0)
ROUND_OFF = 1e-12


def assert_same_loops(live, replay, tolerance: float = REPLAY_TOLERANCE):
    assert set(live.loops) == set(replay.loops)
    for name, log in live.loops.items():
        for field in JOINT_FIELDS:
            a, b = getattr(log, field), getattr(replay.loops[name], field)
            assert a.shape == b.shape, (name, field)
            scale = 1.0 + float(np.max(np.abs(a)))
            np.testing.assert_allclose(b, a, rtol=0, atol=tolerance * scale, err_msg=f"{name} {field}")


def assert_close(a, b, rel: float = ROUND_OFF, path: str = "") -> None:
    """Nested dicts / lists of numbers equal to ``rel`` relative (strings, None, booleans exactly)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), (path, set(a) ^ set(b))
        for key in a:
            assert_close(a[key], b[key], rel, f"{path}.{key}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_close(x, y, rel, f"{path}[{i}]")
    elif isinstance(a, (bool, str, type(None))) or isinstance(b, (bool, str, type(None))):
        assert a == b, (path, a, b)
    else:
        assert b == pytest.approx(a, rel=rel, abs=rel), (path, a, b)


@pytest.fixture(scope="module")
def design_and_model():
    model = nominal_model(FAULTY)
    return design_controller(FAULTY, model, 0.3, 0.05), model


@pytest.fixture(scope="module")
def live(design_and_model):
    design, model = design_and_model
    return run_full_once(FAULTY, design, model, ("dob", "no_dob", "pd"), include_lqr=True)


def test_zero_order_hold_source_gives_sample_k_at_break_k_and_after_it():
    """At every break t_k (the last one too) the source shows sample k exactly, and holds it on
    (t_k, t_k+1): the value the live diagram's blocks have at t = kT and between samples."""
    T, n = 0.01, 400
    t = np.arange(n) * T                                   # the doubles Drake's periodic events use: k * T
    rng = np.random.default_rng(0)
    recording = CartesianRecording(ScenarioConfig(duration=(n - 1) * T), t, rng.normal(size=(n, 4)),
                                   rng.normal(size=(n, 4)), rng.normal(size=(n, 2)), None)
    source = replay_source(recording)
    context = source.CreateDefaultContext()
    expected = recording.samples()
    ports = [source.GetOutputPort(name) for name in ("reference", "next_reference", "interaction_force")]
    for k in range(n):
        for time, label in ((t[k], "at"), (t[k] + 0.5 * T, "after")):
            context.SetTime(time)
            value = np.concatenate([port.Eval(context) for port in ports])
            # a degree-0 piece returns its stored sample (no arithmetic): round-off at most; the
            # neighbouring samples are independent normals, O(1) away
            np.testing.assert_allclose(value, expected[k], rtol=0, atol=ROUND_OFF, err_msg=f"{k} {label}")


def test_replay_sample_times_are_the_recorded_doubles(design_and_model):
    """A replay's events happen at the recorded sample times, the same doubles."""
    design, model = design_and_model
    config = dataclasses.replace(FAULTY, duration=2.0)
    recording = record_cartesian(config)
    builder = DiagramBuilder()
    source = builder.AddSystem(replay_source(recording))
    log = LogVectorOutput(source.GetOutputPort("reference"), builder, config.T)
    context, _ = run_scenario_diagram(builder.Build(), config, config.duration, "times")
    logged = log.FindLog(context)
    # the times to 1e-9 T (a shifted event would be T off), the samples to round-off
    np.testing.assert_allclose(logged.sample_times(), recording.t, rtol=0, atol=1e-9 * config.T)
    np.testing.assert_allclose(logged.data().T, recording.reference, rtol=0, atol=ROUND_OFF)


def test_replayed_joint_logs_equal_the_live_run_to_integrator_round_off(live, design_and_model):
    design, model = design_and_model
    recording = record_cartesian(FAULTY, include_lqr=True)
    # the recording alone equals what the live run logged (sample times, signals, Cartesian logs):
    # discrete signals, equal to round-off
    for name in ("t", "reference", "next_reference", "interaction_force"):
        np.testing.assert_allclose(getattr(recording, name), getattr(live.recording, name), rtol=ROUND_OFF,
                                   atol=ROUND_OFF, err_msg=name)
    np.testing.assert_allclose(recording.cartesian.learned.gain, live.cartesian.learned.gain, rtol=ROUND_OFF,
                               atol=ROUND_OFF)
    # next_reference(k) is what the DOB controllers read at kT: the IK of x(k+1), i.e. reference(k+1) here
    assert np.allclose(recording.next_reference[:-1], recording.reference[1:], atol=1e-12)
    replay = replay_once(FAULTY, design, model, recording, ("dob", "no_dob", "pd"), include_lqr=True)
    assert_same_loops(live, replay)
    np.testing.assert_allclose(replay.reference, live.reference, rtol=0, atol=ROUND_OFF)
    assert_close(live.metrics, replay.metrics)
    assert_close(live.cartesian.metrics, replay.cartesian.metrics)


def test_the_replay_runs_the_payload_event(live, design_and_model):
    """The payload (0.2 kg at the tip from t = 3 s) is a joint-side event the replay keeps live: the
    same recording replayed without it matches the live run up to t = 3 s and leaves it after
    (its gravity, 0.2 kg x 9.81 m/s^2 ~ 2 N at the tip, moves every loop's q by far more than round-off)."""
    design, model = design_and_model
    no_payload = dataclasses.replace(FAULTY, faults=dataclasses.replace(FAULTY.faults, payload_mass=0.0))
    replay = replay_once(no_payload, design, model, live.recording, ("dob", "no_dob", "pd"), include_lqr=True)
    k_payload = int(round(FAULTY.faults.payload_time / FAULTY.T))
    for name in ("dob", "no_dob", "pd"):
        a, b = live.loops[name].q, replay.loops[name].q
        np.testing.assert_allclose(b[:k_payload + 1], a[:k_payload + 1], rtol=0, atol=REPLAY_TOLERANCE * 10)
        assert np.max(np.abs(b[k_payload + 1:] - a[k_payload + 1:])) > 1e-4, name


def test_replay_of_one_loop_equals_that_loop_alone_live(design_and_model):
    """Each calibration run has one loop (its own integrator steps): its replay is that live run."""
    design, model = design_and_model
    recording = record_cartesian(FAULTY)
    for controllers, gains in ((("pd",), None), (("dob",), design)):
        live = run_full_once(FAULTY, gains, model, controllers, include_lqr=False)
        assert_same_loops(live, replay_once(FAULTY, gains, model, recording, controllers, include_lqr=False))


def test_calibration_on_one_recording_equals_the_live_calibration():
    config = ScenarioConfig(duration=5.0)
    target = two_link_target(config)
    stream = io.StringIO()
    with contextlib.redirect_stderr(stream):
        replayed = run_calibrated(config, target, quiet=False)
    lines = stream.getvalue().splitlines()
    live = run_calibrated(config, dataclasses.replace(target, record=None))
    assert_close(live.calibration, replayed.calibration)   # every measured bound and design, to round-off
    assert_close(live.metrics, replayed.metrics)
    assert_same_loops(live, replayed)
    labels = {line.split("]")[0] + "]" for line in lines}
    assert sum(label == "[calibration episode (Cartesian, recorded)]" for label in labels) == 1
    assert "[calibration (PD, other episode), replay]" in labels
    assert "[calibration (DOB, first design, other episode), replay]" in labels
    assert "[full scenario]" in labels                        # the certified run is live


def test_paper_preset_replaying_the_certified_run_stops_like_the_live_one():
    """The Monte-Carlo paper-DOB baseline replays the certified run's Cartesian side; the printed
    gains drive the arm beyond max_joint_speed at the same time, block and signal."""
    config = ScenarioConfig(duration=5.0)
    recording = record_cartesian(config, include_lqr=True)
    paper = dataclasses.replace(config, dob=dataclasses.replace(config.dob, preset="paper"))
    errors = []
    for kwargs in ({}, {"recording": recording}):
        with pytest.raises(SimulationDiverged) as caught:
            run_full(paper, controllers=("dob",), include_lqr=True, **kwargs)
        errors.append(caught.value)
    live, replayed = errors
    assert (replayed.time, replayed.block, replayed.signal) == (live.time, live.block, live.signal)
    assert str(replayed).split("] ", 1)[1] == str(live).split("] ", 1)[1]
    assert str(replayed).startswith("[full scenario (paper preset), replay]")


def test_a_recorded_stop_is_raised_by_the_replay_at_its_time(design_and_model):
    """The paper learner drives the reference out of the workspace. A DOB run stops at the sample
    whose q_bar_r(k+1) is unreachable (its controller reads it at kT), a PD run one sample later
    (its reference logger reads q_bar_r(k+1) at (k+1)T): each replay raises the live run's error."""
    design, model = design_and_model
    config = fault_scenario("paper_learner", ScenarioConfig(duration=20.0))
    recording = record_cartesian(config)
    assert isinstance(recording.error, UnreachableError) and recording.stop_time < config.duration
    failed_at, error = recording.next_reference_failure
    assert isinstance(error, UnreachableError) and failed_at == pytest.approx(recording.stop_time - config.T)
    assert len(recording.t) == len(recording.reference) == len(recording.next_reference)
    for controllers, gains in ((("pd",), None), (("dob",), design)):
        with pytest.raises((LearnerDivergedError, UnreachableError, SimulationDiverged)) as live:
            run_full_once(config, gains, model, controllers, include_lqr=False, label="x")
        with pytest.raises(type(live.value)) as replayed:
            replay_once(config, gains, model, recording, controllers, include_lqr=False, label="x")
        assert str(replayed.value) == str(live.value)
        assert recording.stop(controllers)[0] == (recording.stop_time if controllers == ("pd",) else failed_at)


def test_a_recording_of_another_scenario_is_refused(design_and_model):
    design, model = design_and_model
    config = dataclasses.replace(FAULTY, duration=1.0)
    recording = record_cartesian(config)
    other = dataclasses.replace(config, environment=dataclasses.replace(config.environment, Ke=0.9))
    with pytest.raises(ValueError, match=r"^recording: .*environment"):
        replay_once(other, design, model, recording, ("dob",), include_lqr=False)
    with pytest.raises(ValueError, match=r"^recording: expected a recording of 2 s, got 1 s"):
        replay_once(dataclasses.replace(config, duration=2.0), design, model, recording, ("dob",), include_lqr=False)
    with pytest.raises(ValueError, match=r"^recording: .*LQR"):
        replay_once(config, design, model, recording, ("dob",), include_lqr=True)
    # the joint side may differ: another arm, other faults, another DOB configuration
    joint_side = dataclasses.replace(config, faults=FaultConfig(), arm=dataclasses.replace(config.arm, masses=(1.2, 0.8)))
    assert replay_once(joint_side, design, model, recording, ("dob",), include_lqr=False).loops["dob"].q.shape == (101, 2)


def test_parallel_recording_gives_the_live_run(monkeypatch):
    # run_full(parallel=True): the certified run's Cartesian side is recorded in a second process
    # during the calibration and replayed; every result equals the one-process live run's
    config = ScenarioConfig(duration=4.0)
    live = run_full(config)
    parallel = run_full(config, parallel=True)
    assert parallel.metrics.pop("recording")["source"] == "parallel" and "recording" not in live.metrics
    assert_close(live.calibration, parallel.calibration)
    assert_close(live.metrics, parallel.metrics)
    assert_same_loops(live, parallel)
    for loop in ("learned", "lqr"):
        a, b = getattr(live.cartesian, loop), getattr(parallel.cartesian, loop)
        for field in ("position", "force", "gain", "cost_to_go"):
            np.testing.assert_allclose(getattr(b, field), getattr(a, field), rtol=ROUND_OFF, atol=ROUND_OFF,
                                       err_msg=f"{loop} {field}")
    assert_close(live.cartesian.metrics, parallel.cartesian.metrics)


def _raising_recording(replay):
    """A ParallelRecording whose worker raises: record_cartesian(None) fails in the spawned process
    (AttributeError: None has no ``duration``), and the exception comes back through the pool."""

    class Raising(replay.ParallelRecording):
        def __init__(self, config, include_lqr=True, recorder=None):
            super().__init__(None, include_lqr)

    return Raising


def test_a_worker_that_raises_falls_back_with_a_note_naming_the_exception(capsys):
    import diagrams.run.replay as replay

    worker = _raising_recording(replay)(ScenarioConfig(duration=1.0))
    assert worker.result() is None
    err = capsys.readouterr().err
    notes = [line for line in err.splitlines() if line.startswith("note:")]
    assert len(notes) == 1 and "AttributeError" in notes[0] and "live" in notes[0], err
    summary = worker.summary()
    assert summary["source"] == "live" and summary["reason"].startswith("the parallel recording worker failed: "
                                                                        "AttributeError")
    assert worker._process is None                                # the worker is closed


def _dying_recorder(config, duration, include_lqr, quiet):
    """A worker that ends its process at once and delivers nothing (as a crash or a kill would)."""
    import os

    os._exit(3)


def _silent_recorder(config, duration, include_lqr, quiet):
    """A worker that stays alive and delivers nothing for a minute."""
    import time

    time.sleep(60.0)


def _in_thread(work, bound_s: float):
    """``work()`` in a daemon thread joined for at most ``bound_s`` [s]: (finished, its result)."""
    import threading

    outcome = {}
    thread = threading.Thread(target=lambda: outcome.setdefault("value", work()), daemon=True)
    thread.start()
    thread.join(bound_s)
    return not thread.is_alive(), outcome.get("value")


def test_a_worker_that_dies_is_noticed_and_reported(capsys):
    """The worker process ends with ``os._exit(3)``: :meth:`result` sees it is not alive (polled every
    WORKER_POLL_S) and returns None with a note naming the exit code, well within 60 s (the spawned
    worker starts in a few seconds). Mutation check: the former Pool's ``AsyncResult.get()`` waited forever."""
    import diagrams.run.replay as replay

    worker = replay.ParallelRecording(ScenarioConfig(duration=1.0), True, recorder=_dying_recorder)
    finished, recording = _in_thread(worker.result, 60.0)
    assert finished, "result() still waits for a dead worker"
    assert recording is None and worker._process is None
    notes = [line for line in capsys.readouterr().err.splitlines() if line.startswith("note:")]
    assert len(notes) == 1 and "died" in notes[0] and "exit code 3" in notes[0] and "live" in notes[0], notes
    assert worker.summary()["source"] == "live" and "exit code 3" in worker.summary()["reason"]


def test_a_silent_worker_is_given_up_after_the_timeout(capsys):
    """A worker alive but silent: after ``timeout_s`` (0.5 s here) :meth:`result` returns None with a
    note, and the worker is stopped."""
    import diagrams.run.replay as replay

    worker = replay.ParallelRecording(ScenarioConfig(duration=1.0), True, recorder=_silent_recorder, timeout_s=0.5)
    process = worker._process
    finished, recording = _in_thread(worker.result, 30.0)
    assert finished and recording is None
    assert not process.is_alive()                                    # terminated
    notes = [line for line in capsys.readouterr().err.splitlines() if line.startswith("note:")]
    assert len(notes) == 1 and "within 0.5 s" in notes[0], notes


def test_run_full_falls_back_to_the_live_run_when_the_worker_dies(monkeypatch, capsys):
    """run_full(parallel=True) with a worker that calls ``os._exit``: the caller does not hang (the
    run, in a thread, ends within 600 s; the live run of 3 s takes ~20 s), says so in one note and
    returns the live run's loops."""
    import diagrams.run.replay as replay

    class Dying(replay.ParallelRecording):
        def __init__(self, config, include_lqr=True, recorder=None):
            super().__init__(config, include_lqr, recorder=_dying_recorder)

    monkeypatch.setattr(calibration, "ParallelRecording", Dying)
    config = ScenarioConfig(duration=3.0)
    finished, result = _in_thread(lambda: run_full(config, parallel=True), 600.0)
    assert finished, "run_full still waits for a dead worker"
    assert any(line.startswith("note: ") and "exit code 3" in line for line in capsys.readouterr().err.splitlines())
    assert result.metrics["recording"]["source"] == "live" and "died" in result.metrics["recording"]["reason"]
    assert_same_loops(run_full(config), result)


def test_parallel_recording_falls_back_to_the_live_run_when_the_worker_fails(monkeypatch):
    import diagrams.run.replay as replay

    # run_full reads the name from diagrams.run.calibration (its import)
    monkeypatch.setattr(calibration, "ParallelRecording", _raising_recording(replay))
    config = ScenarioConfig(duration=3.0)
    stream = io.StringIO()
    with contextlib.redirect_stderr(stream):
        result = run_full(config, quiet=False, parallel=True)
    lines = stream.getvalue().splitlines()
    assert "[full scenario]" in {line.split("]")[0] + "]" for line in lines}     # the certified run is live
    assert any(line.startswith("note: ") and "AttributeError" in line for line in lines)
    recording = result.metrics["recording"]
    assert recording["source"] == "live" and "AttributeError" in recording["reason"]
    assert_same_loops(run_full(config), result)


def test_parallel_recording_is_stopped_when_the_calibration_fails(monkeypatch):
    # an LMI that cannot be designed stops the calibration; the worker is terminated, not left running
    import multiprocessing

    import diagrams.run.replay as replay
    from systems.lmi import LmiInfeasibleError

    made = []

    class Tracked(replay.ParallelRecording):
        def __init__(self, config, include_lqr=True, recorder=None):
            super().__init__(config, include_lqr, recorder)
            made.append(self)

    monkeypatch.setattr(calibration, "ParallelRecording", Tracked)
    config = dataclasses.replace(ScenarioConfig(duration=200.0),
                                 dob=dataclasses.replace(ScenarioConfig().dob, tau_max=0.01, wbar=1.0, dbar=0.58))
    with pytest.raises(LmiInfeasibleError):
        run_full(config, parallel=True)
    assert made and made[0]._process is None            # closed
    assert not multiprocessing.active_children()        # the recording's worker is gone

"""Build and run the Cartesian and full diagrams; collect their logs into result arrays.

The divergence guard and progress are in :mod:`diagrams.run.monitor`, result types and metrics
in :mod:`diagrams.results.metrics`, the live full run that keeps its recording and the joint loops
on a recording in :mod:`diagrams.run.replay`, the calibration loop (:func:`run_full`) in
:mod:`diagrams.run.calibration`.

Logs are read from :class:`VectorLogSink` s publishing at period T: the sample at t = kT is taken
before the discrete updates at kT, i.e. it shows x(k), fe(k), Lbar(k) of the same tick.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.systems.analysis import Simulator

from diagrams.wiring.cartesian import CartesianHandles, CartesianLoop, build_cartesian_diagram
from diagrams.config import CartesianConfig
from diagrams.errors import SimulationDiverged
from diagrams.results.metrics import CartesianResult, FullResult, JointLog, LoopLog, cartesian_metrics, joint_metrics
from diagrams.run.monitor import Progress, Run, simulate
from systems.payload import add_point_mass


def _log(sink, context) -> tuple[np.ndarray, np.ndarray]:
    log = sink.FindLog(context)
    return log.sample_times(), log.data()


def read_loop(loop: CartesianLoop, context, n_axes: int, eta_size: int, n: int) -> LoopLog:
    root = context
    _, x = _log(loop.position_log, root)
    _, fe = _log(loop.force_log, root)
    _, L = _log(loop.gain_log, root)
    _, V = _log(loop.cost_to_go_log, root)
    _, params = _log(loop.parameters_log, root)
    return LoopLog(position=x.T[:n], force=fe.T[:n], gain=L.T[:n].reshape(-1, n_axes, eta_size),
                   cost_to_go=V.T[:n], Ce=params.T[:n, :n_axes], Ke=params.T[:n, n_axes:])


def run_cartesian(config: CartesianConfig | None = None, include_lqr: bool = True, quiet: bool = True,
                  profile=None) -> CartesianResult:
    """Build and simulate the Cartesian diagram for ``config.duration``; return logs and metrics.
    ``profile``: the environment's (a :class:`systems.environment.Profile`; default the config's)."""
    config = config if config is not None else CartesianConfig()
    diagram, handles = build_cartesian_diagram(config, include_lqr, profile)
    simulator, wall = simulate(diagram, config.duration, Progress(config.duration, "cartesian", quiet),
                               monitor=config)
    result = collect_cartesian(config, handles, simulator.get_context(), wall)
    _require_finite_result(result)
    return result


def collect_cartesian(config: CartesianConfig, handles: CartesianHandles, context, wall: float
                      ) -> CartesianResult:
    n = config.n_steps + 1
    n_axes, m = config.exosystem.n_axes, config.exosystem.m
    t, sigma = _log(handles.sigma_log, context)
    n = min(n, len(t))
    learned = read_loop(handles.learned, context, n_axes, 1 + m, n)
    lqr = read_loop(handles.lqr, context, n_axes, 1 + m, n) if handles.lqr is not None else None
    result = CartesianResult(config=config, t=t[:n], sigma=sigma.T[:n].reshape(-1, n_axes, m),
                             learned=learned, lqr=lqr, wall_s=wall)
    result.metrics = cartesian_metrics(result)
    return result


def held_rows(sink, context, n_samples: int) -> np.ndarray:
    """Rows k = 0..n-1 of a controller's held output: the value computed at sample k.

    A logger publishing at kT sees the held state *before* the update at kT, i.e. the value of
    sample k-1; the value of sample k is logged at (k+1)T. The last sample (computed at the final
    time, never applied) is repeated from the one before when the run ends exactly at it.
    """
    data = _log(sink, context)[1].T
    shifted = data[1:n_samples + 1]
    if len(shifted) < n_samples:   # (a run stopped at its first sample repeats the initial value)
        last = shifted[-1:] if len(shifted) else data[:1]
        shifted = np.vstack([shifted, np.repeat(last, n_samples - len(shifted), axis=0)])
    return shifted


def read_joint_loop(loop, context, n_samples: int) -> JointLog:
    _, x = _log(loop.state_log, context)
    n = x.shape[0] // 2
    x = x.T[:n_samples]
    return JointLog(q=x[:, :n], v=x[:, n:], torque=held_rows(loop.torque_log, context, n_samples),
                    disturbance_estimate=held_rows(loop.disturbance_estimate_log, context, n_samples),
                    saturation=held_rows(loop.saturation_log, context, n_samples),
                    interaction=_log(loop.interaction_log, context)[1].T[:n_samples])


def configure_integrator(simulator: Simulator, config) -> None:
    """Error-controlled RK3 with max step T for the continuous plant (docs/theory.md §8)."""
    from pydrake.systems.analysis import ResetIntegratorFromFlags

    integrator = ResetIntegratorFromFlags(simulator, "runge_kutta3", config.T)
    integrator.set_target_accuracy(config.integrator_accuracy)


def start_scenario_run(diagram, config) -> Run:
    """A :class:`Run` of a scenario's diagram: the divergence monitor of ``config`` and the
    integrator of :func:`configure_integrator`, initialised."""
    run = Run.create(diagram, config)
    configure_integrator(run.simulator, config)
    run.initialize()
    return run


def labelled(error: SimulationDiverged, label: str) -> SimulationDiverged:
    """``error`` with its message prefixed by the run's ``label`` (which run stopped)."""
    return SimulationDiverged(f"[{label}] {error}", error.time, error.block, error.signal)


def run_scenario_diagram(diagram, config, duration: float, label: str, quiet: bool = True,
                         events: list | None = None):
    """Simulate a scenario's diagram for ``duration`` [s]: a :class:`Run` with the divergence monitor
    of ``config``, the integrator of :func:`configure_integrator`, progress lines labelled ``label``
    and ``events`` ``(time, callback(context))``.
    Returns ``(context, wall_s)``; a stop is raised as :class:`SimulationDiverged` naming the run."""
    run = start_scenario_run(diagram, config)
    try:
        wall = run.advance(duration, Progress(duration, label, quiet), events)
    except SimulationDiverged as error:   # say which run stopped (calibration or the scenario)
        raise labelled(error, label) from error
    return run.simulator.get_context(), wall


def payload_events(config, loops: dict, duration: float) -> list:
    """The ``(time, callback)`` of ``config.faults``' payload change on the plants of ``loops``
    (none when no payload or after ``duration``)."""
    faults = config.faults
    if not (faults.payload_mass > 0 and faults.payload_time is not None and faults.payload_time < duration):
        return []
    plants = [loop.plant for loop in loops.values()]
    return [(faults.payload_time, lambda context: add_tip_payload(plants, context, faults.payload_mass))]


def run_config(config, duration: float):
    """``config`` with ``duration`` [s] (itself when that is its duration): what a run of that length ran."""
    return config if abs(duration - config.duration) < 1e-9 else dataclasses.replace(config, duration=duration)


def full_result(cartesian: CartesianResult, reference: np.ndarray, loops: dict, context, design, model,
                wall: float, recording=None) -> FullResult:
    """The :class:`FullResult` of a finished run: the joint logs of ``loops`` read from ``context``
    (as many samples as ``cartesian``), checked finite, with its metrics."""
    config = cartesian.config
    n_samples = min(int(round(config.duration / config.T)) + 1, len(cartesian.t))
    logs = {name: read_joint_loop(loop, context, n_samples) for name, loop in loops.items()}
    result = FullResult(config=config, cartesian=cartesian, reference=reference[:n_samples], loops=logs,
                        design=design, model=model, wall_s=wall, recording=recording)
    _require_finite_result(result)
    result.metrics = joint_metrics(result)
    return result


def _require_finite_result(result) -> None:
    """Results are never returned with NaNs: raise :class:`SimulationDiverged` naming the first
    non-finite logged signal (block, signal, time)."""
    full = isinstance(result, FullResult)
    cartesian = result.cartesian if full else result
    t = cartesian.t
    signals = [("environment_learned", "position", cartesian.learned.position),
               ("impedance_learned", "interaction_force", cartesian.learned.force),
               ("impedance_learned", "gain", cartesian.learned.gain.reshape(len(cartesian.learned.gain), -1)),
               ("impedance_learned", "cost_to_go", cartesian.learned.cost_to_go)]
    if cartesian.lqr is not None:
        signals += [("environment_lqr", "position", cartesian.lqr.position),
                    ("impedance_lqr", "gain", cartesian.lqr.gain.reshape(len(cartesian.lqr.gain), -1))]
    if full:
        signals.append(("joint_reference", "reference", result.reference))
        for name, log in result.loops.items():
            signals += [(f"plant_{name}", "state", np.hstack([log.q, log.v])),
                        (f"controller_{name}", "torque", log.torque),
                        (f"controller_{name}", "disturbance_estimate", log.disturbance_estimate)]
    for block, signal, values in signals:
        bad = ~np.isfinite(np.asarray(values, float))
        if bad.any():
            k = int(np.flatnonzero(bad.any(axis=tuple(range(1, bad.ndim))))[0])
            when = float(t[k]) if k < len(t) else None
            raise SimulationDiverged(f"non-finite {signal} of {block!r} at t = {when} s (sample {k})",
                                     when, block, signal)


def add_tip_payload(plants, root_context, mass: float, frame_name: str = "tip") -> None:
    """Add a point mass [kg] at the origin of ``frame_name`` (the two-link arm's tip; a URDF arm's end
    effector) of each (true) arm plant, in the running context (the controllers are not told: a payload
    change mid-run; ``systems.payload.add_point_mass``)."""
    for plant in plants:
        add_point_mass(plant, plant.GetMyMutableContextFromRoot(root_context), frame_name, mass)

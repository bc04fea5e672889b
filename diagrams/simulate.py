"""Run diagrams, collect logs into arrays, compute the metrics written to metrics.json.

Logs are read from :class:`VectorLogSink` s publishing at period T: the sample at t = kT is taken
before the discrete updates at kT, i.e. it shows x(k), fe(k), Lbar(k) of the same tick.
"""
from __future__ import annotations

import csv
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, EventStatus

from diagrams.cartesian import CartesianHandles, CartesianLoop, build_cartesian_diagram
from diagrams.config import CartesianConfig, config_to_dict
from systems.qlearning import augmented_weights

AXIS_NAMES = ("x", "y", "z")


# ----------------------------------------------------------------------------------------------
# progress
# ----------------------------------------------------------------------------------------------
class Progress:
    """Reports simulated time / total and an ETA on stderr, at most every ``interval`` wall seconds."""

    def __init__(self, total: float, label: str = "simulate", quiet: bool = False, interval: float = 2.0,
                 stream=None):
        self.total, self.label, self.quiet, self.interval = float(total), label, quiet, interval
        self.stream = stream if stream is not None else sys.stderr
        self._start = time.perf_counter()
        self._last = -np.inf

    def __call__(self, simulated: float, force: bool = False) -> None:
        if self.quiet:
            return
        now = time.perf_counter()
        if not force and now - self._last < self.interval:
            return
        self._last = now
        elapsed = now - self._start
        fraction = min(max(simulated / self.total, 0.0), 1.0) if self.total > 0 else 1.0
        eta = elapsed * (1.0 - fraction) / fraction if fraction > 0 else float("nan")
        print(f"[{self.label}] {simulated:8.1f} / {self.total:.1f} s simulated ({100 * fraction:5.1f} %), "
              f"wall {elapsed:6.1f} s, ETA {eta:6.1f} s", file=self.stream, flush=True)


class SimulationDiverged(RuntimeError):
    """The run stopped instead of returning NaNs: a state went non-finite, a plant's joint speed
    left any physical range, or the run exceeded its wall-time budget. ``time`` [s], ``block`` and
    ``signal`` say where (``None`` when unknown)."""

    def __init__(self, message: str, time: float | None = None, block: str | None = None,
                 signal: str | None = None):
        super().__init__(message)
        self.time, self.block, self.signal = time, block, signal


_TAG = "divergence:"
_MONITORS: dict[int, "DivergenceMonitor"] = {}   # id(simulator) -> its monitor (pybind objects take no attributes)


class DivergenceMonitor:
    """Simulator monitor: stops the run with a clear error (time, block, signal) as soon as

    - a continuous state (the plants) goes non-finite, or a plant's joint speed exceeds
      ``max_joint_speed`` [rad/s] (an exploding arm would otherwise make the error-controlled
      integrator crawl: a hang rather than an error);
    - every ``discrete_every`` steps, a discrete state goes non-finite;
    - the wall time since the first step exceeds ``max_wall_s`` (if given).

    Blocks raise their own errors for what only they can judge: the learner's H_uu staying <= 0
    (``LearnerDivergedError``), the reference leaving the workspace (``UnreachableError``).
    ``advance`` turns the monitor's failure into :class:`SimulationDiverged`.
    """

    def __init__(self, diagram: Diagram, discrete_every: int = 10, max_joint_speed: float | None = None,
                 max_wall_s: float | None = None):
        self.diagram = diagram
        self.discrete_every = int(discrete_every)
        self.max_joint_speed = None if max_joint_speed is None else float(max_joint_speed)
        self.max_wall_s = None if max_wall_s is None else float(max_wall_s)
        self._count = 0
        self._start: float | None = None
        self.failure: tuple[float, str, str] | None = None   # (time, block, signal) of the stop
        # where each plant's velocities sit in the root continuous state (found by writing 0..N-1
        # into a root context and reading the subsystems back), so a step reads one vector
        root = diagram.CreateDefaultContext()
        root.get_mutable_continuous_state_vector().SetFromVector(np.arange(root.num_continuous_states(), dtype=float))
        self._speeds: list[tuple[str, list[int]]] = []
        for system in diagram.GetSystems():
            slots = [int(v) for v in system.GetMyContextFromRoot(root).get_continuous_state_vector().CopyToVector()]
            if slots:
                self._speeds.append((system.get_name(), slots[len(slots) // 2:] if hasattr(system, "num_velocities")
                                     else slots))
        self._speed_list = [i for _, slots in self._speeds for i in slots]

    def _culprit(self, root) -> tuple[str, str]:
        for system in self.diagram.GetSystems():
            context = system.GetMyContextFromRoot(root)
            if context.num_continuous_states():
                x = context.get_continuous_state_vector().CopyToVector()
                if not np.all(np.isfinite(x)):
                    return system.get_name(), f"continuous state {np.flatnonzero(~np.isfinite(x)).tolist()}"
            for group in range(context.num_discrete_state_groups()):
                x = context.get_discrete_state(group).value()
                if not np.all(np.isfinite(x)):
                    return system.get_name(), (f"discrete state group {group} "
                                               f"{np.flatnonzero(~np.isfinite(x)).tolist()}")
        return "unknown", "unknown state"

    def _too_fast(self, values: list[float]) -> tuple[str, str] | None:
        """The first plant whose joint speed (in the root continuous state ``values``) is beyond the limit."""
        limit = self.max_joint_speed
        if all(-limit <= values[i] <= limit for i in self._speed_list):
            return None
        for name, slots in self._speeds:
            v = [values[i] for i in slots]
            index = max(range(len(v)), key=lambda j: abs(v[j]))
            if abs(v[index]) > limit:
                return name, (f"joint speed v[{index}] = {v[index]:.4g} rad/s beyond "
                              f"max_joint_speed = {limit:g} rad/s")
        return None

    def _fail(self, root, block: str, signal: str, what: str):
        t = root.get_time()
        self.failure = (t, block, signal)
        return EventStatus.Failed(self.diagram, f"{_TAG} {what} at t = {t:.4f} s in block {block!r}: {signal}")

    def __call__(self, root):
        if self._start is None:
            self._start = time.perf_counter()
        self._count += 1
        x = root.get_continuous_state_vector().CopyToVector()
        values = x.tolist()
        finite = math.isfinite(sum(values)) or bool(np.all(np.isfinite(x)))   # finite sum: the cheap path
        if finite and self._count % self.discrete_every == 0:
            discrete = root.get_discrete_state()
            vectors = [discrete.get_vector(i).value() for i in range(discrete.num_groups())]
            finite = (math.isfinite(sum(float(v.sum()) for v in vectors))
                      or all(np.all(np.isfinite(v)) for v in vectors))
        if not finite:
            block, signal = self._culprit(root)
            return self._fail(root, block, signal, "non-finite state")
        if self.max_joint_speed is not None:
            fast = self._too_fast(values)
            if fast is not None:
                return self._fail(root, fast[0], fast[1], "state out of range")
        if self.max_wall_s is not None and time.perf_counter() - self._start > self.max_wall_s:
            return self._fail(root, "simulator", f"wall time {time.perf_counter() - self._start:.1f} s",
                              f"wall-time budget max_wall_s = {self.max_wall_s:g} s exceeded")
        return EventStatus.Succeeded()


def _monitor(diagram: Diagram, config=None) -> DivergenceMonitor:
    if config is None:
        return DivergenceMonitor(diagram)
    return DivergenceMonitor(diagram, max_joint_speed=getattr(config, "max_joint_speed", None),
                             max_wall_s=getattr(config, "max_wall_s", None))


def advance(simulator: Simulator, duration: float, progress: Progress | None = None,
            events: list[tuple[float, Callable]] | None = None, chunk: float | None = None) -> float:
    """AdvanceTo ``duration`` in chunks (for progress), calling each ``(time, callback(context))`` of
    ``events`` when the simulation reaches that time; returns the wall time [s]. A failure of the
    :class:`DivergenceMonitor` is raised as :class:`SimulationDiverged`."""
    pending = sorted(events or [], key=lambda item: item[0])
    chunk = chunk if chunk is not None else max(duration / 50.0, 0.5)
    start = time.perf_counter()
    t = simulator.get_context().get_time()
    try:
        while t < duration - 1e-12:
            target = min(t + chunk, duration)
            if pending and pending[0][0] < target:
                target = max(pending[0][0], t)
            simulator.AdvanceTo(target)
            t = target
            while pending and pending[0][0] <= t + 1e-12:
                pending.pop(0)[1](simulator.get_mutable_context())
            if progress is not None:
                progress(t)
    except RuntimeError as error:
        text = str(error)
        if _TAG in text or "non-finite" in text:
            monitor = _MONITORS.get(id(simulator))
            where = monitor.failure if monitor is not None and monitor.failure else (None, None, None)
            message = text[text.index(_TAG) + len(_TAG):].strip() if _TAG in text else text
            message = (message.splitlines()[0] if message else text).strip().rstrip('"').rstrip("'").strip()
            raise SimulationDiverged(message, *where) from error
        raise
    if progress is not None:
        progress(duration, force=True)
    return time.perf_counter() - start


def attach_monitor(simulator: Simulator, diagram: Diagram, config=None) -> DivergenceMonitor:
    """Set a :class:`DivergenceMonitor` (limits from ``config``) on ``simulator``."""
    monitor = _monitor(diagram, config)
    simulator.set_monitor(monitor)
    if len(_MONITORS) > 64:
        _MONITORS.clear()
    _MONITORS[id(simulator)] = monitor
    return monitor


def simulate(diagram: Diagram, duration: float, progress: Progress | None = None,
             chunk: float | None = None, context_setup: Callable | None = None,
             monitor=True) -> tuple[Simulator, float]:
    """Simulate ``diagram`` from its default context to ``duration`` [s]; returns (simulator, wall s).
    ``monitor``: True (default limits), a ScenarioConfig (its ``max_joint_speed``, ``max_wall_s``) or
    False."""
    simulator = Simulator(diagram)
    if context_setup is not None:
        context_setup(simulator.get_mutable_context())
    if monitor:
        attach_monitor(simulator, diagram, monitor if not isinstance(monitor, bool) else None)
    simulator.Initialize()
    return simulator, advance(simulator, duration, progress, chunk=chunk)


def _log(sink, context) -> tuple[np.ndarray, np.ndarray]:
    log = sink.FindLog(context)
    return log.sample_times(), log.data()


# ----------------------------------------------------------------------------------------------
# Cartesian results and metrics
# ----------------------------------------------------------------------------------------------
@dataclass
class LoopLog:
    """Per-sample arrays of one Cartesian loop (rows = samples k = 0..N-1)."""

    position: np.ndarray      # (N, n_axes) x(k) [m]
    force: np.ndarray         # (N, n_axes) fe(k) [N]
    gain: np.ndarray          # (N, n_axes, 1+m) Lbar(k)
    cost_to_go: np.ndarray    # (N, n_axes)
    Ce: np.ndarray            # (N, n_axes)
    Ke: np.ndarray            # (N, n_axes)


@dataclass
class CartesianResult:
    config: CartesianConfig
    t: np.ndarray
    sigma: np.ndarray          # (N, n_axes, m)
    learned: LoopLog
    lqr: LoopLog | None
    wall_s: float
    metrics: dict = field(default_factory=dict)


def read_loop(loop: CartesianLoop, context, n_axes: int, eta_size: int, n: int) -> LoopLog:
    root = context
    _, x = _log(loop.position_log, root)
    _, fe = _log(loop.force_log, root)
    _, L = _log(loop.gain_log, root)
    _, V = _log(loop.cost_to_go_log, root)
    _, params = _log(loop.parameters_log, root)
    return LoopLog(position=x.T[:n], force=fe.T[:n], gain=L.T[:n].reshape(-1, n_axes, eta_size),
                   cost_to_go=V.T[:n], Ce=params.T[:n, :n_axes], Ke=params.T[:n, n_axes:])


def stage_costs(log: LoopLog, sigma: np.ndarray, S: float, R: float, Ud: np.ndarray) -> np.ndarray:
    """r(k) = eta' Sbar eta + fe' R fe per sample and axis (eq. 15, 17)."""
    Sbar, Rbar = augmented_weights(S, R, Ud)
    eta = np.concatenate([log.position[:, :, None], sigma], axis=2)      # (N, n_axes, 1+m)
    quad = np.einsum("kai,ij,kaj->ka", eta, Sbar, eta)
    return quad + float(np.squeeze(Rbar)) * log.force ** 2


def evaluation_window(config: CartesianConfig, n: int) -> slice:
    """The second environment period for a sinusoid profile long enough, else the second half."""
    env = config.environment
    if env.kind == "sinusoid" and env.Ce_rate > 0:
        period = int(round(2.0 * np.pi / env.Ce_rate))
        if n >= 2 * period:
            return slice(period, 2 * period)
    return slice(n // 2, n)


def steps_to_within(error: np.ndarray, tolerance: float = 0.01, hold: int = 100) -> int | None:
    """First sample after which ``error`` stays below ``tolerance`` for ``hold`` samples."""
    below = error < tolerance
    run = 0
    for k in range(len(below)):
        run = run + 1 if below[k] else 0
        if run >= hold:
            return k - hold + 1
    return None


def cartesian_metrics(result: CartesianResult) -> dict:
    config = result.config
    n = len(result.t)
    window = evaluation_window(config, n)
    first_second = int(round(1.0 / config.T))
    Ud = config.exosystem.Ud_matrix
    learned_cost = stage_costs(result.learned, result.sigma, config.learner.S, config.learner.R, Ud)
    metrics = {}
    for axis in range(result.learned.position.shape[1]):
        name = AXIS_NAMES[axis]
        x = result.learned.position[:, axis]
        steps = np.abs(np.diff(x))
        entry = {"max_reference_step_m": float(np.max(steps[first_second:])) if n > first_second + 1 else None,
                 "max_reference_step_all_m": float(np.max(steps)) if n > 1 else None,
                 "x_final_m": float(x[-1]),
                 "force_rms_N": float(np.sqrt(np.mean(result.learned.force[:, axis] ** 2)))}
        if result.lqr is not None:
            L = result.learned.gain[:, axis, :]
            L_star = result.lqr.gain[:, axis, :]
            error = np.linalg.norm(L - L_star, axis=1) / np.linalg.norm(L_star, axis=1)
            lqr_cost = stage_costs(result.lqr, result.sigma, config.learner.S, config.learner.R, Ud)
            entry.update({
                "gain_rel_error_median": float(np.median(error[window])),
                "gain_rel_error_max": float(np.max(error[window])),
                "gain_rel_error_final": float(error[-1]),
                "evaluation_window_samples": [int(window.start), int(window.stop)],
                "steps_to_1pct": steps_to_within(error, 0.01, 100),
                "cost_ratio_vs_lqr": float(np.sum(learned_cost[:, axis]) / np.sum(lqr_cost[:, axis])),
            })
        metrics[name] = entry
    return metrics


def gain_relative_error(result: CartesianResult) -> np.ndarray:
    """(N, n_axes) |Lbar - Lbar_lqr| / |Lbar_lqr| per sample."""
    L, L_star = result.learned.gain, result.lqr.gain
    return np.linalg.norm(L - L_star, axis=2) / np.linalg.norm(L_star, axis=2)


def run_cartesian(config: CartesianConfig | None = None, include_lqr: bool = True, quiet: bool = True
                  ) -> CartesianResult:
    """Build and simulate the Cartesian diagram for ``config.duration``; return logs and metrics."""
    config = config if config is not None else CartesianConfig()
    diagram, handles = build_cartesian_diagram(config, include_lqr)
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


def _write_table(path: str | Path, header: list[str], columns: list[np.ndarray]) -> None:
    """One CSV of column blocks (each (N,) x k) stacked side by side, 10 significant digits."""
    table = np.hstack(columns)
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for row in table:
            writer.writerow([f"{v:.10g}" for v in row])


def write_cartesian_csv(result: CartesianResult, path: str | Path) -> None:
    """One row per sample with the columns listed in the README."""
    n_axes = result.learned.position.shape[1]
    eta_size = result.learned.gain.shape[2]
    axes = AXIS_NAMES[:n_axes]
    Ud = result.config.exosystem.Ud_matrix[0]
    header = ["t"]
    header += [f"{p}_{a}" for a in axes for p in ("Ce", "Ke")]
    header += [f"x_{a}" for a in axes] + [f"sigma_{a}" for a in axes] + [f"fe_{a}" for a in axes]
    header += [f"L{j + 1}_{a}" for a in axes for j in range(eta_size)]
    if result.lqr is not None:
        header += [f"L{j + 1}_lqr_{a}" for a in axes for j in range(eta_size)]
    header += [f"cost_to_go_{a}" for a in axes]
    columns = [result.t[:, None]]
    columns.append(np.stack([result.learned.Ce, result.learned.Ke], axis=2).reshape(len(result.t), -1))
    columns += [result.learned.position, result.sigma @ Ud, result.learned.force]
    columns.append(result.learned.gain.reshape(len(result.t), -1))
    if result.lqr is not None:
        columns.append(result.lqr.gain.reshape(len(result.t), -1))
    columns.append(result.learned.cost_to_go)
    _write_table(path, header, columns)


def write_metrics(path: str | Path, config, sections: dict) -> None:
    """metrics.json = {"config": every effective parameter, **sections}."""
    settings = config_to_dict(config)
    learner = settings.get("learner")
    if isinstance(learner, dict) and "gamma" in learner:
        settings["gamma"] = learner["gamma"]  # the discount, also at the top level for quick reading
    data = {"config": settings, **sections}
    with open(path, "w", encoding="utf-8") as handle:
        json.dump(data, handle, indent=2, default=float)


# ----------------------------------------------------------------------------------------------
# Joint-space results, lumped disturbance, metrics
# ----------------------------------------------------------------------------------------------
@dataclass
class JointLog:
    """Per-sample arrays of one joint-space loop (rows = samples k)."""

    q: np.ndarray                 # (N, n) joint angles [rad]
    v: np.ndarray                 # (N, n) joint velocities [rad/s]
    torque: np.ndarray            # (N, n) actuator torque tau(k) [N m]
    disturbance_estimate: np.ndarray   # (N, 2n) F_hat(k)
    saturation: np.ndarray        # (N, n) 0/1
    interaction: np.ndarray       # (N, n) J^T fe [N m]


@dataclass
class FullResult:
    config: object
    cartesian: CartesianResult
    reference: np.ndarray         # (N, 2n) q_bar_r(k)
    loops: dict
    design: object
    model: object
    wall_s: float
    calibration: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)


def _held(sink, context, n_samples: int) -> np.ndarray:
    """Rows k = 0..n-1 of a controller's held output: the value computed at sample k.

    A logger publishing at kT sees the held state *before* the update at kT, i.e. the value of
    sample k-1; the value of sample k is logged at (k+1)T. The last sample (computed at the final
    time, never applied) is repeated from the one before when the run ends exactly at it.
    """
    data = _log(sink, context)[1].T
    shifted = data[1:n_samples + 1]
    if len(shifted) < n_samples:
        shifted = np.vstack([shifted, np.repeat(shifted[-1:], n_samples - len(shifted), axis=0)])
    return shifted


def read_joint_loop(loop, context, n_samples: int) -> JointLog:
    _, x = _log(loop.state_log, context)
    n = x.shape[0] // 2
    x = x.T[:n_samples]
    return JointLog(q=x[:, :n], v=x[:, n:], torque=_held(loop.torque_log, context, n_samples),
                    disturbance_estimate=_held(loop.disturbance_estimate_log, context, n_samples),
                    saturation=_held(loop.saturation_log, context, n_samples),
                    interaction=_log(loop.interaction_log, context)[1].T[:n_samples])


def lumped_disturbance(log: JointLog, model) -> tuple[np.ndarray, np.ndarray]:
    """F(k) of eq. (46)-(47) measured on a run, and its matched part w(k) = pinv(Gamma) F(k).

    ``q_bar(k+1) = Phi q_bar(k) + Gamma u(k) - Gamma tau_e(k) + F(k)`` with u = tau - G_hat(q) and
    the paper's tau_e = -interaction (docs/theory.md §6), so ``F = q_bar(k+1) - Phi q_bar - Gamma (u + interaction)``.
    The interaction torque of sample k is the one logged at kT (it varies slightly with q inside the
    period; that variation is part of F too).
    """
    q_bar = np.hstack([log.q, log.v])
    G_hat = np.array([model.gravity_torque(q) for q in log.q])
    u = log.torque - G_hat
    # the last row's torque is a repeat (see _held), so the last transition is left out
    F = q_bar[1:-1] - q_bar[:-2] @ model.Phi.T - (u[:-2] + log.interaction[:-2]) @ model.Gamma.T
    w = F @ np.linalg.pinv(model.Gamma).T
    return F, w


def disturbance_bounds(w: np.ndarray) -> dict:
    """wbar = max |w(k)|, dbar = max |w(k+1) - w(k)| (2-norms), measured."""
    steps = np.linalg.norm(np.diff(w, axis=0), axis=1)
    return {"wbar_measured": float(np.max(np.linalg.norm(w, axis=1))),
            "dbar_measured": float(np.max(steps)) if len(steps) else 0.0,
            "dbar_measured_after_1s": float(np.max(steps[100:])) if len(steps) > 100 else None}


def joint_metrics(result: FullResult) -> dict:
    config = result.config
    after = int(round(5.0 / config.T))
    n = result.reference.shape[1] // 2
    q_r = result.reference[:, :n]
    metrics: dict = {"rms_error_after_5s": {}, "max_error_after_5s": {}, "saturation_fraction": {},
                     "max_torque_Nm": {}}
    for name, log in result.loops.items():
        error = np.linalg.norm(log.q - q_r, axis=1)
        tail = error[after:]
        metrics["rms_error_after_5s"][name] = float(np.sqrt(np.mean(tail ** 2))) if len(tail) else None
        metrics["max_error_after_5s"][name] = float(np.max(tail)) if len(tail) else None
        metrics["saturation_fraction"][name] = float(np.mean(np.any(log.saturation > 0.5, axis=1)))
        metrics["max_torque_Nm"][name] = float(np.max(np.abs(log.torque)))
        if not np.all(np.isfinite(log.q)):
            raise SimulationDiverged(f"joint loop {name!r} produced non-finite joint angles", None,
                                     f"plant_{name}", "state")
    metrics["certified_bound"] = None             # no design (PD only) or printed gains: nothing certified
    if result.design is not None and getattr(result.design, "bound", None) is not None:
        metrics["certified_bound"] = float(result.design.bound)
        if "dob" in result.loops and metrics["max_error_after_5s"]["dob"] is not None:
            metrics["dob_inside_certified_bound_after_5s"] = bool(
                metrics["max_error_after_5s"]["dob"] <= result.design.bound)
            _, w = lumped_disturbance(result.loops["dob"], result.model)
            metrics["lumped_disturbance"] = disturbance_bounds(w)
    rms = metrics["rms_error_after_5s"]
    if "dob" in rms and "no_dob" in rms and rms["dob"]:
        metrics["rms_ratio_no_dob_over_dob"] = rms["no_dob"] / rms["dob"]
    if "dob" in rms and "pd" in rms and rms["dob"]:
        metrics["rms_ratio_pd_over_dob"] = rms["pd"] / rms["dob"]
    return metrics


def configure_integrator(simulator: Simulator, config) -> None:
    """Error-controlled RK3 with max step T for the continuous plant (docs/theory.md §8)."""
    from pydrake.systems.analysis import ResetIntegratorFromFlags

    integrator = ResetIntegratorFromFlags(simulator, "runge_kutta3", config.T)
    integrator.set_target_accuracy(config.integrator_accuracy)


def run_full_once(config, design, model, controllers=None, include_lqr: bool = True, quiet: bool = True,
                  duration: float | None = None, label: str = "full") -> FullResult:
    """Build the full diagram with a given design and simulate it once."""
    from diagrams.full import CONTROLLERS, build_full_diagram

    controllers = CONTROLLERS if controllers is None else tuple(controllers)
    duration = config.duration if duration is None else float(duration)
    diagram, handles = build_full_diagram(config, design, model, controllers, include_lqr)
    simulator = Simulator(diagram)
    configure_integrator(simulator, config)
    attach_monitor(simulator, diagram, config)
    simulator.Initialize()
    events = []
    faults = config.faults
    if faults.payload_mass > 0 and faults.payload_time is not None and faults.payload_time < duration:
        plants = [loop.plant for loop in handles.loops.values()]
        events.append((faults.payload_time, lambda context: add_tip_payload(plants, context, faults.payload_mass)))
    wall = advance(simulator, duration, Progress(duration, label, quiet), events)
    context = simulator.get_context()
    n_samples = int(round(duration / config.T)) + 1
    cart_config = config if abs(duration - config.duration) < 1e-9 else _with_duration(config, duration)
    cartesian = collect_cartesian(cart_config, handles, context, wall)
    n_samples = min(n_samples, len(cartesian.t))
    loops = {name: read_joint_loop(loop, context, n_samples) for name, loop in handles.loops.items()}
    reference = _log(handles.reference_log, context)[1].T[:n_samples]
    result = FullResult(config=cart_config, cartesian=cartesian, reference=reference, loops=loops, design=design,
                        model=model, wall_s=wall)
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


def add_tip_payload(plants, root_context, mass: float) -> None:
    """Add a point mass [kg] at the tip of each (true) arm plant, in the running context (the
    controllers are not told: a payload change mid-run)."""
    from pydrake.multibody.tree import SpatialInertia

    for plant in plants:
        context = plant.GetMyMutableContextFromRoot(root_context)
        tip = plant.GetFrameByName("tip")
        body = tip.body()
        p_tip = tip.GetFixedPoseInBodyFrame().translation()
        inertia = body.CalcSpatialInertiaInBodyFrame(context)
        point = SpatialInertia.SolidSphereWithMass(mass, 1e-3).Shift(-p_tip)   # about the body origin
        inertia += point
        body.SetSpatialInertiaInBodyFrame(context, inertia)


def _with_duration(config, duration: float):
    import dataclasses

    return dataclasses.replace(config, duration=duration)


def run_full(config, controllers=None, include_lqr: bool = True, quiet: bool = True, max_redesigns: int = 2
             ) -> FullResult:
    """Design the DOB from the scenario's measured lumped disturbance, then run the full diagram.

    Bounds (docs/theory.md §7: they must come from the scenario, not be chosen to fit): unless ``config.dob``
    gives ``wbar`` and ``dbar``, a calibration run with the PD baseline measures w(k) = pinv(Gamma)
    F(k) on the same scenario; the design uses ``margin`` x the measured max |w| and max |w(k+1) -
    w(k)|. After the real run, w is measured again on the DOB loop; if it exceeds the design's
    bounds, the design is redone with the new measurement and the run repeated (at most
    ``max_redesigns`` times). The record of every step is in ``result.calibration``.
    """
    from diagrams.full import design_controller, nominal_model, paper_controller

    dob = config.dob
    if dob.preset == "paper":
        # the paper's printed gains on the real arm: no calibration, no LMI, nothing certified
        gains, model = paper_controller(config)
        result = run_full_once(config, gains, model, controllers, include_lqr, quiet, label="full (paper preset)")
        result.calibration = {"source": "paper_preset", "iterations": [], **gains.summary()}
        result.metrics["certified"] = False
        return result
    model = nominal_model(config)
    calibration: dict = {"iterations": []}
    if dob.wbar is not None and dob.dbar is not None:
        wbar, dbar = dob.wbar, dob.dbar
        calibration["source"] = "config"
    else:
        duration = dob.calibration_duration or config.duration
        pd_run = run_full_once(config, None, model, ("pd",), include_lqr=False, quiet=quiet, duration=duration,
                               label="calibration (PD)")
        _, w = lumped_disturbance(pd_run.loops["pd"], model)
        measured = disturbance_bounds(w)
        wbar = dob.wbar if dob.wbar is not None else max(dob.margin * measured["wbar_measured"], dob.wbar_floor)
        dbar = dob.dbar if dob.dbar is not None else max(dob.margin * measured["dbar_measured"], dob.dbar_floor)
        calibration["source"] = "measured"
        calibration["iterations"].append({"run": "pd_calibration", "duration_s": duration, **measured,
                                          "wbar_design": wbar, "dbar_design": dbar})
    from systems.lmi import LmiInfeasibleError

    previous = None
    for attempt in range(max_redesigns + 1):
        # when the requested bounds are infeasible, back off: geometrically towards the previous
        # feasible bounds on a redesign (the measurement was taken under the previous, too
        # aggressive gains), by 0.9 .. 0.25 on the first design (the margin, a floor or tau_max made
        # it infeasible); bounds given in the config are not moved. Whatever design runs, the run's
        # own measurement decides below whether it is certified; no feasible first design at all is
        # the documented LmiInfeasibleError.
        if calibration["source"] == "config":
            candidates = [(wbar, dbar)]           # the user's bounds are not moved
        elif previous is None:
            candidates = [(wbar * f, dbar * f) for f in (1.0, 0.9, 0.75, 0.5, 0.25)]
        else:
            candidates = [(wbar, dbar)] + [(previous[0] ** (1 - t) * wbar ** t, previous[1] ** (1 - t) * dbar ** t)
                                           for t in (0.5, 0.25)]
        design = None
        for w_try, d_try in candidates:
            try:
                design = design_controller(config, model, w_try, d_try)
            except LmiInfeasibleError as error:
                last_error = error
                continue
            if (w_try, d_try) != (wbar, dbar):
                calibration["iterations"].append({"run": f"backoff_{attempt}", "infeasible_wbar": wbar,
                                                  "infeasible_dbar": dbar, "wbar_design": w_try,
                                                  "dbar_design": d_try})
            wbar, dbar = w_try, d_try
            break
        if design is None:
            if previous is None:
                raise last_error
            # no feasible design for what the last run measured: keep that run (made with the last
            # feasible design); it is reported bounded or not, and uncertified
            calibration["iterations"].append({"run": f"infeasible_{attempt}", "infeasible_wbar": wbar,
                                              "infeasible_dbar": dbar})
            calibration["uncertified_reason"] = (
                f"the LMI is infeasible for the measured bounds wbar = {wbar:.4g}, dbar = {dbar:.4g} N m; "
                f"the run kept the last feasible design (wbar = {previous[0]:.4g}, dbar = {previous[1]:.4g})")
            wbar, dbar = previous
            break
        previous = (wbar, dbar)
        result = run_full_once(config, design, model, controllers, include_lqr, quiet, label="full")
        measured = result.metrics.get("lumped_disturbance", {})
        ok = (not measured or (measured["wbar_measured"] <= wbar and measured["dbar_measured"] <= dbar))
        calibration["iterations"].append({"run": f"dob_{attempt}", **measured, "wbar_design": wbar,
                                          "dbar_design": dbar, "measured_within_design": ok})
        if ok or calibration["source"] == "config" or attempt == max_redesigns:
            break
        wbar = max(wbar, dob.margin * measured["wbar_measured"])
        dbar = max(dbar, dob.margin * measured["dbar_measured"])
    calibration["wbar"], calibration["dbar"] = wbar, dbar
    within = [it["measured_within_design"] for it in calibration["iterations"] if "measured_within_design" in it]
    calibration["measured_within_design"] = bool(within[-1])
    calibration["certified"] = calibration["measured_within_design"]   # the run's own w inside the bounds used
    if not calibration["certified"]:
        # the design's ellipsoid assumed bounds the run exceeded: there is no certificate to be inside
        result.metrics["uncertified_design_bound"] = result.metrics.pop("certified_bound", None)
        result.metrics["certified_bound"] = None
        result.metrics["dob_inside_certified_bound_after_5s"] = False
    result.metrics["certified"] = calibration["certified"]
    result.calibration = calibration
    return result


def write_joint_csv(result: FullResult, path: str | Path) -> None:
    """``t, q1.., qr1.., e1.., tau1.., Fhat1..Fhat2n, sat1..``, then ``e*_nodob``, ``e*_pd``."""
    n = result.reference.shape[1] // 2
    dob = result.loops["dob"]
    idx = range(1, n + 1)
    header = ["t"] + [f"q{j}" for j in idx] + [f"qr{j}" for j in idx] + [f"e{j}" for j in idx]
    header += [f"tau{j}" for j in idx] + [f"Fhat{j}" for j in range(1, 2 * n + 1)] + [f"sat{j}" for j in idx]
    q_r = result.reference[:, :n]
    columns = [result.cartesian.t[:, None], dob.q, q_r, dob.q - q_r, dob.torque, dob.disturbance_estimate,
               dob.saturation]
    for name, suffix in (("no_dob", "nodob"), ("pd", "pd")):
        if name in result.loops:
            header += [f"e{j}_{suffix}" for j in idx]
            columns.append(result.loops[name].q - q_r)
    _write_table(path, header, columns)


def lmi_metrics(design) -> dict:
    """The ``"lmi"`` section of metrics.json, from the design's independent numpy certificate."""
    certificate = design.verify()
    return {"status": "certified", "lam": float(design.lam), "bound": float(design.bound),
            "solve_time_s": float(design.solve_time_s), "solver": design.solver,
            "n_solves": int(design.n_solves), "n_vertices": int(certificate.n_vertices),
            "max_vertex_spectral_radius": float(certificate.max_vertex_spectral_radius),
            "observer_spectral_radius": float(certificate.observer_spectral_radius),
            "max_lmi_eigenvalue": float(certificate.max_lmi_eigenvalue),
            "linear_region_margins_Nm": [float(v) for v in certificate.linear_region_margins],
            "wbar": float(design.wbar), "dbar": float(design.dbar),
            "tau_max": [float(v) for v in np.atleast_1d(design.tau_max)]}

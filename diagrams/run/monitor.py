"""Running a diagram with a divergence guard and labelled progress.

:class:`DivergenceMonitor` is a ``Simulator`` monitor; :class:`Run` owns one simulator together
with its monitor (no global registry: the object that started the run knows its monitor), and
:meth:`Run.advance` turns the monitor's failure into :class:`SimulationDiverged`.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, EventStatus

from diagrams.errors import SimulationDiverged

_TAG = "divergence:"
_SUCCEEDED = EventStatus.Succeeded()


class Progress:
    """Reports simulated time / total and an ETA on stderr, at most every ``interval`` wall seconds.

    ``label`` names the run (e.g. ``"calibration (PD)"``, ``"full scenario"``); it prefixes every line.
    """

    def __init__(self, total: float, label: str = "simulate", quiet: bool = False, interval: float = 2.0,
                 stream=None):
        self.total, self.label, self.quiet, self.interval = float(total), label, quiet, interval
        self.stream = stream if stream is not None else sys.stderr
        self._start = time.perf_counter()
        self._last = -np.inf
        self._last_simulated: str | None = None

    def __call__(self, simulated: float, force: bool = False) -> None:
        # the final forced line, once: compared as printed (the chunks' sum may differ from the
        # duration in the last digits)
        if self.quiet or f"{simulated:8.1f}" == self._last_simulated:
            return
        now = time.perf_counter()
        if not force and now - self._last < self.interval:
            return
        self._last, self._last_simulated = now, f"{simulated:8.1f}"
        elapsed = now - self._start
        fraction = min(max(simulated / self.total, 0.0), 1.0) if self.total > 0 else 1.0
        eta = elapsed * (1.0 - fraction) / fraction if fraction > 0 else float("nan")
        print(f"[{self.label}] {simulated:8.1f} / {self.total:.1f} s simulated ({100 * fraction:5.1f} %), "
              f"wall {elapsed:6.1f} s, ETA {eta:6.1f} s", file=self.stream, flush=True)


class DivergenceMonitor:
    """Simulator monitor: stops the run with a clear error (time, block, signal) when

    - a continuous state (the plants) goes non-finite, or a plant's joint speed exceeds
      ``max_joint_speed`` [rad/s] (an exploding arm would otherwise make the error-controlled
      integrator crawl: a hang rather than an error);
    - a discrete state goes non-finite (checked every ``discrete_every`` steps: reading every
      group of a large diagram costs ~0.3 ms);
    - the wall time since the first step after the last :meth:`reset` exceeds ``max_wall_s``.

    Cost per step: a counter increment; the continuous-state, speed and wall-time checks run every
    ``check_every`` integrator steps (default 10, i.e. a few control samples: a diverging plant is
    caught long before the integrator crawls), the discrete-state check every ``discrete_every``
    (default 100; a non-finite controller state reaches the plant's state within a sample anyway;
    a diagram without continuous state checks it every ``check_every``). The wall-time clock restarts at :meth:`reset` (called by
    :meth:`Run.initialize`) and whenever the simulated time goes backwards (a re-initialised
    context), so a reused simulator does not inherit the previous run's budget.

    Blocks raise their own errors for what only they can judge: the learner's H_uu staying <= 0
    (``LearnerDivergedError``), the reference leaving the workspace (``UnreachableError``).
    """

    def __init__(self, diagram: Diagram, check_every: int = 10, max_joint_speed: float | None = None,
                 max_wall_s: float | None = None, discrete_every: int = 100):
        for name, value in (("check_every", check_every), ("discrete_every", discrete_every)):
            if int(value) != value or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        self.diagram = diagram
        self.check_every, self.discrete_every = int(check_every), int(discrete_every)
        self.max_joint_speed = None if max_joint_speed is None else float(max_joint_speed)
        self.max_wall_s = None if max_wall_s is None else float(max_wall_s)
        self.failure: tuple[float, str, str] | None = None   # (time, block, signal) of the stop
        if diagram.CreateDefaultContext().num_continuous_states() == 0:
            self.discrete_every = self.check_every     # nothing else to watch: check the discrete state each time
        self._speeds = self._velocity_slots(diagram)
        self._speed_index = np.array([i for _, slots in self._speeds for i in slots], dtype=int)
        self.reset()

    @staticmethod
    def _velocity_slots(diagram: Diagram) -> list[tuple[str, list[int]]]:
        """Where each plant's velocities sit in the root continuous state (found by writing
        0..N-1 into a root context and reading the subsystems back). Only plants (systems with
        ``num_velocities``): another block's continuous state (a force sensor's or the joint-torque
        estimate's integral of force [N s]) is no joint speed."""
        root = diagram.CreateDefaultContext()
        root.get_mutable_continuous_state_vector().SetFromVector(np.arange(root.num_continuous_states(), dtype=float))
        speeds = []
        for system in diagram.GetSystems():
            slots = [int(v) for v in system.GetMyContextFromRoot(root).get_continuous_state_vector().CopyToVector()]
            if slots and hasattr(system, "num_velocities"):
                speeds.append((system.get_name(), slots[len(slots) // 2:]))
        return speeds

    def reset(self) -> None:
        """Forget the step count, the wall-time start and any failure (a fresh run)."""
        self._count = 0
        self._start: float | None = None
        self._last_time = -math.inf
        self.failure = None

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

    def _too_fast(self, x: np.ndarray) -> tuple[str, str] | None:
        """The first plant whose joint speed (in the root continuous state ``x``) is beyond the limit."""
        limit = self.max_joint_speed
        if not len(self._speed_index) or np.max(np.abs(x[self._speed_index])) <= limit:
            return None
        for name, slots in self._speeds:
            v = x[slots]
            index = int(np.argmax(np.abs(v)))
            if abs(v[index]) > limit:
                return name, (f"joint speed v[{index}] = {v[index]:.4g} rad/s beyond "
                              f"max_joint_speed = {limit:g} rad/s")
        return None

    def _fail(self, root, block: str, signal: str, what: str):
        t = root.get_time()
        self.failure = (t, block, signal)
        return EventStatus.Failed(self.diagram, f"{_TAG} {what} at t = {t:.4f} s in block {block!r}: {signal}")

    def __call__(self, root):
        t = root.get_time()
        if t < self._last_time:          # the context was re-initialised: a new run
            self.reset()
        self._last_time = t
        if self._start is None:
            self._start = time.perf_counter()
        self._count += 1
        if self._count % self.check_every:
            return _SUCCEEDED
        return self.check(root, discrete=self._count % self.discrete_every == 0)

    def check(self, root, discrete: bool = True):
        """The checks on the root context now (the discrete states too if ``discrete``);
        ``EventStatus.Succeeded`` or ``Failed``."""
        x = root.get_continuous_state_vector().CopyToVector()
        vectors = [x]
        if discrete:
            values = root.get_discrete_state()
            vectors += [values.get_vector(i).value() for i in range(values.num_groups())]
        # a finite sum means every entry is finite (the cheap path); an overflowing sum is looked at entry-wise
        finite = math.isfinite(sum(float(v.sum()) for v in vectors)) or all(np.all(np.isfinite(v)) for v in vectors)
        if not finite:
            block, signal = self._culprit(root)
            return self._fail(root, block, signal, "non-finite state")
        if self.max_joint_speed is not None:
            fast = self._too_fast(x)
            if fast is not None:
                return self._fail(root, fast[0], fast[1], "state out of range")
        if self.max_wall_s is not None and self._start is not None:
            wall = time.perf_counter() - self._start
            if wall > self.max_wall_s:
                return self._fail(root, "simulator", f"wall time {wall:.1f} s",
                                  f"wall-time budget max_wall_s = {self.max_wall_s:g} s exceeded")
        return _SUCCEEDED


def monitor_for(diagram: Diagram, config=None) -> DivergenceMonitor:
    """A :class:`DivergenceMonitor` with the limits of ``config`` (``max_joint_speed``,
    ``max_wall_s``; default limits when ``config`` is None)."""
    if config is None:
        return DivergenceMonitor(diagram)
    return DivergenceMonitor(diagram, max_joint_speed=getattr(config, "max_joint_speed", None),
                             max_wall_s=getattr(config, "max_wall_s", None))


@dataclass
class Run:
    """One simulator and the monitor that guards it (``monitor`` None: unguarded)."""

    simulator: Simulator
    monitor: DivergenceMonitor | None = None

    @classmethod
    def create(cls, diagram: Diagram, config=None, monitor: bool = True) -> "Run":
        """A fresh ``Simulator(diagram)`` with (unless ``monitor`` is False) a monitor from ``config``."""
        simulator = Simulator(diagram)
        guard = monitor_for(diagram, config) if monitor else None
        if guard is not None:
            simulator.set_monitor(guard)
        return cls(simulator, guard)

    def initialize(self) -> None:
        """``Simulator.Initialize`` and a fresh monitor state (step count, wall-time clock)."""
        if self.monitor is not None:
            self.monitor.reset()
        self.simulator.Initialize()

    def advance(self, duration: float, progress: Progress | None = None,
                events: list[tuple[float, Callable]] | None = None, chunk: float | None = None) -> float:
        """See :func:`advance`."""
        return advance(self.simulator, duration, progress, events, chunk, monitor=self.monitor)


def _diverged(error: RuntimeError, monitor: DivergenceMonitor | None) -> SimulationDiverged | None:
    """The :class:`SimulationDiverged` for a simulator error caused by a monitor stop or a
    non-finite value, else None."""
    text = str(error)
    if _TAG not in text and "non-finite" not in text:
        return None
    where = monitor.failure if monitor is not None and monitor.failure else (None, None, None)
    message = text[text.index(_TAG) + len(_TAG):].strip() if _TAG in text else text
    message = (message.splitlines()[0] if message else text).strip().rstrip('"').rstrip("'").strip()
    return SimulationDiverged(message, *where)


def advance(simulator: Simulator, duration: float, progress: Progress | None = None,
            events: list[tuple[float, Callable]] | None = None, chunk: float | None = None,
            monitor: DivergenceMonitor | None = None) -> float:
    """AdvanceTo ``duration`` [s] in chunks (for progress), calling each ``(time, callback(context))``
    of ``events`` when the simulation reaches that time; returns the wall time [s]. A stop of the
    simulator's monitor (pass it as ``monitor`` to get its time/block/signal) is raised as
    :class:`SimulationDiverged`."""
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
        diverged = _diverged(error, monitor)
        if diverged is not None:
            raise diverged from error
        raise
    if progress is not None:
        progress(duration, force=True)
    return time.perf_counter() - start


def simulate(diagram: Diagram, duration: float, progress: Progress | None = None,
             chunk: float | None = None, context_setup: Callable | None = None,
             monitor=True) -> tuple[Simulator, float]:
    """Simulate ``diagram`` from its default context to ``duration`` [s]; returns (simulator, wall s).
    ``monitor``: True (default limits), a ScenarioConfig (its ``max_joint_speed``, ``max_wall_s``) or
    False."""
    run = Run.create(diagram, monitor if not isinstance(monitor, bool) else None, monitor=bool(monitor))
    if context_setup is not None:
        context_setup(run.simulator.get_mutable_context())
    run.initialize()
    return run.simulator, run.advance(duration, progress, chunk=chunk)

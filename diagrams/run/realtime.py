"""Real-time pacing and the start check of the real-time scripts (docs/hardware.md).

:func:`pace` runs ``step(k, t)`` at t = k period on a clock (``time.monotonic`` by default; the
tests pass a fake one): it sleeps until each deadline, never catches up by running two ticks at
once, and records how late every tick started. :func:`start_problem` says why the controller refuses
to start (a status it cannot use, or q farther than the tolerance from q0). The two sides that use them:
``diagrams.run.realtime_station``, ``diagrams.run.realtime_controller``; their runs (files, the order of
the steps) ``diagrams.run.realtime_runs``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from drake import lcmt_panda_status

from systems.panda_status import status_problem


@dataclass
class PaceLog:
    """``lateness_s``: per tick, start time minus deadline [s]; ``ticks`` run; ``stopped_early``;
    ``regrids``: ticks after which the grid moved (``pace(catch_up=False)``)."""

    lateness_s: list = field(default_factory=list)
    ticks: int = 0
    stopped_early: bool = False
    regrids: int = 0


def pace(step: Callable[[int, float], bool], period: float, n_ticks: int,
         clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
         catch_up: bool = True) -> PaceLog:
    """Call ``step(k, k period)`` for k = 0..n_ticks-1, each no earlier than ``start + k period`` [s]
    on ``clock``; ``step`` returns False to stop. A late tick runs at once. With ``catch_up`` the next
    keeps its own deadline (no drift: a stall is made up by ticks back to back); without it a tick later
    than one period moves the grid (the stall is not made up: what a simulated robot does, whose time must
    not run faster than the wall clock; ``PaceLog.regrids`` counts it). The lateness is logged as measured."""
    if not period > 0:
        raise ValueError(f"period must be > 0 s, got {period!r}")
    log, start = PaceLog(), clock()
    for k in range(int(n_ticks)):
        deadline = start + k * period
        now = clock()
        if now < deadline:
            sleep(deadline - now)
        late = clock() - deadline
        log.lateness_s.append(late)
        if not catch_up and late > period:
            start += late
            log.regrids += 1
        log.ticks += 1
        if not step(k, k * period):
            log.stopped_early = True
            break
    return log


def start_problem(message: lcmt_panda_status, q0: np.ndarray, tolerance_rad: float) -> str | None:
    """Why the controller must not start on this first status (None: it may)."""
    problem = status_problem(message, len(q0))
    if problem is not None:
        return f"status: {problem}"
    q = np.asarray(message.joint_position, dtype=float)
    distance = float(np.max(np.abs(q - q0)))
    if distance > tolerance_rad:
        joint = int(np.argmax(np.abs(q - q0))) + 1
        return (f"status: measured q is {distance:.4f} rad from the configured q0 at joint {joint} "
                f"(tolerance hardware.q0_tolerance_rad = {tolerance_rad:g} rad)")
    return None

"""Real-time pacing and the start checks of the real-time scripts (docs/hardware.md).

:func:`pace` runs ``step(k, t)`` at t = k period on a clock (``time.monotonic`` by default; the
tests pass a fake one): it sleeps until each deadline, never catches up by running two ticks at
once, and records how late every tick started. :func:`wait_for_status` waits for the first
``lcmt_panda_status`` on a ``DrakeLcm``; :func:`start_problem` says why the controller refuses to
start (a non-finite or mis-sized field, or q farther than the tolerance from q0).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from drake import lcmt_panda_command, lcmt_panda_status
from pydrake.systems.analysis import Simulator

from diagrams.wiring.lcm_controller import build_lcm_controller
from diagrams.wiring.station import build_station
from diagrams.config import ConfigError, ScenarioConfig
from diagrams.run.simulate import configure_integrator
from systems.panda_lcm import COMMAND_CHANNEL, STATUS_CHANNEL, torque_command
from systems.panda_safety import STOP_REASONS, StaleStatusError, status_problem


@dataclass
class PaceLog:
    """``lateness_s``: per tick, start time minus deadline [s]; ``ticks`` run; ``stopped_early``."""

    lateness_s: list = field(default_factory=list)
    ticks: int = 0
    stopped_early: bool = False


def pace(step: Callable[[int, float], bool], period: float, n_ticks: int,
         clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep) -> PaceLog:
    """Call ``step(k, k period)`` for k = 0..n_ticks-1, each no earlier than ``start + k period`` [s]
    on ``clock``; ``step`` returns False to stop. A late tick runs at once, the next keeps its own
    deadline (no drift)."""
    if not period > 0:
        raise ValueError(f"period must be > 0 s, got {period!r}")
    log, start = PaceLog(), clock()
    for k in range(int(n_ticks)):
        deadline = start + k * period
        now = clock()
        if now < deadline:
            sleep(deadline - now)
        log.lateness_s.append(clock() - deadline)
        log.ticks += 1
        if not step(k, k * period):
            log.stopped_early = True
            break
    return log


def wait_for_status(lcm, timeout_s: float, clock: Callable[[], float] = time.monotonic) -> lcmt_panda_status | None:
    """The first ``lcmt_panda_status`` on ``PANDA_STATUS`` within ``timeout_s`` [s] (None: none came)."""
    received = []   # (pydrake's DrakeLcm.Subscribe returns no handle: the callback stays, and is cheap)
    lcm.Subscribe(STATUS_CHANNEL, lambda data: received.append(lcmt_panda_status.decode(data)))
    end = clock() + float(timeout_s)
    while not received and clock() < end:
        lcm.HandleSubscriptions(10)
    return received[0] if received else None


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


def send_zero_command(lcm, n: int, stamp_s: float) -> None:
    """Publish one zero torque command stamped ``stamp_s`` [s] (wall clock) on ``PANDA_COMMAND``."""
    message: lcmt_panda_command = torque_command(np.zeros(n), stamp_s)
    lcm.Publish(COMMAND_CHANNEL, message.encode())


def realtime_station(config: ScenarioConfig, lcm, robot, duration: float, clock=time.monotonic, sleep=time.sleep,
                     wall_clock=time.time) -> PaceLog:
    """The simulated Panda paced at real time for ``duration`` [s]: each tick integrates to t and
    publishes the status (until ``faults.status_stop_at``); the driver's expiry on the wall clock."""
    station = build_station(config, robot, lcm, clock_offset_s=wall_clock())
    simulator = Simulator(station.diagram)
    configure_integrator(simulator, config)
    simulator.Initialize()
    stop_at = config.faults.status_stop_at

    def step(k: int, t: float) -> bool:
        simulator.AdvanceTo(t)
        if stop_at is None or t < stop_at:
            station.publish_status(simulator.get_context())
        return True

    return pace(step, config.T, int(round(duration / config.T)) + 1, clock, sleep)


def realtime_controller(config: ScenarioConfig, lcm, robot, design, model, duration: float, clock=time.monotonic,
                        sleep=time.sleep, wall_clock=time.time) -> PaceLog:
    """The DOB controller paced at real time: waits for the first status
    (``hardware.first_status_timeout_s``), refuses to start on :func:`start_problem` (``ConfigError``:
    one ``error:`` line, exit 2), stamps commands with the wall clock, and sends a zero command when
    it ends, is interrupted or fails; a safety stop raises ``StaleStatusError``."""
    first = wait_for_status(lcm, config.hardware.first_status_timeout_s, clock)
    if first is None:
        raise ConfigError(f"no lcmt_panda_status on {STATUS_CHANNEL} within hardware.first_status_timeout_s = "
                          f"{config.hardware.first_status_timeout_s:g} s", source="--lcm-url")
    problem = start_problem(first, robot.q0, config.hardware.q0_tolerance_rad)
    if problem is not None:
        raise ConfigError(problem, source=STATUS_CHANNEL)
    controller = build_lcm_controller(config, robot, design, model, "dob", lcm, include_lqr=False,
                                      clock_offset_s=wall_clock())
    simulator = Simulator(controller.diagram)
    simulator.Initialize()
    context, stops = simulator.get_context(), []

    def step(k: int, t: float) -> bool:
        simulator.AdvanceTo(t)
        simulator.AdvancePendingEvents()
        controller.publish(context)
        stop = controller.stop(context)
        if stop[0] > 0.5:
            stops.append(stop)
        return not stops

    try:
        log = pace(step, config.T, int(round(duration / config.T)) + 1, clock, sleep)
    finally:
        send_zero_command(lcm, robot.n, wall_clock())
    if stops:
        stop = stops[0]
        raise StaleStatusError(float(stop[1]), STOP_REASONS.get(int(stop[2]), "stop"), float(stop[3]))
    return log

"""The station and the controller over one in-process ``memq://`` bus, advanced in lock-step.

One tick k (t = kT), in this order:

1. the station integrates [(k-1)T, kT) with the command it holds and publishes the status of q(kT),
   v(kT) (unless ``faults.status_stop_at`` <= kT);
2. the controller advances to kT and runs its pending events there: its status subscribers take
   the message, the learner, IK, joint controller and ``CommandSafety`` update; it publishes the
   command of tau(k) (stamped kT) and the held fe(k);
3. the station takes both at the start of its next step, so tau(k) and fe(k) act on [kT, (k+1)T):
   the single diagram's zero-order hold, with no transport delay.

A stop of ``CommandSafety`` (stale or non-finite status) is raised as
``systems.panda_safety.StaleStatusError`` after the station has received the zero command (one
more station step), with the logs so far (``error.lockstep``).

Entry points: :func:`run_lcm_once` (one episode, every controller on its own station),
:func:`lcm_target` (the ``CalibrationTarget`` whose episodes run over LCM), :func:`run_lcm` (the
calibration loop over LCM), :func:`transport_metrics`, :func:`write_station_csv`.
"""
from __future__ import annotations

import csv
import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator

from diagrams.build.lcm_controller import LcmControllerHandles, build_lcm_controller
from diagrams.build.station import StationHandles, build_station
from diagrams.config import ScenarioConfig
from diagrams.results.metrics import FullResult, JointLog, joint_metrics
from diagrams.run.calibration import CalibrationTarget, run_calibrated
from diagrams.run.monitor import Progress
from diagrams.run.simulate import collect_cartesian, configure_integrator, held_rows, run_config
from systems.nominal_model import NominalModel, nominal_model_from_robot
from systems.panda_safety import STOP_REASONS, StaleStatusError
from systems.robot import RobotModel, load_robot

CONTROLLERS = ("dob", "no_dob", "pd")


@dataclass
class StationLog:
    """Per station tick (rows k): ``t`` [s], ``q`` (N, n) [rad], ``v``, ``tau_received`` (N, n) [N m]
    (the latest command at kT, before the command of sample k arrives: the one that acted on
    [(k-1)T, kT)), ``command_age_s`` (N,) (kT - its stamp; nan before the first), ``used`` (N,) 0/1."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau_received: np.ndarray
    command_age_s: np.ndarray
    used: np.ndarray


@dataclass
class Lockstep:
    """One lock-step episode: the two diagrams, their contexts, message counts and stop."""

    station: StationHandles
    controller: LcmControllerHandles
    station_context: object
    controller_context: object
    status_messages: int = 0
    command_messages: int = 0
    max_status_age_s: float = 0.0
    ticks: int = 0
    wall_s: float = 0.0
    tick_wall_s: list = field(default_factory=list)   # the controller's part of each tick [s]

    def station_log(self) -> StationLog:
        """The station's loggers as arrays (module :class:`StationLog`)."""
        t, x = _log(self.station.state_log, self.station_context)
        _, c = _log(self.station.command_log, self.station_context)
        n = self.station.rule.n
        rows = min(len(t), c.shape[1])
        return StationLog(t[:rows], x[:n, :rows].T, x[n:, :rows].T, c[:n, :rows].T, c[n, :rows], c[n + 1, :rows])


def _log(sink, context) -> tuple[np.ndarray, np.ndarray]:
    log = sink.FindLog(context)
    return log.sample_times().copy(), log.data().copy()


def start_lockstep(config: ScenarioConfig, station: StationHandles, controller: LcmControllerHandles) -> Lockstep:
    """Simulators of both diagrams, initialised at t = 0 (the station's status of q(0) published
    first, so the controller's first update reads it)."""
    station_sim = Simulator(station.diagram)
    configure_integrator(station_sim, config)
    station_sim.Initialize()
    controller_sim = Simulator(controller.diagram)
    step = Lockstep(station, controller, station_sim.get_context(), controller_sim.get_context())
    step.simulators = (station_sim, controller_sim)
    station.publish_status(step.station_context)
    step.status_messages += 1
    controller_sim.Initialize()
    return step


def tick(step: Lockstep, t: float, publish_status: bool) -> np.ndarray:
    """Steps 1-2 of the module docstring at time ``t`` [s]; returns the controller's stop vector."""
    station_sim, controller_sim = step.simulators
    if t > step.station_context.get_time():
        station_sim.AdvanceTo(t)
        if publish_status:
            step.station.publish_status(step.station_context)
            step.status_messages += 1
    start = time.perf_counter()
    controller_sim.AdvanceTo(t)
    controller_sim.AdvancePendingEvents()
    step.controller.publish(step.controller_context)
    step.tick_wall_s.append(time.perf_counter() - start)
    step.command_messages += 1
    step.ticks += 1
    stop = step.controller.stop(step.controller_context)
    age = float(stop[3]) if stop[0] > 0.5 else _status_age(step)
    step.max_status_age_s = max(step.max_status_age_s, age)
    return stop


def _status_age(step: Lockstep) -> float:
    """The controller's status age now [s] (its clock minus the arrival of the last new status)."""
    safety = step.controller.safety
    x = safety.GetMyContextFromRoot(step.controller_context).get_discrete_state(0).value()
    return float(step.controller_context.get_time() - x[safety.n + 2])


def run_lockstep(config: ScenarioConfig, station: StationHandles, controller: LcmControllerHandles,
                 duration: float, status_stop_at: float | None = None, progress: Progress | None = None
                 ) -> Lockstep:
    """Ticks k = 0..round(duration / T) (module docstring); raises ``StaleStatusError`` (with
    ``error.lockstep``) on a stop of the controller's safety block."""
    T = float(config.T)
    step = start_lockstep(config, station, controller)
    wall = time.perf_counter()
    for k in range(int(round(duration / T)) + 1):
        t = k * T
        stop = tick(step, t, status_stop_at is None or t < status_stop_at)
        if progress is not None:
            progress(t)
        if stop[0] > 0.5:
            step.simulators[0].AdvanceTo(t + T)   # the station receives the zero command
            step.wall_s = time.perf_counter() - wall
            error = StaleStatusError(float(stop[1]), STOP_REASONS.get(int(stop[2]), "stop"), float(stop[3]))
            error.lockstep = step
            raise error
    step.wall_s = time.perf_counter() - wall
    return step

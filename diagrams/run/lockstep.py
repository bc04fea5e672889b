"""The station and the controller over one in-process ``memq://`` bus, advanced in lock-step.

One tick k (t = kT), in this order:

1. the station integrates [(k-1)T, kT) with the command it holds (the payload of ``faults.payload_*``
   added at the first tick at or after its time) and publishes the status of q(kT), v(kT) (the status
   faults of ``diagrams.run.status_gate.StatusFaults``: none, NaN in q or 6 joints from their times on);
2. the ``StatusGate`` takes the status from the bus, checks it and forwards it to the controller's own
   bus, or refuses it: the runner then requests the stop ``BAD_STATUS`` before the controller's update;
3. the controller advances to kT and runs its pending events there: its status subscribers take
   the message, the learner, IK, joint controller and ``CommandSafety`` update; it publishes the
   command of tau(k) (stamped kT, the lock-step's clock) and the held fe(k) while ``CommandSafety``'s
   ``publish`` is 1;
4. the station takes both at the start of its next step, so tau(k) and fe(k) act on [kT, (k+1)T):
   the single diagram's zero-order hold, with no transport delay.

A stop of ``CommandSafety`` (``systems.panda_stops``: stale or refused status, joint limit, non-finite
torque, the contact sign check) makes the controller send the driver's hold for ``hardware.stop_hold_s``
and then fall silent; the station runs on to the end of the episode (its driver's expiry hold, the true
arm's gravity, takes over), and the error is raised then with the logs (``error.lockstep``).

Entry points: :func:`run_lcm_once` (one episode, every controller on its own station),
:func:`lcm_target` (the ``CalibrationTarget`` whose episodes run over LCM; the one runner
``diagrams.run.scenario.run_scenario(..., transport="lcm")`` calibrates and certifies with it),
:func:`transport_metrics`, :func:`write_lcm_stop`. Contact mode: ``diagrams.run.lockstep_contact``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator

from diagrams.wiring.lcm_contact_controller import build_lcm_contact_controller
from diagrams.wiring.lcm_controller import LcmControllerHandles, build_lcm_controller
from diagrams.wiring.station import StationHandles, build_station
from diagrams.config import ScenarioConfig
from diagrams.results.metrics import FullResult, JointLog, joint_metrics
from diagrams.results.transport import StationLog, external_torque_check, hold_metrics, write_station_csv
from diagrams.results.writers import write_metrics
from diagrams.run.calibration import CalibrationTarget
from diagrams.run.monitor import Progress, Run, advance
from diagrams.run.status_gate import StatusFaults, StatusGate
from diagrams.wiring.robot import pd_gains as robot_pd_gains
from diagrams.run.robot_run import design_robot_controller
from diagrams.run.simulate import collect_cartesian, configure_integrator, held_rows, run_config
from systems.nominal_model import NominalModel
from systems.panda_stops import BAD_STATUS, FORCE_SIGN, JOINT_LIMIT, STALE_STATUS, SafetyStop, stop_error
from systems.robot import RobotModel

CONTROLLERS = ("dob", "no_dob", "pd")


@dataclass
class Lockstep:
    """One lock-step episode: the two diagrams, their contexts, the gate, message counts and stop."""

    station: StationHandles
    controller: LcmControllerHandles
    station_context: object
    controller_context: object
    gate: StatusGate | None = None
    status_messages: int = 0
    command_messages: int = 0
    max_status_age_s: float = 0.0
    ticks: int = 0
    wall_s: float = 0.0
    tick_wall_s: list = field(default_factory=list)   # the controller's part of each tick [s], wall clock
    tick_cpu_s: list = field(default_factory=list)    # the same, CPU time of this process [s]
    simulators: tuple = ()                             # (station, controller) Simulators
    station_monitor: object = None                     # the station's DivergenceMonitor
    payload_applied: bool = False
    stop: SafetyStop | None = None                     # the controller's stop, once it stopped
    controller_done: bool = False                      # it stopped and finished its hold

    def station_log(self) -> StationLog:
        """The station's loggers as arrays (``diagrams.results.transport.StationLog``)."""
        return read_station_log(self.station, self.station_context)


def _log(sink, context) -> tuple[np.ndarray, np.ndarray]:
    log = sink.FindLog(context)
    return log.sample_times().copy(), log.data().copy()


def read_station_log(station: StationHandles, context) -> StationLog:
    """The loggers of ``station`` in its root ``context`` as a ``StationLog``."""
    t, x = _log(station.state_log, context)
    _, c = _log(station.command_log, context)
    _, e = _log(station.external_torque_log, context)
    n = station.rule.n
    rows = min(len(t), c.shape[1], e.shape[1])
    return StationLog(t[:rows], x[:n, :rows].T, x[n:, :rows].T, c[:n, :rows].T, c[n, :rows], c[n + 1, :rows],
                      e[:, :rows].T, c[n + 2, :rows])


def start_lockstep(config: ScenarioConfig, station: StationHandles, controller: LcmControllerHandles,
                   faults: StatusFaults | None = None) -> Lockstep:
    """Simulators of both diagrams, initialised at t = 0 (the station's status of q(0) published
    first and passed through the gate, so the controller's first update reads it)."""
    run = Run.create(station.diagram, config)   # the single diagram's divergence monitor, on the plant
    configure_integrator(run.simulator, config)
    run.initialize()
    station_sim = run.simulator
    controller_sim = Simulator(controller.diagram)
    gate = StatusGate(station.lcm, controller.status_lcm, station.rule.n)
    step = Lockstep(station, controller, station_sim.get_context(), controller_sim.get_context(), gate,
                    simulators=(station_sim, controller_sim), station_monitor=run.monitor)
    _publish_status(step, 0.0, faults)
    gate.pump()
    if gate.problem is not None:
        controller.request_stop(step.controller_context, BAD_STATUS)
    controller.take_status(step.controller_context)   # the controller's t = 0 logs see q(0), not an empty status
    controller_sim.Initialize()
    return step


def _publish_status(step: Lockstep, t: float, faults: StatusFaults | None) -> None:
    fault = None if faults is None else faults.at(t)
    if fault != "stop":
        step.station.publish_status(step.station_context, fault)
        step.status_messages += 1


def advance_station(step: Lockstep, t: float, faults: StatusFaults | None) -> None:
    """Step 1 of the module docstring: the station to ``t`` [s] (the payload added first when due), then
    its status. The station runs under the single diagram's ``DivergenceMonitor`` (``max_joint_speed``,
    ``max_wall_s``): a stop is raised as ``SimulationDiverged``."""
    station_sim = step.simulators[0]
    now = step.station_context.get_time()
    if not t > now:
        return
    payload = step.station.payload
    if payload is not None and not step.payload_applied and now >= payload[1] - 1e-9:
        step.station.apply_payload(step.station_context)
        step.payload_applied = True
    advance(station_sim, t, monitor=step.station_monitor)   # a monitor stop: SimulationDiverged
    _publish_status(step, t, faults)


def tick(step: Lockstep, t: float, faults: StatusFaults | None = None) -> np.ndarray:
    """Steps 1-3 of the module docstring at time ``t`` [s]; returns the controller's stop vector."""
    controller_sim = step.simulators[1]
    advance_station(step, t, faults)
    start, cpu = time.perf_counter(), time.process_time()
    step.gate.pump()
    if step.gate.problem is not None:
        step.controller.request_stop(step.controller_context, BAD_STATUS)
    controller_sim.AdvanceTo(t)
    controller_sim.AdvancePendingEvents()
    step.command_messages += int(step.controller.publish(step.controller_context))
    step.tick_wall_s.append(time.perf_counter() - start)
    step.tick_cpu_s.append(time.process_time() - cpu)
    step.ticks += 1
    stop = step.controller.stop(step.controller_context)
    age = float(stop[3]) if stop[0] > 0.5 else _status_age(step)
    step.max_status_age_s = max(step.max_status_age_s, age)
    return stop


def _status_age(step: Lockstep) -> float:
    """The controller's status age now [s] (its clock minus the arrival of the last new status)."""
    safety = step.controller.safety
    return safety.status_age(safety.GetMyContextFromRoot(step.controller_context))


def stop_detail(step_controller: LcmControllerHandles, root_context, stop: np.ndarray, gate: StatusGate | None,
                timeout_s: float) -> str:
    """What exactly stopped the controller (``stop`` as ``LcmControllerHandles.stop``): the refused
    status's field, the joint and its limit, the force check's slopes, the status age."""
    code = int(stop[2])
    if code == BAD_STATUS and gate is not None and gate.problem is not None:
        return gate.problem
    if code == JOINT_LIMIT:
        return step_controller.safety.limit_text(stop)
    if code == FORCE_SIGN and step_controller.contact is not None:
        check = step_controller.contact.sign_check
        return check.problem(check.GetMyContextFromRoot(root_context)) or ""
    if code == STALE_STATUS:
        return f"no new status for {float(stop[3]):.3f} s > hardware.status_timeout_s = {timeout_s:g} s"
    return ""


def controller_stop(step: Lockstep, stop: np.ndarray, timeout_s: float) -> SafetyStop:
    """The documented error of the controller's ``stop`` vector (``systems.panda_stops.stop_error``)."""
    detail = stop_detail(step.controller, step.controller_context, stop, step.gate, timeout_s)
    return stop_error(int(stop[2]), float(stop[1]), float(stop[3]), detail)


def run_lockstep(config: ScenarioConfig, station: StationHandles, controller: LcmControllerHandles,
                 duration: float, faults: StatusFaults | None = None, progress: Progress | None = None
                 ) -> Lockstep:
    """Ticks k = 0..round(duration / T) (module docstring); on a stop of the controller's safety block
    the controller holds, falls silent, the station runs on to ``duration``, then the error
    (``systems.panda_stops.SafetyStop``, with ``error.lockstep``) is raised."""
    T = float(config.T)
    step = start_lockstep(config, station, controller, faults)
    wall = time.perf_counter()
    for k in range(int(round(duration / T)) + 1):
        t = k * T
        if step.controller_done:
            advance_station(step, t, faults)
        else:
            stop = tick(step, t, faults)
            if stop[0] > 0.5 and step.stop is None:
                step.stop = controller_stop(step, stop, config.hardware.status_timeout_s)
            if step.stop is not None and not step.controller.publishing(step.controller_context):
                step.controller_done = True
                step.gate.close()
        if progress is not None:
            progress(t)
    step.wall_s = time.perf_counter() - wall
    if step.stop is not None:
        step.stop.lockstep = step
        raise step.stop
    return step


def lcm_episode(config: ScenarioConfig, robot: RobotModel, design, model: NominalModel, name: str,
                duration: float, include_lqr: bool, faults: StatusFaults | None, quiet: bool, label: str,
                pd_gains=None, mode: str = "paper", safety_limits=None, exploration=None) -> Lockstep:
    """One lock-step episode of joint controller ``name`` on a fresh station and ``memq://`` bus
    (``mode``: ``"paper"``, or ``"contact"``: the medium on the station, ``include_lqr`` unused;
    ``faults``: the station's status faults; ``safety_limits``: the contact controller's ``CommandSafety``
    (effort, rate), default the robot's; ``exploration``: the oracle twin's controller with that replayed
    e(k), ``build_lcm_contact_controller``)."""
    lcm = DrakeLcm("memq://")
    station = build_station(config, robot, lcm, mode=mode)
    if mode == "contact":
        controller = build_lcm_contact_controller(config, robot, design, model, name, lcm, pd_gains,
                                                  safety_limits=safety_limits, exploration=exploration)
    else:
        controller = build_lcm_controller(config, robot, design, model, name, lcm, pd_gains, include_lqr)
    return run_lockstep(config, station, controller, duration, faults,
                        Progress(duration, f"{label} [{name}, lcm]", quiet))


def joint_log(step: Lockstep, n_samples: int) -> JointLog:
    """The ``JointLog`` of an episode: q, v from the station's plant, the controller's held outputs."""
    _, x = _log(step.station.state_log, step.station_context)
    n = x.shape[0] // 2
    x = x.T[:n_samples]
    c, context = step.controller, step.controller_context
    return JointLog(q=x[:, :n], v=x[:, n:], torque=held_rows(c.torque_log, context, n_samples),
                    disturbance_estimate=held_rows(c.disturbance_estimate_log, context, n_samples),
                    saturation=held_rows(c.saturation_log, context, n_samples),
                    interaction=_log(c.interaction_log, context)[1].T[:n_samples])


def _episode_transport(step: Lockstep) -> dict:
    """One episode's numbers of :func:`transport_metrics`."""
    log = step.station_log()
    received = ~np.isnan(log.command_age_s)
    stamps = log.utime[received]
    used_stamps = set(log.utime[received & (log.used > 0.5)].tolist())
    ticks_us, cpu_us = 1e6 * np.asarray(step.tick_wall_s), 1e6 * np.asarray(step.tick_cpu_s)
    used_age = log.command_age_s[received & (log.used > 0.5)]

    def stat(values, how):
        return float(how(values)) if len(values) else None

    section = {"status_messages": int(step.status_messages), "command_messages": int(step.command_messages),
               "max_status_age_s": float(step.max_status_age_s),
               "commands_dropped": int(len(set(stamps.tolist()) - used_stamps)),
               "max_command_age_s": stat(used_age, np.max),
               "status_refused": int(step.gate.refused) if step.gate is not None else 0,
               "controller_tick_us_median": stat(ticks_us, np.median), "controller_tick_us_max": stat(ticks_us, np.max),
               "controller_tick_cpu_us_median": stat(cpu_us, np.median),
               "controller_tick_cpu_us_max": stat(cpu_us, np.max), "wall_s": float(step.wall_s)}
    contact = step.controller.contact
    if contact is not None:   # the published torque against the force the controller read (the driver's sign)
        force = _log(contact.world_force_log, step.controller_context)[1].T
        section["external_torque_check"] = external_torque_check(
            log.tau_external, log.q, force, lambda q: contact.force.kinematics.evaluate(q)[1])
    return section


def transport_metrics(steps: dict) -> dict:
    """``metrics.json["transport"]`` of episodes ``{controller: Lockstep}`` (per controller, and
    the DOB run's numbers at the top): message counts, the largest status age [s] the controller
    saw, the commands the station dropped (a command never used while it was the latest: malformed or
    expired on arrival), the largest age of a command when used, the statuses the gate refused, the
    controller's cost per tick [us]."""
    per = {name: _episode_transport(step) for name, step in steps.items()}
    main = per.get("dob") or next(iter(per.values()))
    return {**{key: main[key] for key in ("status_messages", "command_messages", "max_status_age_s",
                                          "commands_dropped")}, "channel_url": "memq://", "per_controller": per}


class LcmEpisodes:
    """The episodes an LCM target ran, by label: ``{label: {controller: Lockstep}}`` (the last
    certified one is what ``station.csv`` and ``metrics["transport"]`` describe)."""

    def __init__(self):
        self.runs: dict = {}
        self.last: dict = {}


def run_lcm_once(config: ScenarioConfig, robot: RobotModel, design, model: NominalModel, controllers=CONTROLLERS,
                 include_lqr: bool = True, quiet: bool = True, duration: float | None = None, label: str = "lcm",
                 faults: StatusFaults | None = None, episodes: LcmEpisodes | None = None) -> FullResult:
    """One episode over LCM, each joint controller on its own station (one robot runs one
    controller); the Cartesian side (with the LQR twin when asked) is read from the first run."""
    duration = config.duration if duration is None else float(duration)
    n_samples = int(round(duration / config.T)) + 1
    steps = {}
    for i, name in enumerate(controllers):
        gains = robot_pd_gains(robot, model) if name == "pd" else None
        try:
            steps[name] = lcm_episode(config, robot, design, model, name, duration, include_lqr and i == 0,
                                      faults, quiet, label, gains)
        except SafetyStop as error:
            steps[name] = error.lockstep
            raise
        finally:
            if episodes is not None:
                episodes.last = episodes.runs[label] = steps
    first = steps[controllers[0]]
    run = run_config(config, duration)
    cartesian = collect_cartesian(run, first.controller.cartesian, first.controller_context, first.wall_s)
    reference = first.controller.cartesian.reference_log.FindLog(first.controller_context).data().T[:n_samples]
    loops = {name: joint_log(step, n_samples) for name, step in steps.items()}
    result = FullResult(config=run, cartesian=cartesian, reference=reference, loops=loops, design=design,
                        model=model, wall_s=sum(step.wall_s for step in steps.values()))
    result.metrics = joint_metrics(result)
    return result


def certified_faults(config: ScenarioConfig, episode: ScenarioConfig) -> StatusFaults | None:
    """The status faults of ``config`` for ``episode`` when it is the certified episode (the calibration
    episodes are other episodes: their seed differs), else None."""
    return StatusFaults.of(config.faults) if episode.exploration.seed == config.exploration.seed else None


def lcm_target(config: ScenarioConfig, robot: RobotModel, model: NominalModel,
               episodes: LcmEpisodes | None = None) -> CalibrationTarget:
    """The ``CalibrationTarget`` of ``robot`` whose episodes run over LCM (:func:`run_lcm_once`);
    designs as the single robot diagram's. The status faults act on the certified episode only."""
    def run_once(episode, design, controllers, include_lqr, quiet, duration=None, label="lcm"):
        return run_lcm_once(episode, robot, design, model, CONTROLLERS if controllers is None else tuple(controllers),
                            include_lqr, quiet, duration, label, certified_faults(config, episode), episodes)

    def design(wbar: float, dbar: float, ebar: float):
        return design_robot_controller(config, robot, model, wbar, dbar)

    def certify(gains, wbar, dbar, ebar: float):
        return design_robot_controller(config, robot, model, wbar, dbar, K1=gains.K1)

    return CalibrationTarget(model, run_once, design, unmatched_input=False, certify=certify)


def stop_metrics(error: SafetyStop) -> dict:
    """The ``"stop"`` section of metrics.json for a stopped run: the error, its time, reason and detail,
    and (with the episode's station log) what the arm did after it (``hold_metrics``)."""
    section = {"error": type(error).__name__, "time_s": error.time, "reason": error.reason,
               "detail": error.detail, "status_age_s": error.age_s, "message": str(error)}
    step = getattr(error, "lockstep", None)
    if step is not None:
        section["hold"] = hold_metrics(step.station_log(), error.time)
    return section


def write_lcm_stop(error: SafetyStop, config: ScenarioConfig, out_dir) -> Path:
    """A stopped run's files: ``station.csv`` of the stopped episode and ``metrics.json`` with
    ``"stop"`` (the error, its time, the hold) and ``"transport"``. Returns the metrics path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_station_csv(error.lockstep.station_log(), out / "station.csv")
    transport = getattr(error, "transport", None) or transport_metrics({"dob": error.lockstep})
    write_metrics(out / "metrics.json", config, {"stop": stop_metrics(error), "transport": transport})
    return out / "metrics.json"

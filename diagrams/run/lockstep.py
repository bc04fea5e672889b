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
:func:`lcm_target` (the ``CalibrationTarget`` whose episodes run over LCM; the one runner
``diagrams.run.scenario.run_scenario(..., transport="lcm")`` calibrates and certifies with it),
:func:`transport_metrics`, :func:`write_lcm_stop`. Contact mode: :func:`run_lcm_contact_once` (the
learned loop's station with the medium, its controller reading ``joint_torque_external``; the
``ContactResult`` of the single diagram, without the oracle twin) and :func:`lcm_contact_target`
(``diagrams.run.contact_run.contact_target`` with these episodes).
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator

from diagrams.wiring.lcm_controller import LcmControllerHandles, build_lcm_contact_controller, build_lcm_controller
from diagrams.wiring.station import StationHandles, build_station
from diagrams.config import ScenarioConfig
from diagrams.results.metrics import FullResult, JointLog, joint_metrics
from diagrams.results.transport import StationLog, write_station_csv
from diagrams.results.writers import write_metrics
from diagrams.results.contact_metrics import ContactResult
from diagrams.run.calibration import CalibrationTarget
from diagrams.run.contact_run import collect_contact, contact_target
from diagrams.run.monitor import Progress, Run, advance
from diagrams.wiring.robot import pd_gains as robot_pd_gains
from diagrams.run.robot_run import design_robot_controller
from diagrams.run.simulate import collect_cartesian, configure_integrator, held_rows, run_config
from systems.contact_learning import ContactConfig
from systems.nominal_model import NominalModel
from systems.panda_safety import STOP_REASONS, StaleStatusError
from systems.robot import RobotModel

CONTROLLERS = ("dob", "no_dob", "pd")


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
    tick_wall_s: list = field(default_factory=list)   # the controller's part of each tick [s], wall clock
    tick_cpu_s: list = field(default_factory=list)    # the same, CPU time of this process [s]
    simulators: tuple = ()                             # (station, controller) Simulators
    station_monitor: object = None                     # the station's DivergenceMonitor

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
    run = Run.create(station.diagram, config)   # the single diagram's divergence monitor, on the plant
    configure_integrator(run.simulator, config)
    run.initialize()
    station_sim = run.simulator
    controller_sim = Simulator(controller.diagram)
    step = Lockstep(station, controller, station_sim.get_context(), controller_sim.get_context(),
                    simulators=(station_sim, controller_sim), station_monitor=run.monitor)
    station.publish_status(step.station_context)
    step.status_messages += 1
    controller.take_status(step.controller_context)   # the controller's t = 0 logs see q(0), not an empty status
    controller_sim.Initialize()
    return step


def tick(step: Lockstep, t: float, publish_status: bool) -> np.ndarray:
    """Steps 1-2 of the module docstring at time ``t`` [s]; returns the controller's stop vector.
    The station runs under the single diagram's ``DivergenceMonitor`` (``max_joint_speed``,
    ``max_wall_s``): a stop is raised as ``SimulationDiverged``."""
    station_sim, controller_sim = step.simulators
    if t > step.station_context.get_time():
        advance(station_sim, t, monitor=step.station_monitor)   # a monitor stop: SimulationDiverged
        if publish_status:
            step.station.publish_status(step.station_context)
            step.status_messages += 1
    start, cpu = time.perf_counter(), time.process_time()
    controller_sim.AdvanceTo(t)
    controller_sim.AdvancePendingEvents()
    step.controller.publish(step.controller_context)
    step.tick_wall_s.append(time.perf_counter() - start)
    step.tick_cpu_s.append(time.process_time() - cpu)
    step.command_messages += 1
    step.ticks += 1
    stop = step.controller.stop(step.controller_context)
    age = float(stop[3]) if stop[0] > 0.5 else _status_age(step)
    step.max_status_age_s = max(step.max_status_age_s, age)
    return stop


def _status_age(step: Lockstep) -> float:
    """The controller's status age now [s] (its clock minus the arrival of the last new status)."""
    safety = step.controller.safety
    return safety.status_age(safety.GetMyContextFromRoot(step.controller_context))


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
            advance(step.simulators[0], t + T, monitor=step.station_monitor)   # the station gets the zero command
            step.wall_s = time.perf_counter() - wall
            error = StaleStatusError(float(stop[1]), STOP_REASONS.get(int(stop[2]), "stop"), float(stop[3]))
            error.lockstep = step
            raise error
    step.wall_s = time.perf_counter() - wall
    return step


def lcm_episode(config: ScenarioConfig, robot: RobotModel, design, model: NominalModel, name: str,
                duration: float, include_lqr: bool, status_stop_at: float | None, quiet: bool, label: str,
                pd_gains=None, mode: str = "paper", safety_limits=None, exploration=None) -> Lockstep:
    """One lock-step episode of joint controller ``name`` on a fresh station and ``memq://`` bus
    (``mode``: ``"paper"``, or ``"contact"``: the medium on the station, ``include_lqr`` unused;
    ``safety_limits``: the contact controller's ``CommandSafety`` (effort, rate), default the robot's;
    ``exploration``: the oracle twin's controller with that replayed e(k), ``build_lcm_contact_controller``)."""
    lcm = DrakeLcm("memq://")
    station = build_station(config, robot, lcm, mode=mode)
    if mode == "contact":
        controller = build_lcm_contact_controller(config, robot, design, model, name, lcm, pd_gains,
                                                  safety_limits=safety_limits, exploration=exploration)
    else:
        controller = build_lcm_controller(config, robot, design, model, name, lcm, pd_gains, include_lqr)
    return run_lockstep(config, station, controller, duration, status_stop_at,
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


def transport_metrics(steps: dict) -> dict:
    """``metrics.json["transport"]`` of episodes ``{controller: Lockstep}`` (per controller, and
    the DOB run's numbers at the top): message counts, the largest status age [s] the controller
    saw, the commands the station dropped (received but not used; the tick before the first
    command is not a drop), the controller's cost per tick [us]."""
    per = {}
    for name, step in steps.items():
        log = step.station_log()
        received = ~np.isnan(log.command_age_s)
        ticks_us, cpu_us = 1e6 * np.asarray(step.tick_wall_s), 1e6 * np.asarray(step.tick_cpu_s)
        per[name] = {"status_messages": int(step.status_messages), "command_messages": int(step.command_messages),
                     "max_status_age_s": float(step.max_status_age_s),
                     "commands_dropped": int(np.sum(received & (log.used < 0.5))),
                     "max_command_age_s": float(np.nanmax(log.command_age_s)) if np.any(received) else None,
                     "controller_tick_us_median": float(np.median(ticks_us)) if len(ticks_us) else None,
                     "controller_tick_us_max": float(np.max(ticks_us)) if len(ticks_us) else None,
                     "controller_tick_cpu_us_median": float(np.median(cpu_us)) if len(cpu_us) else None,
                     "controller_tick_cpu_us_max": float(np.max(cpu_us)) if len(cpu_us) else None,
                     "wall_s": float(step.wall_s)}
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
                 status_stop_at: float | None = None, episodes: LcmEpisodes | None = None) -> FullResult:
    """One episode over LCM, each joint controller on its own station (one robot runs one
    controller); the Cartesian side (with the LQR twin when asked) is read from the first run."""
    duration = config.duration if duration is None else float(duration)
    n_samples = int(round(duration / config.T)) + 1
    steps = {}
    for i, name in enumerate(controllers):
        gains = robot_pd_gains(robot, model) if name == "pd" else None
        try:
            steps[name] = lcm_episode(config, robot, design, model, name, duration, include_lqr and i == 0,
                                      status_stop_at, quiet, label, gains)
        except StaleStatusError as error:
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


def lcm_target(config: ScenarioConfig, robot: RobotModel, model: NominalModel,
               episodes: LcmEpisodes | None = None) -> CalibrationTarget:
    """The ``CalibrationTarget`` of ``robot`` whose episodes run over LCM (:func:`run_lcm_once`);
    designs as the single robot diagram's. ``faults.status_stop_at`` acts on the certified episode
    only (the calibration episodes are other episodes: their seed differs)."""
    def run_once(episode, design, controllers, include_lqr, quiet, duration=None, label="lcm"):
        certified = episode.exploration.seed == config.exploration.seed
        return run_lcm_once(episode, robot, design, model, CONTROLLERS if controllers is None else tuple(controllers),
                            include_lqr, quiet, duration, label,
                            config.faults.status_stop_at if certified else None, episodes)

    def design(wbar: float, dbar: float, ebar: float):
        return design_robot_controller(config, robot, model, wbar, dbar)

    def certify(gains, wbar, dbar, ebar: float):
        return design_robot_controller(config, robot, model, wbar, dbar, K1=gains.K1)

    return CalibrationTarget(model, run_once, design, unmatched_input=False, certify=certify)


class BoundLog:
    """A logger of one diagram read with any context: ``FindLog`` returns its log in its own root
    ``context`` (so ``collect_contact`` reads the station's and the controller's loggers as one diagram's)."""

    def __init__(self, sink, context):
        self.sink, self.context = sink, context

    def FindLog(self, _context):   # noqa: N802 (Drake's name)
        return self.sink.FindLog(self.context)

    def get_input_port(self):
        return self.sink.get_input_port()


def _contact_loop(step: Lockstep) -> SimpleNamespace:
    """One contact loop of an episode in the shape of ``diagrams.wiring.robot_contact.RobotContactLoop``:
    the true x, the true averaged force, (Ce, Ke) and q, v from the station; xr, K, e, fm, q_bar_r and the
    joint controller's outputs from the controller."""
    s, c = step.station, step.controller

    def on_station(sink):
        return BoundLog(sink, step.station_context)

    def on_controller(sink):
        return BoundLog(sink, step.controller_context)

    joint = SimpleNamespace(state_log=on_station(s.state_log), torque_log=on_controller(c.torque_log),
                            disturbance_estimate_log=on_controller(c.disturbance_estimate_log),
                            saturation_log=on_controller(c.saturation_log),
                            interaction_log=on_controller(c.interaction_log))
    policy = c.contact
    return SimpleNamespace(
        penetration_log=on_station(s.contact.penetration_log),
        average_force_log=on_station(s.contact.average_force_log), parameters_log=on_station(s.contact.parameters_log),
        measured_force_log=on_controller(policy.measured_force_log),
        next_reference_log=on_controller(policy.next_reference_log), gain_log=on_controller(policy.gain_log),
        exploration_log=on_controller(policy.exploration_log), joint=joint,
        joint_reference_log=on_controller(policy.joint_reference_log))


def contact_handles(step: Lockstep, oracle: Lockstep | None = None) -> SimpleNamespace:
    """The contact episode(s) in the shape of ``diagrams.wiring.robot_contact``'s handles (``collect_contact``
    reads them): the learned loop's ``step`` (sigma from its controller) and the oracle twin's episode."""
    loops = {"learned": _contact_loop(step)}
    if oracle is not None:
        loops["oracle"] = _contact_loop(oracle)
    policy = step.controller.contact
    return SimpleNamespace(axes=policy.axes, sigma_log=BoundLog(policy.sigma_log, step.controller_context),
                           loops=loops)


def _learned_exploration(step: Lockstep) -> tuple[np.ndarray, np.ndarray]:
    """(sample times (N,) [s], e(k) (N, n_a)) the learned controller logged: the twin's exploration."""
    log = step.controller.contact.exploration_log.FindLog(step.controller_context)
    return log.sample_times().copy(), log.data().T.copy()


def run_lcm_contact_once(config: ScenarioConfig, contact: ContactConfig, design, model: NominalModel,
                         controller: str = "dob", include_oracle: bool | None = None, duration: float | None = None,
                         quiet: bool = True, label: str = "contact", robot: RobotModel | None = None,
                         status_stop_at: float | None = None, episodes: LcmEpisodes | None = None,
                         safety_limits=None) -> ContactResult:
    """One contact episode over LCM (``diagrams.run.contact_run.run_contact_once``'s signature): the
    learned loop's station (true plant, medium, estimate) and controller (``controller``: ``"dob"`` or
    ``"pd"``) in lock-step, read by ``collect_contact``; with ``include_oracle`` (default
    ``contact.include_oracle``) the oracle twin after it on a station of its own, its controller
    replaying the learned episode's exploration (``steps["oracle"]``). ``safety_limits``: ``CommandSafety``'s (effort
    (n) [N m], rate [N m/s]), default the robot's (tests lift them to compare with the single diagram,
    which has none)."""
    if controller not in ("dob", "pd"):
        raise ValueError(f"controller must be 'dob' or 'pd', got {controller!r}")
    if robot is None:
        raise ValueError("robot: contact mode over LCM needs the loaded URDF arm")
    duration = config.duration if duration is None else float(duration)
    scenario = config if contact == config.contact else dataclasses.replace(config, contact=contact)
    gains = robot_pd_gains(robot, model) if controller == "pd" else None
    include_oracle = contact.include_oracle if include_oracle is None else bool(include_oracle)
    steps = {}
    try:
        steps[controller] = lcm_episode(scenario, robot, design, model, controller, duration, False, status_stop_at,
                                        quiet, label, gains, mode="contact", safety_limits=safety_limits)
        if include_oracle:
            steps["oracle"] = lcm_episode(scenario, robot, design, model, controller, duration, False, None, quiet,
                                          f"{label} (oracle twin)", gains, mode="contact",
                                          safety_limits=safety_limits,
                                          exploration=_learned_exploration(steps[controller]))
    except StaleStatusError as error:
        steps[controller] = steps.get(controller) or error.lockstep
        raise
    finally:
        if episodes is not None and steps:
            episodes.last = episodes.runs[label] = steps
    step = steps[controller]
    n = int(round(duration / config.T))
    return collect_contact(config, contact, contact_handles(step, steps.get("oracle")), step.controller_context, n,
                           design, model, sum(episode.wall_s for episode in steps.values()))


def lcm_contact_target(config: ScenarioConfig, robot: RobotModel, model: NominalModel,
                       episodes: LcmEpisodes | None = None) -> CalibrationTarget:
    """Contact mode's ``CalibrationTarget`` over LCM: ``contact_target`` (the calibration episode's
    seeds, PD / DOB runs, ``ContactEpisode``) of :func:`lcm_target`'s designs with episodes of
    :func:`run_lcm_contact_once`; ``faults.status_stop_at`` on the certified episode only."""
    def run(episode, contact, design, model_, controller, include_oracle=None, duration=None, quiet=True,
            label="contact", robot=robot):
        certified = episode.exploration.seed == config.exploration.seed
        return run_lcm_contact_once(episode, contact, design, model_, controller, include_oracle, duration, quiet,
                                    label, robot, config.faults.status_stop_at if certified else None, episodes)

    return contact_target(config, config.contact, base=lcm_target(config, robot, model, episodes), robot=robot,
                          run=run)


def stop_metrics(error: StaleStatusError) -> dict:
    """The ``"stop"`` section of metrics.json for a stopped run."""
    return {"error": type(error).__name__, "time_s": error.time, "reason": error.reason, "status_age_s": error.age_s,
            "message": str(error)}


def write_lcm_stop(error: StaleStatusError, config: ScenarioConfig, out_dir) -> Path:
    """A stopped run's files: ``station.csv`` of the stopped episode and ``metrics.json`` with
    ``"stop"`` (``StaleStatusError``, its time) and ``"transport"``. Returns the metrics path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_station_csv(error.lockstep.station_log(), out / "station.csv")
    transport = getattr(error, "transport", None) or transport_metrics({"dob": error.lockstep})
    write_metrics(out / "metrics.json", config, {"stop": stop_metrics(error), "transport": transport})
    return out / "metrics.json"

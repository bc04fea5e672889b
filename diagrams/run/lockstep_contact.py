"""Contact mode over LCM in lock-step (docs/hardware.md "Contact mode over LCM").

:func:`run_lcm_contact_once`: the learned loop's station (true plant, medium, estimate) and its controller
reading ``joint_torque_external`` (``diagrams.wiring.lcm_contact_controller``), in lock-step
(``diagrams.run.lockstep``), read by ``collect_contact`` as the single diagram's ``ContactResult`` (with
the oracle twin on a station of its own); :func:`lcm_contact_target`: ``diagrams.run.contact_run.contact_target``
with these episodes. A ``ForceSignError`` of the start-up sign check, like every stop, is raised with the
episode (``error.lockstep``) after the station ran on to the episode's end.
"""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np

from diagrams.config import ScenarioConfig
from diagrams.results.contact_metrics import ContactResult
from diagrams.run.calibration import CalibrationTarget
from diagrams.run.contact_run import collect_contact, contact_target
from diagrams.run.lockstep import LcmEpisodes, Lockstep, certified_faults, lcm_episode, lcm_target
from diagrams.run.status_gate import StatusFaults
from diagrams.wiring.robot import pd_gains as robot_pd_gains
from systems.contact_learning import ContactConfig
from systems.nominal_model import NominalModel
from systems.panda_stops import SafetyStop
from systems.robot import RobotModel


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
                         faults: StatusFaults | None = None, episodes: LcmEpisodes | None = None,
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
        steps[controller] = lcm_episode(scenario, robot, design, model, controller, duration, False, faults,
                                        quiet, label, gains, mode="contact", safety_limits=safety_limits)
        if include_oracle:
            steps["oracle"] = lcm_episode(scenario, robot, design, model, controller, duration, False, None, quiet,
                                          f"{label} (oracle twin)", gains, mode="contact",
                                          safety_limits=safety_limits,
                                          exploration=_learned_exploration(steps[controller]))
    except SafetyStop as error:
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
    :func:`run_lcm_contact_once`; the status faults on the certified episode only."""
    def run(episode, contact, design, model_, controller, include_oracle=None, duration=None, quiet=True,
            label="contact", robot=robot):
        return run_lcm_contact_once(episode, contact, design, model_, controller, include_oracle, duration, quiet,
                                    label, robot, certified_faults(config, episode), episodes)

    return contact_target(config, config.contact, base=lcm_target(config, robot, model, episodes), robot=robot,
                          run=run)

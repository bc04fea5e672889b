"""The robot side of the pipeline for an arm loaded by ``systems.robot``: n joints, 3 Cartesian axes.

Its scenario (:func:`robot_scenario`), its certified DOB design (the sector LMI above 4 joints, one
LMI; the vertex LMI up to 4, ``robot.lmi_form`` overrides), one episode of its diagram
(:func:`run_robot_once` on :func:`diagrams.wiring.robot.build_robot_diagram`, through
:func:`diagrams.wiring.scenario.build_scenario_diagram`) and its
:class:`diagrams.run.calibration.CalibrationTarget` (:func:`robot_target`): bounds, design, certified
run and the certificate's hypotheses come from the one calibration loop of ``diagrams.run.calibration``
(PD and DOB runs of another episode), as for the two-link arm (docs/certificate.md). The one runner
(:func:`diagrams.run.scenario.run_scenario`) picks this target for ``robot.preset`` ``panda`` / ``file``.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from diagrams.wiring.full import CONTROLLERS
from diagrams.wiring.robot import build_robot_recorder, build_robot_replay_diagram, design_tau_max
from diagrams.wiring.scenario import build_scenario_diagram
from diagrams.config import ScenarioConfig, config_from_dict
from diagrams.results.metrics import FullResult, joint_metrics
from diagrams.run.calibration import CalibrationTarget
from diagrams.run.replay import CartesianRecording, record_diagram, replay_source, simulate_replay
from diagrams.run.simulate import collect_cartesian, read_joint_loop, run_scenario_diagram
from systems.lmi import default_disturbance_model, design_dob_gains
from systems.lmi_sector import design_dob_gains_sector
from systems.nominal_model import NominalModel
from systems.robot import RobotModel, load_robot

__all__ = ["robot_scenario", "design_robot_controller", "run_robot_once", "record_robot_cartesian",
           "replay_robot_once", "robot_target"]

VERTEX_FORM_MAX_JOINTS = 4
# Cut-off of the reference smoother on a robot [Hz] (docs/decisions.md): the exploration dither
# through the 2 Hz smoother of the two-link arm asks the Panda's joints for ~1 rad/s^2 per sample;
# through the inertia error of the true arm that torque rate is the rate delta of the lumped
# disturbance, 0.55 N m per sample with the DOB at 2 Hz, 0.15 at 1 Hz.
ROBOT_REFERENCE_FILTER_HZ = 1.0


def robot_scenario(preset: str = "panda", duration: float = 130.0, seed: int = 0, overrides: dict | None = None
                   ) -> ScenarioConfig:
    """A 3-axis scenario for ``preset`` (set point 5 cm on every axis, the paper's eq. 69
    environment on each, reference smoother at ``ROBOT_REFERENCE_FILTER_HZ``), ``duration`` [s],
    exploration ``seed``; ``overrides`` nested as JSON."""
    data = {"duration": duration, "robot": {"preset": preset}, "exploration": {"seed": seed},
            "reference_filter_hz": ROBOT_REFERENCE_FILTER_HZ,
            "environment": {"x0": [0.0, 0.0, 0.0]}, "exosystem": {"sigma0": [[0.05], [0.05], [0.05]]}}
    config = config_from_dict(ScenarioConfig, data)
    return config_from_dict(ScenarioConfig, overrides, base=config) if overrides else config


def design_robot_controller(config: ScenarioConfig, robot: RobotModel, model: NominalModel, wbar, dbar, K1=None):
    """Certified DOB design: vertex LMI for n <= 4 joints, sector LMI above (``robot.lmi_form``); bounds
    wbar, dbar [N m] as numbers (2-norms) or (n,) arrays (per joint); ``K1``: the certificate of given gains."""
    Wf, Uf, K2, V2, K3 = default_disturbance_model(model.Gamma, config.dob.observer_pole)
    tau_max = design_tau_max(config, robot)
    form = robot.config.lmi_form
    if form == "auto":
        form = "vertex" if robot.n <= VERTEX_FORM_MAX_JOINTS else "sector"
    if form == "vertex":
        return design_dob_gains(model.Phi, model.Gamma, Wf, Uf, K2, V2, tau_max=tau_max, wbar=wbar, dbar=dbar,
                                solver=config.dob.solver, K3=K3, K1=K1)
    return design_dob_gains_sector(model.Phi, model.Gamma, Wf, Uf, K2, V2, K3, tau_max, wbar, dbar,
                                   solver=config.dob.solver, K1=K1)


def run_robot_once(config: ScenarioConfig, robot: RobotModel, design, model: NominalModel,
                   controllers: tuple = CONTROLLERS, include_lqr: bool = True, quiet: bool = True,
                   duration: float | None = None, label: str = "robot") -> FullResult:
    """Build the robot diagram with a given design and simulate it once (progress on stderr)."""
    duration = config.duration if duration is None else float(duration)
    diagram, handles = build_scenario_diagram(config, design, model, controllers, "paper", include_lqr, robot)
    context, wall = run_scenario_diagram(diagram, config, duration, label, quiet)
    run_config = config if abs(duration - config.duration) < 1e-9 else dataclasses.replace(config, duration=duration)
    cartesian = collect_cartesian(run_config, handles, context, wall)
    n_samples = min(int(round(duration / config.T)) + 1, len(cartesian.t))
    loops = {name: read_joint_loop(loop, context, n_samples) for name, loop in handles.loops.items()}
    reference = handles.reference_log.FindLog(context).data().T[:n_samples]
    result = FullResult(config=run_config, cartesian=cartesian, reference=reference, loops=loops, design=design,
                        model=model, wall_s=wall)
    result.metrics = joint_metrics(result)
    return result


def record_robot_cartesian(config: ScenarioConfig, duration: float | None = None, include_lqr: bool = False,
                           quiet: bool = True, label: str = "Cartesian side (recorded)",
                           robot: RobotModel | None = None) -> CartesianRecording:
    """Simulate the Cartesian side of a robot scenario alone (``diagrams.wiring.robot.build_robot_recorder``:
    learner(s), smoother, differential IK; no joint loop) for ``duration`` [s] (default
    ``config.duration``): the :class:`diagrams.run.replay.CartesianRecording` every run of the same
    episode's joint loops replays (:func:`replay_robot_once`). ``robot``: the loaded arm (default:
    loaded from ``config.robot``, so that a spawned worker can call this with the config alone). A
    documented stop of the Cartesian side is kept in the recording, any other error propagates."""
    robot = load_robot(config.robot) if robot is None else robot
    duration = config.duration if duration is None else float(duration)
    diagram, handles = build_robot_recorder(config, robot, include_lqr)
    return record_diagram(diagram, handles, config, duration, label, quiet)


def replay_robot_once(config: ScenarioConfig, robot: RobotModel, design, model: NominalModel,
                      recording: CartesianRecording, controllers: tuple = CONTROLLERS, include_lqr: bool = True,
                      quiet: bool = True, duration: float | None = None, label: str = "robot, replay") -> FullResult:
    """:func:`run_robot_once` with the Cartesian side played from ``recording`` (the Cartesian side of
    ``config`` over ``duration``: ``CartesianRecording.check``): the same :class:`FullResult`. A
    recording that stopped with an error raises it once the joint loops reach its time (a joint loop
    that stops before raises its own error), as ``diagrams.run.replay.replay_once`` does for the two-link arm."""
    controllers = tuple(controllers)
    duration = config.duration if duration is None else float(duration)
    recording.check(config, duration, include_lqr)
    diagram, loops = build_robot_replay_diagram(config, robot, design, model, replay_source(recording), controllers)
    return simulate_replay(diagram, loops, config, design, model, recording, controllers, include_lqr, duration,
                           label, quiet)


def robot_target(config: ScenarioConfig, robot: RobotModel, model: NominalModel):
    """The :class:`diagrams.run.calibration.CalibrationTarget` of ``robot``: episodes through
    :func:`run_robot_once` (or :func:`replay_robot_once` on a recording: the calibration episode's
    Cartesian side is simulated once, :func:`record_robot_cartesian`), designs through
    :func:`design_robot_controller` (the sector design has no unmatched input: hypothesis (b) is
    checked on the run, docs/certificate.md)."""
    def run_once(episode, design, controllers, include_lqr, quiet, duration=None, label="robot", recording=None):
        controllers = CONTROLLERS if controllers is None else tuple(controllers)
        if recording is not None:
            return replay_robot_once(episode, robot, design, model, recording, controllers, include_lqr, quiet,
                                     duration=duration, label=label)
        return run_robot_once(episode, robot, design, model, controllers, include_lqr, quiet, duration=duration,
                              label=label)

    def design(wbar: float, dbar: float, ebar: float):
        return design_robot_controller(config, robot, model, wbar, dbar)

    def record(episode, duration, quiet):
        return record_robot_cartesian(episode, duration, include_lqr=False, quiet=quiet,
                                      label="calibration episode (Cartesian, recorded)", robot=robot)

    def certify(gains, wbar, dbar, ebar: float):
        return design_robot_controller(config, robot, model, wbar, dbar, K1=gains.K1)

    return CalibrationTarget(model, run_once, design, unmatched_input=False, record=record, certify=certify)

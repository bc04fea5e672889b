"""The one runner for any robot x mode: :func:`run_scenario` -> :class:`ScenarioResult`.

The robot (the two-link arm of ``systems.arm`` or an n-joint arm of ``systems.robot.load_robot``)
supplies the plants, kinematics, nominal model and limits; the mode (``"paper"``: the paper's cascade,
``"contact"``: the arm touches the medium) supplies the Cartesian side. :func:`scenario_side` pairs
them into a :class:`ScenarioSide` (the calibration target of ``diagrams.run.calibration``, the preset
run and how the certified episode becomes a result), from :data:`SIDES`:

========== ========================================= ==========================================
robot      paper                                     contact
========== ========================================= ==========================================
two_link   :func:`_two_link_paper` (recorded/replayed) :func:`_two_link_contact` (live)
urdf       :func:`_urdf_paper` (recorded/replayed)    :func:`_urdf_contact` (live)
urdf, lcm  :func:`_urdf_paper_lcm` (:data:`LCM_SIDES`)   :func:`_urdf_contact_lcm` (:data:`LCM_SIDES`)
========== ========================================= ==========================================

Then one path for all: the paper preset (``dob.preset = "paper"``: printed gains, nothing certified)
or :func:`diagrams.run.calibration.run_calibrated` (bounds from another episode, design, certified
run, the certificate's hypotheses checked on it), with the certified run's Cartesian side recorded
in a second process when the target can replay it and ``parallel`` (the main job's speed trick,
:class:`diagrams.run.replay.ParallelRecording`). Files are written by
``diagrams.results.report.write_report``.

A new robot x mode: a builder in ``diagrams.wiring.scenario.BUILDERS`` and a :data:`SIDES` entry whose
target's ``run_once`` simulates that diagram (contact mode: returns a ``ContactEpisode``).
"""
from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Callable

from diagrams.wiring.scenario import check_mode, robot_kind
from diagrams.config import ScenarioConfig
from diagrams.results.metrics import FullResult
from diagrams.results.scenario_result import ScenarioResult
from diagrams.run.calibration import (CalibrationTarget, check_calibration_duration, run_calibrated, run_full,
                                      two_link_target)
from diagrams.wiring.station import check_contact_force_source
from diagrams.run.lockstep import LcmEpisodes, lcm_target, transport_metrics
from diagrams.run.lockstep_contact import lcm_contact_target
from diagrams.run.contact_run import (calibration_config, conclude_contact, contact_target, paper_preset_contact)
from diagrams.run.contact_twin import run_contact_with_twin, spare_core
from diagrams.run.replay import record_cartesian
from diagrams.run.robot_run import record_robot_cartesian, robot_target
from diagrams.run.simulate import run_cartesian
from systems.kernels import default_backend
from systems.learner_kernels import warm_up
from systems.nominal_model import nominal_model_from_robot
from systems.robot import RobotModel, load_robot

PARTS = ("cartesian", "all")
TRANSPORTS = ("diagram", "lcm")


@dataclass(frozen=True)
class ScenarioSide:
    """One robot x mode, as the runner needs it.

    ``target``: the calibration target (episodes of this diagram, designs for bounds);
    ``calibration_config``: the scenario the calibration loop runs (contact mode: its calibration
    duration); ``preset(quiet, label)``: the certified episode with the paper's printed gains;
    ``result(episode)``: ``(Cartesian part, joint loops as a FullResult)`` of the certified episode;
    ``timing``: the name of its wall time in metrics.json's ``timing``; ``recorder(config, duration,
    include_lqr, quiet)``: the function that records its certified run's Cartesian side in a second
    process (a module-level function, picklable; used only when ``target.record`` is set)."""

    target: CalibrationTarget
    calibration_config: ScenarioConfig
    preset: Callable
    result: Callable
    timing: str
    recorder: Callable = record_cartesian


def robot_name(config: ScenarioConfig) -> str:
    """The arm's name in labels and the summary: ``two_link``, ``panda`` or the robot file's stem."""
    preset = config.robot.preset
    return Path(config.robot.path).stem if preset == "file" and config.robot.path else preset


def _cascade_result(episode: FullResult) -> tuple:
    """The cascade's certified episode as ``(CartesianResult, FullResult)``."""
    return episode.cartesian, episode


def _two_link_paper(config: ScenarioConfig, robot: None, parallel: bool = False) -> ScenarioSide:
    """The paper's cascade on the two-link arm: its Cartesian side is recorded and replayed."""
    return ScenarioSide(two_link_target(config), config,
                        lambda quiet, label: run_full(config, quiet=quiet), _cascade_result,
                        "full_wall_s")


def _urdf_paper(config: ScenarioConfig, robot: RobotModel, parallel: bool = False) -> ScenarioSide:
    """The cascade on a URDF arm (n joints, 3 axes; the calibration episode recorded once and replayed,
    the certified run's Cartesian side recorded in a second process with ``parallel``); no printed gains for it."""
    def preset(quiet, label):
        raise ValueError(f"dob.preset: the paper's printed gains are for the two-link arm, got robot.preset "
                         f"{config.robot.preset!r}")

    target = robot_target(config, robot, nominal_model_from_robot(robot, config.T))
    return ScenarioSide(target, config, preset, _cascade_result, "full_wall_s", record_robot_cartesian)


def _urdf_paper_lcm(config: ScenarioConfig, robot: RobotModel, episodes: LcmEpisodes) -> ScenarioSide:
    """The cascade on a URDF arm with every episode over LCM (``diagrams.run.lockstep``): the
    controller diagram and the simulated station share nothing but the messages; ``episodes``
    keeps their lock-steps (the certified one becomes ``station.csv`` and the transport metrics)."""
    side = _urdf_paper(config, robot)
    return dataclasses.replace(side, target=lcm_target(config, robot, side.target.model, episodes))


def _urdf_contact_lcm(config: ScenarioConfig, robot: RobotModel, episodes: LcmEpisodes) -> ScenarioSide:
    """Contact mode on a URDF arm with every episode over LCM (the medium on the station, the force
    from ``joint_torque_external``; ``diagrams.run.lockstep_contact.lcm_contact_target``)."""
    side = _urdf_contact(config, robot)
    return dataclasses.replace(side, target=lcm_contact_target(side.calibration_config, robot, side.target.model,
                                                               episodes))


def _contact_joint(result) -> FullResult:
    """The learned contact loop's joint side as a :class:`FullResult` (its controller under ``"dob"``)."""
    learned = result.loops["learned"]
    joint = {key: value for key, value in result.metrics["joint"].items() if key != "calibration"}
    return FullResult(config=result.config, cartesian=SimpleNamespace(t=result.t), reference=learned.q_reference,
                      loops={"dob": learned.joint}, design=result.design, model=result.model, wall_s=result.wall_s,
                      calibration=result.calibration, metrics=joint)


def _two_link_contact(config: ScenarioConfig, robot: None, parallel: bool = False) -> ScenarioSide:
    """Contact mode on the two-link arm (live runs; the calibration over ``contact.calibration_duration``)."""
    contact = config.contact
    calibrated = calibration_config(config, contact)
    target = contact_target(calibrated, contact)

    def result(episode):
        contact_result = episode if hasattr(episode, "oracle_gain") else conclude_contact(
            config, contact, calibrated, target, episode)
        return contact_result, _contact_joint(contact_result)

    return ScenarioSide(target, calibrated, lambda quiet, label: paper_preset_contact(config, contact, quiet, label),
                        result, "contact_wall_s")


def _urdf_contact(config: ScenarioConfig, robot: RobotModel, parallel: bool = False) -> ScenarioSide:
    """Contact mode on a URDF arm (live runs): the contact target of the arm's own target (its nominal
    model, the sector / vertex design of ``design_robot_controller``) with episodes of the robot
    contact diagram; the calibration over ``contact.calibration_duration`` (the robot scenario's
    default: one period of the medium's damping, ``robot_contact_scenario``). No printed gains.
    ``parallel`` (and a spare core, ``diagrams.run.contact_twin.spare_core``): the certified run's
    oracle twin in a second process (``diagrams.run.contact_twin.run_contact_with_twin``)."""
    contact = config.contact
    calibrated = calibration_config(config, contact)
    base = robot_target(calibrated, robot, nominal_model_from_robot(robot, config.T))
    run = run_contact_with_twin if parallel and spare_core() else None
    target = contact_target(calibrated, contact, base=base, robot=robot, run=run)

    def preset(quiet, label):
        raise ValueError(f"dob.preset: the paper's printed gains are for the two-link arm, got robot.preset "
                         f"{config.robot.preset!r}")

    def result(episode):
        contact_result = conclude_contact(config, contact, calibrated, target, episode)
        return contact_result, _contact_joint(contact_result)

    return ScenarioSide(target, calibrated, preset, result, "contact_wall_s")


#: (robot kind, mode) -> the side of that scenario
SIDES: dict[tuple[str, str], Callable] = {
    ("two_link", "paper"): _two_link_paper, ("two_link", "contact"): _two_link_contact,
    ("urdf", "paper"): _urdf_paper, ("urdf", "contact"): _urdf_contact}


#: mode -> the side of a URDF arm over LCM (``transport = "lcm"``)
LCM_SIDES: dict[str, Callable] = {"paper": _urdf_paper_lcm, "contact": _urdf_contact_lcm}


def scenario_side(config: ScenarioConfig, mode: str, robot: RobotModel | None, parallel: bool = False
                  ) -> ScenarioSide:
    """The :class:`ScenarioSide` of ``config``'s robot in ``mode`` (``robot``: the loaded URDF arm;
    ``parallel``: the side may use a second process, :func:`run_scenario`)."""
    check_mode(mode)
    return SIDES[(robot_kind(config), mode)](config, robot, parallel)


def _named(target: CalibrationTarget, name: str) -> CalibrationTarget:
    """``target`` whose runs' progress labels start with ``name`` (``[panda paper: calibration ...]``)."""
    def run_once(*args, label: str = "run", **kwargs):
        return target.run_once(*args, label=f"{name}: {label}", **kwargs)

    return dataclasses.replace(target, run_once=run_once)


def check_scenario(config: ScenarioConfig, mode: str = "paper", part: str = "all",
                   transport: str = "diagram") -> None:
    """Raise ``ValueError`` naming the field when ``config`` cannot run in ``mode`` / ``part`` /
    ``transport`` (before anything is simulated): the mode, the part, a robot x mode without a side,
    the calibration length."""
    check_mode(mode)
    if transport not in TRANSPORTS:
        raise ValueError(f"transport must be one of {TRANSPORTS}, got {transport!r}")
    if transport == "lcm" and robot_kind(config) != "urdf":
        raise ValueError(f"transport: 'lcm' (the controller as an LCM client of a Panda) runs an n-joint URDF arm, "
                         f"got robot {config.robot.preset!r}")
    if transport == "lcm" and mode == "contact":
        check_contact_force_source(config)
    for name in ("status_stop_at", "status_nan_at", "status_wrong_joints_at"):
        if transport != "lcm" and getattr(config.faults, name) is not None:
            raise ValueError(f"faults.{name}: a fault of the Panda status, only over LCM (transport 'lcm'), "
                             f"got transport {transport!r}")
    if part not in PARTS:
        raise ValueError(f"part must be one of {PARTS}, got {part!r}")
    if part == "cartesian" and (mode != "paper" or robot_kind(config) != "two_link"):
        raise ValueError("part: 'cartesian' (the cascade's Cartesian loop alone) runs on the two-link arm in "
                         f"mode 'paper', got robot {config.robot.preset!r}, mode {mode!r}")
    if mode == "contact":
        config.contact.check_sample_period(config.T)
        check_calibration_duration(calibration_config(config, config.contact))
    elif part == "all":
        check_calibration_duration(config)


def _certified_episode(side: ScenarioSide, config: ScenarioConfig, quiet: bool, parallel: bool, label: str):
    """The preset run, or the calibration loop (the certified run's Cartesian side recorded in a second
    process with ``parallel`` when the target replays: ``run_calibrated(parallel_recorder=...)``)."""
    if config.dob.preset == "paper":
        return side.preset(quiet, label)
    return run_calibrated(side.calibration_config, _named(side.target, label), quiet=quiet, label="certified run",
                          parallel_recorder=side.recorder if parallel else None)


def warm_up_kernels(quiet: bool) -> float:
    """:func:`systems.learner_kernels.warm_up` (the learners' compiled updates compiled, or loaded from
    numba's cache) with one progress line; its wall seconds (metrics.json ``timing.kernels_compile_s``)."""
    seconds = warm_up()
    if not quiet:
        print(f"[kernels] learner updates ({default_backend()}): ready in {seconds:.2f} s", file=sys.stderr, flush=True)
    return seconds


def run_scenario(config: ScenarioConfig, mode: str = "paper", part: str = "all", quiet: bool = True,
                 parallel: bool = False, transport: str = "diagram") -> ScenarioResult:
    """Run ``config`` in ``mode`` (``"paper"`` / ``"contact"``) on its robot (``config.robot``):
    ``part = "cartesian"``: the cascade's Cartesian loop alone (two-link arm); ``"all"``: calibrate,
    design, run the certified episode and check the certificate (module docstring). ``parallel``:
    record the certified run's Cartesian side in a second process during the calibration, or (contact
    mode on a URDF arm, with a spare core) simulate the certified run's oracle twin in a second process
    (needs the caller's ``if __name__ == "__main__":`` guard; the logs do not change beyond the
    integrator's accuracy, tests/test_contact_twin.py).
    ``transport``: ``"diagram"`` (one diagram holds the true plant) or ``"lcm"`` (every episode is a
    controller diagram and a simulated Panda over one in-process ``memq://`` bus, in lock-step; the
    result carries the transport metrics and the certified run's station log).
    Raises the documented stops (``diagrams.studies.robustness.DOCUMENTED_ERRORS``, and over LCM
    the safety stops of ``systems.panda_stops``, a ``SafetyStop``) as they come."""
    check_scenario(config, mode, part, transport)
    name = robot_name(config)
    kernels = {"kernels_compile_s": warm_up_kernels(quiet)}     # numba's compile (or cache load), apart
    if part == "cartesian":
        cartesian = run_cartesian(config, include_lqr=True, quiet=quiet)
        return ScenarioResult(config, mode, name, cartesian, timing={"cartesian_wall_s": cartesian.wall_s, **kernels})
    robot = load_robot(config.robot) if robot_kind(config) == "urdf" else None
    episodes = LcmEpisodes()
    side = scenario_side(config, mode, robot, parallel) if transport == "diagram" else LCM_SIDES[mode](config, robot, episodes)
    episode = _certified_episode(side, config, quiet, parallel, f"{name} {mode}")
    cartesian, joint = side.result(episode)
    result = ScenarioResult(config, mode, name, cartesian, joint, robot, timing={side.timing: joint.wall_s, **kernels})
    if transport == "lcm":
        result.transport = transport_metrics(episodes.last)
        result.station = episodes.last["dob"].station_log()
    return result

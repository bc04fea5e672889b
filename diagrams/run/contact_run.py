"""Run contact mode: DOB design, simulation, logs, metrics, ``contact.csv`` and the figures.

The contact mode's side of the one pipeline (:func:`diagrams.run.scenario.run_scenario`): one episode
(:func:`run_contact_once`), the calibration target (:func:`contact_target`) and the verdict of the
certified run (:func:`conclude_contact`); files are written by ``diagrams.results.report``. Sample
convention of the arrays (rows k = 0..N-1, N = duration / T): ``x(k)`` true tip penetration at kT,
``xr(k)`` the reference for x(k+1) (computed at kT), ``fe(k)`` the true force averaged over
[kT, (k+1)T] (the sensor's interval attributed to the action of sample k), ``fe_measured(k)`` the
sensor's reading of it, ``K(k)`` the greedy learned gain in the loop at kT (without exploration),
``K_oracle(k)`` the oracle gain of (Ce(k), Ke(k)).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from diagrams.wiring.contact import ContactHandles
from diagrams.wiring.full import paper_controller
from diagrams.wiring.scenario import build_scenario_diagram
from diagrams.config import ScenarioConfig
from diagrams.results.contact_metrics import ContactLog, ContactResult, joint_contact_metrics
from diagrams.results.metrics import FullResult
from diagrams.run.calibration import CALIBRATION_SEED_OFFSET, CalibrationTarget, two_link_target
from diagrams.errors import SimulationDiverged
from diagrams.run.simulate import read_joint_loop, run_scenario_diagram
from systems.contact_learning import ContactConfig, contact_oracle_gain
from systems.lmi import CertificateError, LmiInfeasibleError
from systems.lmi_bounds import describe
from systems.robot import RobotModel

# ----------------------------------------------------------------------------------------------
# running
# ----------------------------------------------------------------------------------------------
def run_contact_once(config: ScenarioConfig, contact: ContactConfig, design, model, controller: str = "dob",
                     include_oracle: bool | None = None, duration: float | None = None, quiet: bool = True,
                     label: str = "contact", robot: RobotModel | None = None) -> ContactResult:
    """Build the contact diagram of ``config``'s robot (``robot``: the loaded URDF arm, else the two-link
    arm) with the contact settings ``contact`` through
    :func:`diagrams.wiring.scenario.build_scenario_diagram` and simulate it for ``duration`` (default
    ``config.duration``); ``controller``: ``"dob"`` or ``"pd"`` on the learned loop.

    Stops with :class:`systems.impedance.LearnerDivergedError` (a learner failed),
    :class:`diagrams.run.simulate.SimulationDiverged` (a plant or state exploded) or
    :class:`systems.arm.UnreachableError` (the reference left the workspace); never returns NaNs.
    """
    if controller not in ("dob", "pd"):
        raise ValueError(f"controller must be 'dob' or 'pd', got {controller!r}")
    duration = config.duration if duration is None else float(duration)
    scenario = config if contact == config.contact else dataclasses.replace(config, contact=contact)
    diagram, handles = build_scenario_diagram(scenario, design, model, (controller,), "contact", include_oracle, robot)
    context, wall = run_scenario_diagram(diagram, config, duration, label, quiet)
    result = collect_contact(config, contact, handles, context, int(round(duration / config.T)),
                             design, model, wall)
    check_finite_contact(result, config.T)
    return result


def check_finite_contact(result: ContactResult, T: float) -> None:
    """Raise :class:`SimulationDiverged` naming the loop, signal and sample of the first non-finite
    value of ``result``'s logs (``T`` [s] the sample period)."""
    for name, log in result.loops.items():
        for signal in ("x", "xr", "fe", "fe_measured", "gain"):
            values = getattr(log, signal)
            if not np.all(np.isfinite(values)):
                k = int(np.flatnonzero(~np.isfinite(values.reshape(len(values), -1)).all(axis=1))[0])
                raise SimulationDiverged(f"non-finite {signal} of the {name} contact loop at sample {k}",
                                         k * T, f"policy_{name}", signal)


def _rows(sink, context, start: int, n: int) -> np.ndarray:
    data = sink.FindLog(context).data().T
    rows = data[start:start + n]
    if len(rows) < n:                     # the run ended at the last sample: repeat it
        rows = np.vstack([rows, np.repeat(rows[-1:], n - len(rows), axis=0)])
    return rows


def contact_log(loop, context, n: int, m: int) -> ContactLog:
    """The :class:`ContactLog` of one contact ``loop`` (its loggers in ``context``): ``n`` samples, an
    exosystem of ``m`` states (module docstring: the sensor's reading of sample k is the row logged at (k+1)T)."""
    n_a = loop.penetration_log.get_input_port().size()
    return ContactLog(
        x=_rows(loop.penetration_log, context, 0, n), xr=_rows(loop.next_reference_log, context, 0, n),
        fe=_rows(loop.average_force_log, context, 1, n), fe_measured=_rows(loop.measured_force_log, context, 1, n),
        gain=_rows(loop.gain_log, context, 0, n).reshape(n, n_a, 1 + m),
        exploration=_rows(loop.exploration_log, context, 0, n),
        joint=read_joint_loop(loop.joint, context, n), q_reference=_rows(loop.joint_reference_log, context, 0, n))


def collect_contact(config, contact, handles: ContactHandles, context, n: int, design, model, wall: float
                    ) -> ContactResult:
    """Logs -> per-sample arrays. Loggers publish at kT before the updates at kT, so the sensor's
    reading of sample k (interval [kT, (k+1)T]) is the row logged at (k+1)T. The learned axes
    (n_a: the width of the penetration log; names ``handles.axes`` on a URDF arm, else x, y) and the
    joints (the width of the joint logs) come from the logs."""
    m = config.exosystem.m
    n_a = handles.loops["learned"].penetration_log.get_input_port().size()
    sigma = _rows(handles.sigma_log, context, 0, n).reshape(n, n_a, m)
    loops = {name: contact_log(loop, context, n, m) for name, loop in handles.loops.items()}
    parameters = _rows(handles.loops["learned"].parameters_log, context, 0, n)
    Ce, Ke = parameters[:, :n_a], parameters[:, n_a:]
    learner = config.learner
    Wd, Ud = config.exosystem.Wd_matrix, config.exosystem.Ud_matrix
    memo: dict = {}

    def oracle(c, s):
        key = (float(c), float(s))
        if key not in memo:
            memo[key] = contact_oracle_gain(c, s, config.T, learner.S, learner.R, learner.gamma, Wd, Ud)
        return memo[key]

    oracle_gain = np.array([[oracle(Ce[k, i], Ke[k, i]) for i in range(n_a)] for k in range(n)])
    return ContactResult(config=config, contact=contact, t=np.arange(n) * config.T, sigma=sigma, Ce=Ce, Ke=Ke,
                         oracle_gain=oracle_gain, loops=loops, design=design, model=model, wall_s=wall,
                         axes=getattr(handles, "axes", None))


@dataclass
class ContactEpisode(FullResult):
    """One contact run in the shape :mod:`diagrams.run.calibration` reads (``loops`` holds the learned
    loop's joint log under the controller's name, ``"pd"`` or ``"dob"``; ``reference`` q_bar_r(k),
    ``cartesian.t``); ``contact_result`` is the whole :class:`ContactResult`."""

    contact_result: ContactResult | None = None


def contact_target(config: ScenarioConfig, contact: ContactConfig, base: CalibrationTarget | None = None,
                   robot: RobotModel | None = None, run=None) -> CalibrationTarget:
    """The calibration target of contact mode: the robot's model and LMI design (``base``, default
    the two-link arm's :func:`diagrams.run.calibration.two_link_target`; a URDF arm: its
    ``diagrams.run.robot_run.robot_target`` and the loaded ``robot``) with episodes of the contact
    diagram. Another episode (``episode.exploration.seed`` moved by ``CALIBRATION_SEED_OFFSET``) moves
    the contact learner's ``exploration_seed`` by the same offset: another exploration sequence,
    another force history and lumped disturbance. The oracle twin runs only in the certified run.
    ``run``: the episode runner, :func:`run_contact_once`'s signature (default it; over LCM
    ``diagrams.run.lockstep.run_lcm_contact_once``)."""
    base = two_link_target(config) if base is None else base
    run = run_contact_once if run is None else run

    def run_once(episode, design, controllers, include_lqr, quiet, duration=None, label="contact"):
        controller = "pd" if tuple(controllers or ()) == ("pd",) else "dob"
        offset = episode.exploration.seed - config.exploration.seed
        seeded = dataclasses.replace(contact, exploration_seed=contact.exploration_seed + offset)
        result = run(episode, seeded, design, base.model, controller,
                     include_oracle=None if include_lqr else False, duration=duration, quiet=quiet, label=label,
                     robot=robot)
        learned = result.loops["learned"]
        metrics = joint_contact_metrics(result) if controller == "dob" else {}
        return ContactEpisode(config=episode, cartesian=SimpleNamespace(t=result.t), reference=learned.q_reference,
                              loops={controller: learned.joint}, design=design, model=base.model,
                              wall_s=result.wall_s, metrics=metrics, contact_result=result)

    return dataclasses.replace(base, run_once=run_once, record=None)   # the force depends on the arm: live runs only


def calibration_config(config: ScenarioConfig, contact: ContactConfig) -> ScenarioConfig:
    """``config`` with ``dob.calibration_duration`` = ``contact.calibration_duration`` (at most the
    run) when the scenario does not set it: the length of the calibration episodes."""
    if config.dob.calibration_duration is not None:
        return config
    duration = min(contact.calibration_duration, config.duration)
    return dataclasses.replace(config, dob=dataclasses.replace(config.dob, calibration_duration=duration))


def conclude_contact(config: ScenarioConfig, contact: ContactConfig, calibrated: ScenarioConfig,
                     target: CalibrationTarget, episode: ContactEpisode) -> ContactResult:
    """The :class:`ContactResult` of the certified run ``episode`` of
    :func:`diagrams.run.calibration.run_calibrated` on ``target`` (:func:`contact_target` of
    ``calibrated`` = :func:`calibration_config`): bounds, LMI design, the certificate's hypotheses
    (a)-(d) checked on its learned loop (docs/certificate.md), with the contact learner's calibration
    seed and, when (c) failed after a calibration, why. ``result.metrics["joint"]`` carries the verdict
    and its reasons."""
    result = episode.contact_result
    result.config = config
    calibration = episode.calibration
    joint = dict(episode.metrics)
    if calibration["source"] == "calibration":
        seed = contact.exploration_seed + CALIBRATION_SEED_OFFSET
        calibration["calibration_episode"] = {"contact_exploration_seed": seed}
        joint["bounds_source"] = (f"calibration on another episode (contact exploration seed {seed}; the certified "
                                  f"run has seed {contact.exploration_seed}): PD and DOB runs, x dob.margin")
    if "calibration_warning" in calibration:
        joint["calibration_warning"] = calibration["calibration_warning"]
    if calibration["source"] == "calibration" and any(
            reason.startswith("(c)") for reason in joint.get("certificate_reasons", [])):
        joint["certificate_reasons"] += [_calibration_coverage(calibration, calibrated, joint["certificate"]),
                                         _covering_design(target, joint["certificate"], calibrated)]
    result.calibration = calibration
    result.metrics = {"joint": {**joint, "calibration": calibration}}
    return result


def _calibration_coverage(calibration: dict, config: ScenarioConfig, record: dict) -> str:
    """Why (c) failed after a calibration: what the calibration measured over how much of the run,
    against what the certified run reached (``record``: :func:`diagrams.results.certificate.check_run`;
    its bounds are numbers (2-norms) or lists (per joint), as the certificate's form)."""
    last = [step for step in calibration["iterations"] if step["run"].startswith(("dob_calibration", "pd_calibration"))]
    step = last[-1]
    return (f"(c) the calibration episode covered {config.dob.calibration_duration:g} s of the {config.duration:g} s run "
            f"(contact.calibration_duration or dob.calibration_duration) and measured max |w| = "
            f"{describe(step['wbar_measured'])}, max |delta| = {describe(step['dbar_measured'])} N m ({step['run']}); "
            f"the certified run reached {describe(record['wbar_after_entry'])} and "
            f"{describe(record['dbar_after_entry'])} N m")


def _covering_design(target: CalibrationTarget, record: dict, config: ScenarioConfig) -> str:
    """Whether a design covers the certified run: the LMI at ``dob.margin`` x the run's own bounds (2-norms or
    per joint, as the run's certificate), its unmatched parts after entry included."""
    margin = config.dob.margin
    wbar, dbar = (margin * np.asarray(record[key], dtype=float) for key in ("wbar_after_entry", "dbar_after_entry"))
    ebar = margin * record.get("unmatched_F_max_after_entry", record["unmatched_F_max"])
    rbar = margin * record.get("reference_unmatched_max_after_entry", 0.0)
    bounds = (f"wbar = {describe(wbar)}, dbar = {describe(dbar)} N m, ebar = {ebar:.3g}, rbar = {rbar:.3g} "
              f"(dob.margin x the run's)")
    try:
        design = target.design(wbar if wbar.ndim else float(wbar), dbar if dbar.ndim else float(dbar), ebar, rbar=rbar)
    except (LmiInfeasibleError, CertificateError):
        return f"(c) no design for this run: the LMI is infeasible at the arm's torque limits for {bounds}"
    return (f"(c) the LMI is feasible for {bounds} (bound {design.bound:.4g} rad): a calibration as long as the run "
            f"(dob.calibration_duration) could certify it")


def paper_preset_contact(config: ScenarioConfig, contact: ContactConfig, quiet: bool,
                         label: str = "contact (paper preset)") -> ContactResult:
    """The paper's printed gains: no calibration, no LMI, nothing certified."""
    design, model = paper_controller(config)
    result = run_contact_once(config, contact, design, model, quiet=quiet, label=label)
    result.calibration = {"source": "paper_preset"}
    joint = {**joint_contact_metrics(result), "certified": False, "certified_bound": None, "bounds_source": None,
             "initial_state_in_ellipsoid": None, "entry_time_s": None, "unmatched_F_max": None,
             "certificate_reasons": ["no LMI design: the paper's printed gains"]}
    result.metrics = {"joint": {**joint, "calibration": result.calibration}}
    return result

"""The calibration loop of :func:`run_full`: bounds of the lumped disturbance, the LMI design from
them, and the check of the certificate's hypotheses on the certified run (docs/certificate.md).

Bounds must be known before the run they certify. Unless ``config.dob`` gives ``wbar`` and
``dbar`` (an a-priori bound, ``bounds_source = "config"``), they are measured on *another episode*
of the scenario: the same configuration with exploration seed ``seed + CALIBRATION_SEED_OFFSET``
(a different exploration sequence, hence a different reference and lumped disturbance):

0. the Cartesian side of that episode (learner, reference, IK: nothing of it reads the joint loops)
   is simulated once and recorded when the target can replay it (``CalibrationTarget.record``:
   the two-link arm, ``diagrams.run.replay``); the runs below replay that recording (the same joint
   logs as a live run, to integrator round-off);
1. a PD run of that episode measures w(k) = pinv(Gamma) F(k), its change per sample and the
   unmatched part e(k) of F; the design uses ``margin`` x the measured maxima (wbar, dbar floored);
2. a DOB-only run of that episode with the design measures them again (the disturbance depends on
   the gains), from that run's entry sample into the design's ellipsoid on (the samples over which
   the certificate needs them, :func:`after_entry_bounds`); if they exceed the design's bounds, the
   design is redone with ``margin`` x the new measurement and the DOB calibration repeated (at
   most ``max_redesigns`` times);
3. the full scenario (the certified episode) runs once with the last design, and
   :func:`diagrams.results.certificate.check_run` checks every hypothesis on it.

Every step is recorded in ``result.calibration["iterations"]``. The loop is written once for any
arm: a :class:`CalibrationTarget` says how to run one episode and how to design for given bounds
(:func:`two_link_target` here; ``diagrams.run.robot_run.robot_target`` for an arm from a URDF, n
joints, vertex or sector certificate).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable

import numpy as np

from diagrams.wiring.full import design_controller, nominal_model, paper_controller
from diagrams.results.certificate import check_run, measured_bounds
from diagrams.results.metrics import FullResult
from diagrams.results.peak_check import class_measurement, peak_section
from diagrams.run.calibration_bounds import GainBounds, certificate_of_gains, given_bounds
from diagrams.run.replay import ParallelRecording, record_cartesian, replay_once, run_full_once
from systems.lmi import CertificateError, LmiInfeasibleError, default_disturbance_model, design_dob_gains

CALIBRATION_SEED_OFFSET = 1    # the calibration episode: exploration seed + 1
MIN_CALIBRATION_SAMPLES = 3    # transitions k -> k+1 a calibration run needs (w and its change delta)


def check_calibration_duration(config) -> None:
    """Raise ``ValueError`` naming ``duration`` (or ``dob.calibration_duration``) when a calibration
    run would log fewer than ``MIN_CALIBRATION_SAMPLES`` transitions (bounds given in the
    configuration and the paper preset need none)."""
    dob = config.dob
    if dob.preset == "paper" or (dob.wbar is not None and dob.dbar is not None):
        return
    duration = dob.calibration_duration or config.duration
    minimum = (MIN_CALIBRATION_SAMPLES + 1) * config.T
    if duration < minimum - 1e-12:
        field = "dob.calibration_duration" if dob.calibration_duration else "duration"
        raise ValueError(f"{field}: expected at least {minimum:g} s ({MIN_CALIBRATION_SAMPLES + 1} samples of "
                         f"T = {config.T:g} s for the calibration of the DOB bounds), got {duration:g}")


def calibration_episode(config):
    """The scenario with another exploration seed: an episode other than the certified one."""
    exploration = dataclasses.replace(config.exploration, seed=config.exploration.seed + CALIBRATION_SEED_OFFSET)
    return dataclasses.replace(config, exploration=exploration)


@dataclass(frozen=True)
class CalibrationTarget:
    """What the calibration loop needs of one arm.

    ``model``: the controller's nominal model (``Phi``, ``Gamma``, ``gravity_torque``);
    ``run_once(config, design, controllers, include_lqr, quiet, duration, label)``: one simulated
    episode of ``config`` (``design`` None for the PD run) returning a :class:`FullResult`;
    ``design(wbar, dbar, ebar)``: the certified LMI design for those bounds (raises
    ``systems.lmi.LmiInfeasibleError``); ``unmatched_input``: whether that design takes the
    unmatched part of F as its own bounded input ``ebar`` (else it is checked by (b) of
    ``diagrams.results.certificate`` on the run and ``ebar`` stays 0); ``record(config, duration, quiet)``:
    when the target's Cartesian side does not depend on its joint loops, one simulation of it
    (a ``diagrams.run.replay.CartesianRecording``) that ``run_once(..., recording=...)`` replays instead
    of simulating it again (None: every run is live); ``certify(design, wbar, dbar, ebar)``: the
    certificate of ``design``'s gains for per-joint bounds (``wbar``, ``dbar`` (n,) arrays;
    ``diagrams.run.calibration_bounds.per_joint_certificate``; None: only the gains' own certificate).
    """

    model: object
    run_once: Callable
    design: Callable
    unmatched_input: bool = True
    record: Callable | None = None
    certify: Callable | None = None


class CalibrationEpisode:
    """The runs of the calibration episode of ``config`` (:func:`calibration_episode`, over
    ``dob.calibration_duration`` or the run): with ``target.record`` its Cartesian side is simulated
    once, at the first run, and every run replays that recording."""

    def __init__(self, config, target: CalibrationTarget, quiet: bool):
        self.config = calibration_episode(config)
        self.duration = config.dob.calibration_duration or config.duration
        self.target, self.quiet = target, quiet
        self._recording = None

    def run(self, design, controllers: tuple[str, ...], what: str) -> FullResult:
        """One run of the episode with ``design`` and ``controllers``, labelled ``calibration (what,
        other episode)[, replay]``."""
        if self.target.record is None:
            return self.target.run_once(self.config, design, controllers, False, self.quiet, duration=self.duration,
                                        label=f"calibration ({what}, other episode)")
        if self._recording is None:
            self._recording = self.target.record(self.config, self.duration, self.quiet)
        return self.target.run_once(self.config, design, controllers, False, self.quiet, duration=self.duration,
                                    label=f"calibration ({what}, other episode), replay", recording=self._recording)


def two_link_target(config) -> CalibrationTarget:
    """The paper's arm (``diagrams.wiring.full``): vertex LMI with the unmatched input; runs of a recorded
    episode replay its Cartesian side (``diagrams.run.replay``)."""
    model = nominal_model(config)

    def run_once(episode, design, controllers, include_lqr, quiet, duration=None, label="full scenario",
                 recording=None):
        if recording is not None:
            return replay_once(episode, design, model, recording, controllers, include_lqr, quiet, duration=duration,
                               label=label)
        return run_full_once(episode, design, model, controllers, include_lqr, quiet, duration=duration, label=label)

    def record(episode, duration, quiet):
        return record_cartesian(episode, duration, include_lqr=False, quiet=quiet,
                                label="calibration episode (Cartesian, recorded)")

    def design(wbar, dbar, ebar, rbar: float = 0.0):
        return design_for(config, model, wbar, dbar, ebar, rbar=rbar)

    def certify(gains, wbar, dbar, ebar, rbar: float = 0.0):
        return design_for(config, model, wbar, dbar, ebar, K1=gains.K1, rbar=rbar)

    return CalibrationTarget(model, run_once, design, record=record, certify=certify)


def design_for(config, model, wbar, dbar, ebar: float = 0.0, K1=None, rbar: float = 0.0):
    """Certified LMI design for the scenario's disturbance model with bounds wbar, dbar [N m] (numbers:
    2-norms; (n,) arrays: per joint), ebar (unmatched part of F) and rbar (the reference's unmatched
    part, ``diagrams.results.certificate.reference_mismatch``; state units); ``K1``: the certificate of
    given gains. Without ebar, rbar and K1 it is :func:`diagrams.wiring.full.design_controller`."""
    if ebar == 0.0 and rbar == 0.0 and K1 is None:
        return design_controller(config, model, wbar, dbar)
    Wf, Uf, K2, V2, K3 = default_disturbance_model(model.Gamma, config.dob.observer_pole)
    return design_dob_gains(model.Phi, model.Gamma, Wf, Uf, K2, V2, tau_max=config.dob.tau_max,
                            wbar=wbar, dbar=dbar, solver=config.dob.solver, K3=K3, ebar=ebar, K1=K1, rbar=rbar)


def claim_start(config) -> int:
    """The sample of ``dob.certify_from_s`` (the first the certificate may be claimed from)."""
    return int(np.ceil(config.dob.certify_from_s / config.T - 1e-9))


def after_entry_bounds(run: FullResult, model, design) -> dict:
    """:func:`measured_bounds` of the DOB loop of a calibration run, with ``wbar_measured`` and
    ``dbar_measured`` taken from the run's entry sample into the design's ellipsoid on, the samples
    over which the certificate needs them (hypothesis (c), docs/certificate.md); the whole-run maxima
    are kept as ``*_whole_run``. A run that never enters keeps the whole-run maxima."""
    start_time = run.config.dob.certify_from_s
    measured = measured_bounds(run.loops["dob"], model, getattr(design, "Wf", None), claim_start(run.config),
                               reference=run.reference)
    record = check_run(run.loops["dob"], run.reference, run.cartesian.t, model, design, start_time)
    measured.update(wbar_measured_whole_run=measured["wbar_measured"], dbar_measured_whole_run=measured["dbar_measured"],
                    entry_sample=record["entry_sample"])
    if record["entry_sample"] is not None and "wbar_after_entry" in record:
        measured.update(wbar_measured=record["wbar_after_entry"], dbar_measured=record["dbar_after_entry"])
    entry = record["entry_sample"] if record["entry_sample"] is not None else claim_start(run.config)
    per_joint = measured_bounds(run.loops["dob"], model, getattr(design, "Wf", None), entry, form="per_joint")
    measured.update(wbar_measured_per_joint=per_joint["wbar_measured"], dbar_measured_per_joint=per_joint["dbar_measured"],
                    peak_class_measured=class_measurement(run.loops["dob"], run.reference, model, design, entry))
    return measured


def _initial_bounds(config, target: CalibrationTarget, episode: CalibrationEpisode) -> GainBounds:
    """The gains' wbar, dbar from the configuration (2-norms; a list: its 2-norm), or from a PD run of
    the calibration episode (``diagrams.run.calibration_bounds``)."""
    dob = config.dob
    wbar, dbar = given_bounds(dob, target.model.Gamma.shape[1])
    if wbar is not None and dbar is not None:
        rbar = float(dob.rbar) if dob.rbar is not None and target.unmatched_input else 0.0
        return GainBounds(float(np.linalg.norm(np.atleast_1d(wbar))), float(np.linalg.norm(np.atleast_1d(dbar))),
                          0.0, "config", rbar=rbar)
    duration = episode.duration
    pd_run = episode.run(None, ("pd",), "PD")
    measured = measured_bounds(pd_run.loops["pd"], target.model, start=claim_start(config), reference=pd_run.reference)
    bounds = GainBounds(0.0, 0.0, 0.0, "calibration")
    bounds.inflate(dob, measured, floors=True, unmatched_input=target.unmatched_input)
    bounds.iterations.append({"run": "pd_calibration", "duration_s": duration, **measured,
                              "wbar_design": bounds.wbar, "dbar_design": bounds.dbar, "ebar_design": bounds.ebar,
                              "rbar_design": bounds.rbar})
    return bounds


def _candidate_bounds(bounds: GainBounds, previous: tuple[float, float] | None) -> list[tuple[float, float]]:
    """Bounds to try in order when the requested ones are infeasible.

    Bounds given in the config are not moved. On the first design: 1.0 .. 0.25 x the request (the
    margin, a floor or tau_max made it infeasible). On a redesign: geometrically towards the
    previous feasible bounds (the measurement was taken under the previous, too aggressive gains).
    """
    wbar, dbar = bounds.wbar, bounds.dbar
    if bounds.source == "config":
        return [(wbar, dbar)]
    if previous is None:
        return [(wbar * f, dbar * f) for f in (1.0, 0.9, 0.75, 0.5, 0.25)]
    return [(wbar, dbar)] + [(previous[0] ** (1 - t) * wbar ** t, previous[1] ** (1 - t) * dbar ** t)
                             for t in (0.5, 0.25)]


def _feasible_design(target: CalibrationTarget, bounds: GainBounds, previous, attempt: int):
    """The first feasible design among :func:`_candidate_bounds` (bounds updated to it), or
    (None, the last error). A solution that fails the numpy re-check (``CertificateError``) counts
    as no certified design at those bounds, like an infeasible LMI."""
    last_error = None
    for w_try, d_try in _candidate_bounds(bounds, previous):
        try:
            design = target.design(w_try, d_try, bounds.ebar, **bounds.unmatched())
        except (LmiInfeasibleError, CertificateError) as error:
            last_error = error
            continue
        if (w_try, d_try) != (bounds.wbar, bounds.dbar):
            bounds.iterations.append({"run": f"backoff_{attempt}", "infeasible_wbar": bounds.wbar,
                                      "infeasible_dbar": bounds.dbar, "wbar_design": w_try, "dbar_design": d_try})
        bounds.wbar, bounds.dbar = w_try, d_try
        return design, None
    return None, last_error


def _calibrated_design(config, target: CalibrationTarget, bounds: GainBounds, episode: CalibrationEpisode,
                       max_redesigns: int):
    """Design, check it on a DOB run of the calibration episode, redesign while the measurement
    exceeds the bounds; returns (design, reason it is not validated or None). When a redesign is
    infeasible the bounds (wbar, dbar, ebar and rbar) go back to those of the design that is kept."""
    previous, previous_ebar, previous_rbar, design = None, 0.0, 0.0, None
    for attempt in range(max_redesigns + 1):
        candidate, error = _feasible_design(target, bounds, previous, attempt)
        if candidate is None:
            if design is None:
                raise error
            bounds.iterations.append({"run": f"infeasible_{attempt}", "infeasible_wbar": bounds.wbar,
                                      "infeasible_dbar": bounds.dbar, "infeasible_ebar": bounds.ebar})
            (bounds.wbar, bounds.dbar), bounds.ebar, bounds.rbar = previous, previous_ebar, previous_rbar
            return design, (f"the LMI is infeasible for the calibrated bounds; the run kept the last feasible design "
                            f"(wbar = {previous[0]:.4g}, dbar = {previous[1]:.4g} N m, ebar = {previous_ebar:.4g})")
        design, previous, previous_ebar, previous_rbar = candidate, (bounds.wbar, bounds.dbar), bounds.ebar, bounds.rbar
        if bounds.source == "config":
            return design, None
        why = "first design" if attempt == 0 else f"redesign {attempt}"
        run = episode.run(design, ("dob",), f"DOB, {why}")
        measured = after_entry_bounds(run, target.model, design)
        ok = bounds.covers(measured, target.unmatched_input)
        bounds.iterations.append({"run": f"dob_calibration_{attempt}", **measured, "wbar_design": bounds.wbar,
                                  "dbar_design": bounds.dbar, "ebar_design": bounds.ebar, "rbar_design": bounds.rbar,
                                  "measured_within_design": ok})
        if ok:
            return design, None
        if attempt < max_redesigns:
            bounds.inflate(config.dob, measured, floors=False, unmatched_input=target.unmatched_input)
    return design, "the calibration episode still exceeded the design bounds after the last redesign"


def _paper_preset_run(config, controllers, include_lqr: bool, quiet: bool, recording=None) -> FullResult:
    """The paper's printed gains on the real arm: no calibration, no LMI, nothing certified."""
    gains, model = paper_controller(config)
    if recording is None:
        result = run_full_once(config, gains, model, controllers, include_lqr, quiet,
                               label="full scenario (paper preset)")
    else:
        result = replay_once(config, gains, model, recording, controllers, include_lqr, quiet,
                             label="full scenario (paper preset), replay")
    result.calibration = {"source": "paper_preset", "iterations": [], **gains.summary()}
    result.metrics["certified"] = False
    result.metrics["bounds_source"] = None
    result.metrics["certificate_reasons"] = ["no LMI design: the paper's printed gains"]
    return result


def run_full(config, controllers=None, include_lqr: bool = True, quiet: bool = True, max_redesigns: int = 2,
             recording=None, parallel: bool = False) -> FullResult:
    """Calibrate the DOB bounds on another episode, design, run the full scenario and check the
    certificate's hypotheses on it (module docstring); ``result.calibration`` records every step.

    ``recording``: the Cartesian side of this scenario's run (``FullResult.recording`` of a run of
    the same scenario with other joint-side settings, e.g. another DOB design or the paper preset;
    ``diagrams.run.replay.CartesianRecording.check``): the run replays it instead of simulating it again
    (the calibration episode is another episode and is recorded on its own).

    ``parallel``: record this scenario's Cartesian side in a second process while the calibration
    runs here (:class:`diagrams.run.replay.ParallelRecording`), then replay it; the logs are those of
    the live run to integrator round-off (tests/test_replay.py). For a machine with a core to spare (the
    paper's main job); a pool of scenario workers should leave it off. The worker is a spawned
    process: a calling script needs the ``if __name__ == "__main__":`` guard. ``metrics["recording"]``
    says where the certified run's Cartesian side came from (``"parallel"``, or ``"live"`` with the
    reason: the worker's exception, also printed as a ``note:`` line)."""
    if config.dob.preset == "paper":
        return _paper_preset_run(config, controllers, include_lqr, quiet, recording)
    return run_calibrated(config, two_link_target(config), controllers, include_lqr, quiet, max_redesigns,
                          recording=recording, parallel_recorder=record_cartesian if parallel else None)


def run_calibrated(config, target: CalibrationTarget, controllers=None, include_lqr: bool = True,
                   quiet: bool = True, max_redesigns: int = 2, label: str = "full scenario", recording=None,
                   parallel_recorder=None) -> FullResult:
    """The loop of the module docstring for any arm: bounds (config or the calibration episode),
    design, the certified run of ``config`` with ``controllers`` (replaying ``recording`` when given,
    see :func:`run_full`), and the hypotheses checked on it.

    ``parallel_recorder(config, duration, include_lqr, quiet)``: a module-level recording function
    (``diagrams.run.replay.record_cartesian``, ``diagrams.run.robot_run.record_robot_cartesian``):
    when given, no ``recording`` is given and the target replays, the certified run's Cartesian side
    is recorded by it in a second process during the calibration (:class:`ParallelRecording`; stopped
    when the calibration stops with an error) and replayed, and ``metrics["recording"]`` says where
    it came from."""
    if recording is not None and target.record is None:
        raise ValueError("recording: this target's runs cannot replay a recording (its runs are live only)")
    worker = None
    if parallel_recorder is not None and recording is None and target.record is not None:
        worker = ParallelRecording(config, include_lqr, parallel_recorder)
    try:
        episode = CalibrationEpisode(config, target, quiet)
        bounds = _initial_bounds(config, target, episode)
        design, reason = _calibrated_design(config, target, bounds, episode, max_redesigns)
        design = certificate_of_gains(config, target, bounds, design)
        if worker is not None:
            recording = worker.result()
        if recording is None:
            result = target.run_once(config, design, controllers, include_lqr, quiet, label=label)
        else:
            result = target.run_once(config, design, controllers, include_lqr, quiet, label=f"{label}, replay",
                                     recording=recording)
    finally:
        if worker is not None:
            worker.close()          # also when the calibration stopped early: nothing is waited for
    _conclude(result, _calibration_record(config, bounds, reason), config)
    if worker is not None:          # where the certified run's Cartesian side came from (a fallback says why)
        result.metrics["recording"] = worker.summary()
    return result


def _calibration_record(config, bounds: GainBounds, reason: str | None) -> dict:
    """``result.calibration``: the steps, the bounds and where they came from, the calibration's verdict."""
    calibration = {"iterations": bounds.iterations, "source": bounds.source, "wbar": bounds.wbar,
                   "dbar": bounds.dbar, "ebar": bounds.ebar, "rbar": bounds.rbar,
                   "calibration_episode": {"exploration_seed": config.exploration.seed + CALIBRATION_SEED_OFFSET}
                   if bounds.source == "calibration" else None}
    if reason is not None:
        calibration["calibration_warning"] = reason
    # the calibration's own verdict: the last DOB calibration run within the kept design's bounds (None: no such run)
    dob_runs = [step for step in bounds.iterations if step["run"].startswith("dob_calibration")]
    calibration["measured_within_design"] = dob_runs[-1]["measured_within_design"] if dob_runs else None
    return calibration


def bounds_source(calibration: dict, config) -> str:
    """What ``metrics.json["joint"]["bounds_source"]`` says."""
    if calibration["source"] == "config":
        return "a-priori: dob.wbar, dob.dbar given in the configuration"
    seed = calibration["calibration_episode"]["exploration_seed"]
    return (f"calibration on another episode (exploration seed {seed}; the certified run has seed "
            f"{config.exploration.seed}): PD and DOB runs, x dob.margin")


def _conclude(result: FullResult, calibration: dict, config) -> None:
    """Check the hypotheses on the DOB loop of the certified run and record the verdict."""
    metrics = result.metrics
    record = check_run(result.loops["dob"], result.reference, result.cartesian.t, result.model, result.design,
                       config.dob.certify_from_s)
    metrics["certificate"] = record
    metrics["bounds_source"] = bounds_source(calibration, config)
    metrics["initial_state_in_ellipsoid"] = record["initial_state_in_ellipsoid"]
    metrics["entry_time_s"] = record["entry_time_s"]
    metrics["unmatched_F_max"] = record["unmatched_F_max"]
    reasons = list(record["reasons"])
    metrics["certified"] = not reasons
    calibration["certified_run_within_design"] = not any(reason.startswith("(c)") for reason in reasons)
    if reasons:
        metrics["certificate_reasons"] = reasons
        # the hypotheses failed: there is no certificate to be inside
        metrics["uncertified_design_bound"] = metrics.pop("certified_bound", None)
        metrics["certified_bound"] = None
        metrics["dob_inside_certified_bound_after_5s"] = False
        metrics["dob_inside_certified_bound_after_entry"] = False
    else:
        metrics["dob_inside_certified_bound_after_entry"] = record["max_error_after_entry"] <= result.design.bound
    calibration["certified"] = metrics["certified"]
    metrics["peak"] = peak_section(result, calibration, config, reasons)
    result.calibration = calibration

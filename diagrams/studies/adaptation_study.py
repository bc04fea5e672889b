"""Where adapting pays: the learner and constant impedances against the oracle over a grid of media.

Two scales, each a grid of media ``Ce(k) = Ce0 (1 + a sin(w k))``, ``Ke(k) = Ke0 r^(cos(w k) / 2)`` (damping
amplitude a as a fraction of Ce0, stiffness range r = max / min around Ke0 in quadrature, rate w in rad per
sample), two periods of w, scored over the second:

- ``paper``: the paper's cascade (Ce0 0.11 N s/m, Ke0 0.4 N/m, S 1, R 0.2; the learner commands the force):
  the learned loop and its LQR twin in the Cartesian diagram (``diagrams.run.simulate.run_cartesian``), one axis;
- ``panda``: the Panda medium of contact mode (Ce0 10 N s/m, Ke0 500 N/m, S 1, R 4e-8, set point 6 mm, the
  robot contact defaults): the contact learner and its oracle twin on the sampled model
  (``diagrams.wiring.sampled_contact``: the tip reaches each reference; no arm, no force-estimate noise).

Per medium (:func:`run_medium`): the learner's oracle-criterion ratio (its logged gains frozen at each sample)
and realized-cost ratio (against its twin), the baselines of ``diagrams.results.baselines`` (best constant in
hindsight, mean-environment design, misestimated designs) and the fraction of designs for the mean environment
misestimated by :data:`GUESS_FACTORS` (0.1x .. 10x, Ke and Ce together) that are unstable somewhere. Besides the
grid, :data:`MATERIALS`: a tool moving between two materials (``systems.environment.AlternatingProfile``).
Entry point ``scripts/study_adaptation.py``; results in docs/adaptation_study.md.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from diagrams.config import ScenarioConfig, config_from_dict, config_to_dict
from diagrams.config.scenario import PHYSICAL_CONTACT_DEFAULTS
from diagrams.results.baselines import CRITERION_STRIDE, baselines_table, cascade_axis_baselines, exploration_units
from diagrams.run.monitor import Progress, simulate
from diagrams.run.simulate import run_cartesian
from diagrams.wiring.sampled_contact import build_sampled_contact_diagram
from systems.constant_policy import BaselineProblem, plant_radius
from systems.environment import AlternatingProfile, CallableProfile, Profile
from systems.fixed_impedance import SampledContact, contact_baseline_problem
from diagrams.errors import SimulationDiverged
from systems.impedance import LearnerDivergedError
from systems.qlearning import EnvironmentGuess

#: the guesses whose fraction of unstable designs is reported: the window's mean environment times these
GUESS_FACTORS = tuple(float(v) for v in np.geomspace(0.1, 10.0, 21))
T = 0.01
LEARNER_ERRORS = (LearnerDivergedError, SimulationDiverged)
#: the grid per scale: damping amplitudes a (fraction of Ce0), stiffness ranges r (max / min), rates w
GRID = {"paper": ((0.0, 0.45, 0.1 / 0.11), (1.0, 3.0, 10.0), (5e-4, 2e-3)),
        "panda": ((0.0, 0.4, 0.8), (1.0, 3.0, 10.0), (5e-4, 2e-3))}
#: a tool moving between two materials: the scale's nominal medium and one 10 times stiffer, for 30 s or 120 s each
MATERIALS = (("paper", 10.0, 12000), ("panda", 10.0, 3000), ("panda", 10.0, 12000))


@dataclasses.dataclass(frozen=True)
class Scale:
    """A scale's nominal medium (Ce0 [N s/m], Ke0 [N/m]) and its scenario overrides (nested as JSON)."""

    name: str
    mode: str                  # "paper" (cascade) or "contact"
    Ce0: float
    Ke0: float
    overrides: dict


SCALES = {
    "paper": Scale("paper", "paper", 0.11, 0.4, {"environment": {"x0": [0.0]}, "exosystem": {"sigma0": [[0.05]]}}),
    "panda": Scale("panda", "contact", 10.0, 500.0, {
        "environment": {"x0": [0.0]}, "exosystem": {"sigma0": [[0.006]]},
        "learner": PHYSICAL_CONTACT_DEFAULTS["learner"],
        "contact": {key: value for key, value in PHYSICAL_CONTACT_DEFAULTS["contact"].items()
                    if key not in ("force_source", "feedforward_filter_hz", "reference_filter_hz")}}),
}


@dataclasses.dataclass(frozen=True)
class Medium:
    """One medium of the study: a grid cell (``kind`` "sinusoid": a, r, w) or two materials in turn
    (``kind`` "materials": the scale's nominal medium Ke0 and one r times stiffer, r Ke0, ``segment`` samples
    each, damping Ce0 (1 + a) in the stiffer one)."""

    scale: str
    damping_fraction: float = 0.0
    stiffness_ratio: float = 1.0
    rate: float = 5e-4
    kind: str = "sinusoid"
    segment: int = 3000
    periods: float = 2.0

    @property
    def n_samples(self) -> int:
        if self.kind == "materials":
            return 4 * self.segment + 1
        return int(math.ceil(self.periods * 2.0 * math.pi / self.rate)) + 1

    @property
    def window(self) -> slice:
        """The second period of a sinusoid; the second half (one segment of each material) otherwise."""
        n = self.n_samples
        if self.kind == "materials":
            return slice(n // 2, n - 1)
        period = int(round(2.0 * math.pi / self.rate))
        return slice(period, 2 * period)

    def profile(self) -> Profile:
        scale = SCALES[self.scale]
        if self.kind == "materials":
            return AlternatingProfile(self.segment, scale.Ce0, scale.Ke0, scale.Ce0 * (1.0 + self.damping_fraction),
                                      scale.Ke0 * self.stiffness_ratio)
        a, r, w = self.damping_fraction, self.stiffness_ratio, self.rate

        def medium(k: int) -> tuple[float, float]:
            return scale.Ce0 * (1.0 + a * math.sin(w * k)), scale.Ke0 * r ** (0.5 * math.cos(w * k))

        medium.__name__ = self.label()
        return CallableProfile(medium)

    def label(self) -> str:
        if self.kind == "materials":
            return (f"{self.scale}: two materials, Ke {SCALES[self.scale].Ke0:g} and x{self.stiffness_ratio:g}, "
                    f"{self.segment} samples each")
        return f"{self.scale}: Ce +-{100 * self.damping_fraction:.0f} %, Ke x{self.stiffness_ratio:g}, w {self.rate:g}"

    def config(self, seed: int = 0) -> ScenarioConfig:
        scale = SCALES[self.scale]
        data = {**scale.overrides, "duration": (self.n_samples - 1) * T, "exploration": {"seed": seed}}
        if scale.mode == "contact":
            data["contact"] = {**data["contact"], "exploration_seed": seed}
        return config_from_dict(ScenarioConfig, data)


def unstable_fraction(problem: BaselineProblem, factors=GUESS_FACTORS) -> float:
    """The fraction of designs for the mean environment misestimated by ``factors`` (Ke and Ce scaled together)
    whose frozen closed loop is unstable at some sample of the window."""
    mean = problem.mean
    unstable = [np.any(plant_radius(problem.plant, problem.design(EnvironmentGuess(f * mean.Ke, f * mean.Ce))) >= 1.0)
                for f in factors]
    return float(np.mean(unstable))


def _paper_run(medium: Medium, seed: int, quiet: bool) -> tuple[dict, BaselineProblem, float]:
    """The learner and its LQR twin in the Cartesian diagram on the medium: (baselines, problem, wall s)."""
    config = medium.config(seed)
    result = run_cartesian(config, quiet=quiet, profile=medium.profile())
    unit = exploration_units(config, len(result.t), 1)[:, 0]
    table, problem = cascade_axis_baselines(result, 0, medium.window, unit)
    return table, problem, result.wall_s


def _rows(sink, context, start: int, n: int) -> np.ndarray:
    return sink.FindLog(context).data().T[start:start + n]


def _contact_run(medium: Medium, seed: int, quiet: bool) -> tuple[dict, BaselineProblem, float]:
    """The contact learner and its oracle twin on the sampled model of the medium: (baselines, problem, wall s)."""
    config = medium.config(seed)
    diagram, handles = build_sampled_contact_diagram(config, medium.profile())
    # half a sample more: the loggers' last row (the force of the last sample) is in the logs for sure
    simulator, wall = simulate(diagram, config.duration + 0.5 * T, Progress(config.duration, medium.label(), quiet),
                               monitor=config)
    context, n, learner = simulator.get_context(), medium.n_samples - 1, config.learner
    sigma = _rows(handles.sigma_log, context, 0, n)
    logs = {name: {"x": _rows(loop.position_log, context, 0, n)[:, 0],
                   "force": _rows(loop.force_log, context, 1, n)[:, 0],
                   "gain": _rows(loop.gain_log, context, 0, n), "exploration": _rows(loop.exploration_log, context, 0, n)}
            for name, loop in handles.loops.items()}
    parameters = _rows(handles.loops["learned"].parameters_log, context, 0, n)
    Ud = config.exosystem.Ud_matrix[0]
    cost = {name: learner.S * (log["x"] - sigma @ Ud) ** 2 + learner.R * log["force"] ** 2 for name, log in logs.items()}
    window = medium.window
    ratio = float(np.sum(cost["learned"][window]) / np.sum(cost["oracle"][window]))
    contact = config.contact
    sampled = SampledContact(parameters[:, 0], parameters[:, 1], logs["learned"]["exploration"][:, 0], sigma, T,
                             learner.S, learner.R, learner.gamma, config.exosystem.Wd_matrix,
                             config.exosystem.Ud_matrix, float(config.environment.x0[0]), contact.max_step_m,
                             contact.max_step_change_m)
    problem = contact_baseline_problem(sampled, window, CRITERION_STRIDE, logs["oracle"]["gain"])
    return baselines_table(problem, window, logs["learned"]["gain"], learner.method, ratio), problem, wall


def run_medium(medium: Medium, seed: int = 0, quiet: bool = True) -> dict:
    """One row of the study: the medium, the learner's and the constants' ratios, the fraction of unstable
    designs, the run's wall time."""
    run = _paper_run if SCALES[medium.scale].mode == "paper" else _contact_run
    table, problem, wall = run(medium, seed, quiet)
    return {"medium": dataclasses.asdict(medium), "label": medium.label(), "seed": seed, "wall_s": wall,
            "mean_environment": {"Ke": problem.mean.Ke, "Ce": problem.mean.Ce},
            "unstable_fraction": unstable_fraction(problem), "baselines": table}


def study_media(quick: bool = False) -> list[Medium]:
    """The grid of both scales, then the materials media; ``quick``: the paper rate's corners and one
    materials medium per scale (the smoke run)."""
    media = []
    for scale, (fractions, ratios, rates) in GRID.items():
        for rate in rates[:1] if quick else rates:
            for a in (fractions[0], fractions[-1]) if quick else fractions:
                for r in (ratios[0], ratios[-1]) if quick else ratios:
                    media.append(Medium(scale, a, r, rate))
    materials = MATERIALS[:2] if quick else MATERIALS
    return media + [Medium(scale, 0.0, ratio, kind="materials", segment=segment) for scale, ratio, segment in materials]


def run_study(media: list[Medium], seed: int = 0, log=print) -> list[dict]:
    """Every medium in turn (labelled progress through ``log``); a learner stopped by a documented error is
    recorded with its message (``learner_error``) and its medium's constants without it."""
    rows = []
    for index, medium in enumerate(media, 1):
        try:
            row = run_medium(medium, seed)
        except LEARNER_ERRORS as error:
            row = {"medium": dataclasses.asdict(medium), "label": medium.label(), "seed": seed,
                   "learner_error": f"{type(error).__name__}: {error}"}
        rows.append(row)
        log(f"[adaptation study {index}/{len(media)}] {medium.label()}: {summary(row)}")
    return rows


def summary(row: dict) -> str:
    """``learner 1.000, best constant 1.018, mean environment unstable, unstable designs 29 %`` (criterion)."""
    if "learner_error" in row:
        return f"learner stopped: {row['learner_error']}"
    table = row["baselines"]

    def ratio(name: str) -> str:
        entry = table[name]
        return "unstable" if not entry["stable"] else f"{entry['oracle_criterion_ratio']:.4f}"

    return (f"learner {ratio('learned_loop')}, best constant {ratio('best_constant')}, mean environment "
            f"{ratio('mean_environment')}, unstable designs {100 * row['unstable_fraction']:.0f} % ({row['wall_s']:.1f} s)")


def study_configuration(media: list[Medium], seed: int) -> dict:
    """metrics.json's ``config``: the scales' scenarios, the grid, the guesses, the criterion's stride."""
    return {"seed": seed, "grid": {k: [list(v) for v in g] for k, g in GRID.items()},
            "materials": [list(m) for m in MATERIALS], "guess_factors": list(GUESS_FACTORS),
            "criterion_stride_samples": CRITERION_STRIDE, "T": T,
            "scales": {name: {"Ce0": s.Ce0, "Ke0": s.Ke0, "mode": s.mode,
                              "scenario": config_to_dict(Medium(name).config(seed))} for name, s in SCALES.items()},
            "media": [dataclasses.asdict(m) for m in media]}

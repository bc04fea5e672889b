"""Faults, hard cases and Monte-Carlo evidence (``docs/robustness.md``).

- :data:`FAULT_SCENARIOS`: named scenario options (force-sensor noise / dropouts, a step of Ke or
  Ce mid-run, 10x faster environment, long actuator saturation, payload mid-run, exploration off,
  the paper's learner, the paper's DOB preset), each a function ``(base ScenarioConfig) ->
  ScenarioConfig``.
- :func:`run_guarded`: runs a scenario and returns an :class:`Outcome`: either a valid result
  (finite, with metrics) or one of the documented errors (:data:`DOCUMENTED_ERRORS`) with its
  message. Anything else is a bug and propagates.
- :func:`reconvergence`: time for the learner to re-reach 5 % of the LQR gain after a step.
- :func:`sample_scenario`, :func:`monte_carlo_run`, :func:`run_monte_carlo`, :func:`summarise`:
  the seeded Monte-Carlo study of ``scripts/robustness.py``.
"""
from __future__ import annotations

import dataclasses
import math
import time
import traceback
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from diagrams.config import DisturbanceConfig, EnvironmentConfig, FaultConfig, ScenarioConfig
from diagrams.run.calibration import run_full
from diagrams.run.replay import record_cartesian
from diagrams.errors import SimulationDiverged
from diagrams.results.metrics import gain_relative_error
from systems.arm import ArmParameters, UnreachableError
from systems.impedance import LearnerDivergedError
from systems.lmi import CertificateError, LmiInfeasibleError
from systems.qlearning import ExplorationConfig
from diagrams.wiring.full import CONTROLLERS as ALL

#: errors a run may end with, each naming time / block / signal or the data at fault
DOCUMENTED_ERRORS = (SimulationDiverged, LearnerDivergedError, UnreachableError, LmiInfeasibleError,
                     CertificateError)

RECONVERGENCE_TOLERANCE = 0.05
RECONVERGENCE_HOLD = 100          # samples the error must stay below the tolerance (1 s at T = 0.01)


# ----------------------------------------------------------------------------------------------
# fault scenarios
# ----------------------------------------------------------------------------------------------
def _replace(config: ScenarioConfig, **sections) -> ScenarioConfig:
    changes = {}
    for name, values in sections.items():
        current = getattr(config, name)
        changes[name] = dataclasses.replace(current, **values) if isinstance(values, dict) else values
    return dataclasses.replace(config, **changes)


def _step_k(config: ScenarioConfig) -> int:
    return int(round(0.5 * config.duration / config.T))


FAULT_SCENARIOS: dict[str, Callable[[ScenarioConfig], ScenarioConfig]] = {
    # the controllers' force measurement: Gaussian noise (~3x the RMS of the learned force) plus 20 %
    # dropouts (held last value); the plant and the learner get the true force
    "force_noise_dropout": lambda c: _replace(c, faults={"force_noise_std": 0.05, "force_dropout_probability": 0.2,
                                                         "seed": 1}),
    # stiffness 0.4 -> 1.2 N/m at mid-run
    "step_Ke": lambda c: _replace(c, environment={"kind": "step", "step_k": _step_k(c), "Ce_offset": 0.11,
                                                  "Ke": 0.4, "Ce_after": 0.11, "Ke_after": 1.2}),
    # damping 0.11 -> 0.6 N s/m at mid-run
    "step_Ce": lambda c: _replace(c, environment={"kind": "step", "step_k": _step_k(c), "Ce_offset": 0.11,
                                                  "Ke": 0.4, "Ce_after": 0.6, "Ke_after": 0.4}),
    # eq. (69) with 10x the paper's rate (one period in 12.6 s instead of 125.7 s)
    "fast_environment": lambda c: _replace(c, environment={"kind": "sinusoid", "Ce_rate": 5e-3}),
    # feedback limit 0.3 N m against a lumped disturbance of ~0.37 N m (2x the default external
    # torque): saturated ~20 % of the time in stretches of ~1 s. The calibrated bounds make the LMI
    # infeasible (see "saturation_calibrated"), so the design uses given bounds wbar = 0.1,
    # dbar = 0.02 below the measured ones: a valid run whose certificate does not apply.
    "saturation": lambda c: _replace(c, dob={"tau_max": 0.3, "wbar": 0.1, "dbar": 0.02},
                                     disturbance={"amplitude": (0.2, 0.1)}),
    # a 10x external torque with calibrated bounds: the margin makes the first LMI infeasible, the
    # back-off (0.9 x the bounds) is feasible and the run's measurement stays inside it: certified
    "saturation_calibrated": lambda c: _replace(c, dob={"tau_max": 2.0}, disturbance={"amplitude": (1.0, 0.5)}),
    # the same torque with tau_max = 0.5 N m: no bound down to 0.25 x the measured one is feasible,
    # the documented outcome is LmiInfeasibleError (before any DOB simulation)
    "saturation_uncertifiable": lambda c: _replace(c, dob={"tau_max": 0.5}, disturbance={"amplitude": (1.0, 0.5)}),
    # 0.2 kg at the tip of the true arms at mid-run (the controllers are not told)
    "payload": lambda c: _replace(c, faults={"payload_mass": 0.2, "payload_time": 0.5 * c.duration}),
    # no exploration at all: the learner must not blow up (it holds L0: nothing identifies H_uu, and
    # unexcited refusals do not count towards max_rejections)
    "exploration_off": lambda c: _replace(c, exploration={"kind": "none"}),
    # the paper's per-step RLS value iteration (eqs. 30-38) at the default exploration
    "paper_learner": lambda c: _replace(c, learner={"method": "paper"}),
    # the paper's printed DOB model and gains on the real arm (no LMI)
    "paper_dob": lambda c: _replace(c, dob={"preset": "paper"}),
}


def fault_scenario(name: str, base: ScenarioConfig | None = None) -> ScenarioConfig:
    if name not in FAULT_SCENARIOS:
        raise ValueError(f"fault scenario must be one of {sorted(FAULT_SCENARIOS)}, got {name!r}")
    return FAULT_SCENARIOS[name](base if base is not None else ScenarioConfig(duration=20.0))


# ----------------------------------------------------------------------------------------------
# guarded run
# ----------------------------------------------------------------------------------------------
@dataclass
class Outcome:
    """What a run ended with: ``status`` "ok" (valid, finite result) or "error" (a documented error:
    ``error`` its class name, ``message`` its text, which names time / block / signal)."""

    name: str
    status: str
    error: str | None = None
    message: str | None = None
    metrics: dict = field(default_factory=dict)
    wall_s: float = 0.0
    result: object = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def summary(self) -> dict:
        return {"name": self.name, "status": self.status, "error": self.error, "message": self.message,
                "wall_s": self.wall_s, **self.metrics}


def outcome_metrics(result) -> dict:
    """Flat metrics of a finished full run (joint errors, bound, saturation, learned-gain error)."""
    m = result.metrics
    out = {"certified": m.get("certified"), "certified_bound": m.get("certified_bound"),
           "uncertified_design_bound": m.get("uncertified_design_bound"),
           "inside_certified_bound": m.get("dob_inside_certified_bound_after_5s"),
           # the certificate's own definition (docs/certificate.md): certified, and the whole run after
           # the entry sample inside the bound
           "inside_certified_bound_after_entry": bool(m.get("certified")
                                                      and m.get("dob_inside_certified_bound_after_entry"))}
    for key in ("rms_error_after_5s", "max_error_after_5s", "saturation_fraction", "max_torque_Nm"):
        for name, value in m.get(key, {}).items():
            out[f"{key}_{name}"] = value
    if result.cartesian.lqr is not None:
        error = gain_relative_error(result.cartesian)
        half = len(error) // 2
        out["gain_rel_error_median"] = float(np.median(np.max(error[half:], axis=1)))
        out["gain_rel_error_final"] = float(np.max(error[-1]))
    env = result.config.environment
    if env.kind == "step" and result.cartesian.lqr is not None:
        out.update(reconvergence(result.cartesian, env.step_k))
    out["calibration_source"] = result.calibration.get("source")
    return out


def _diverged_baseline(error: Exception, controllers: tuple[str, ...]) -> str | None:
    """The baseline loop (not the corrected ``dob``) a SimulationDiverged points at, if any."""
    block = getattr(error, "block", None) or ""
    for name in controllers:
        if name != CORRECTED and block in (f"plant_{name}", f"controller_{name}"):
            return name
    return None


def run_guarded(config: ScenarioConfig, name: str = "scenario", keep_result: bool = False,
                controllers: tuple[str, ...] | None = None, isolate: bool = True, **kwargs) -> Outcome:
    """``run_full(config)``; a documented error becomes an ``Outcome`` with status "error".

    With ``isolate`` a baseline loop (``no_dob``, ``pd``) that diverges does not take the others down:
    the run is repeated without it and ``metrics["diverged_loops"]`` records its error (each loop
    has its own plant, so the others' trajectories are unchanged)."""
    controllers = tuple(ALL if controllers is None else controllers)
    start = time.perf_counter()
    diverged: dict[str, str] = {}
    while True:
        try:
            result = run_full(config, controllers=controllers, **kwargs)
            break
        except SimulationDiverged as error:
            culprit = _diverged_baseline(error, controllers) if isolate else None
            if culprit is None:
                return Outcome(name, "error", type(error).__name__, str(error), metrics={"diverged_loops": diverged},
                               wall_s=time.perf_counter() - start)
            diverged[culprit] = str(error)
            controllers = tuple(c for c in controllers if c != culprit)
        except DOCUMENTED_ERRORS as error:
            return Outcome(name, "error", type(error).__name__, str(error), metrics={"diverged_loops": diverged},
                           wall_s=time.perf_counter() - start)
    metrics = outcome_metrics(result)
    metrics["diverged_loops"] = diverged
    outcome = Outcome(name, "ok", metrics=metrics, wall_s=time.perf_counter() - start)
    if keep_result:
        outcome.result = result
    return outcome


def reconvergence(cartesian, step_k: int, tolerance: float = RECONVERGENCE_TOLERANCE,
                  hold: int = RECONVERGENCE_HOLD) -> dict:
    """After a step of the environment at sample ``step_k``: the learner's relative gain error vs the
    LQR twin (max over axes) just before the step, its peak after it, and the time [s] until it is
    back below ``tolerance`` *for good* (it stays below until the end of the run, at least
    ``hold`` samples). ``reconverged`` False when that never happens."""
    error = np.max(gain_relative_error(cartesian), axis=1)
    T = cartesian.config.T
    n = len(error)
    out = {"step_time_s": step_k * T, "gain_error_before_step": float(error[step_k - 1]) if 0 < step_k <= n else None,
           "gain_error_peak_after_step": float(np.max(error[step_k:])) if step_k < n else None,
           "reconverged": False, "reconvergence_time_s": None, "gain_error_max_after_reconvergence": None}
    if step_k >= n:
        return out
    above = np.flatnonzero(error[step_k:] >= tolerance)
    k_back = step_k if len(above) == 0 else step_k + int(above[-1]) + 1
    if n - k_back >= hold:
        out.update(reconverged=True, reconvergence_time_s=(k_back - step_k) * T,
                   gain_error_max_after_reconvergence=float(np.max(error[k_back:])))
    return out


# ----------------------------------------------------------------------------------------------
# Monte-Carlo
# ----------------------------------------------------------------------------------------------
CONTROLLERS = ("dob", "no_dob", "pd", "paper_dob", "paper_learner")
CORRECTED = "dob"
BOUNDED_ERROR_RAD = 0.5       # a joint loop is "bounded" when it ends without error and max |e| < this


@dataclass(frozen=True)
class MonteCarloSettings:
    duration: float = 20.0
    mass_error: float = 0.3            # true/nominal mass and inertia factor in [1 - e, 1 + e], per link
    disturbance_scale: tuple = (0.0, 3.0)   # factor on the default amplitude (0.1, 0.05) N m
    force_noise_max: float = 0.05      # force-sensor noise std [N] in [0, max]
    dropout_max: float = 0.1           # dropout probability in [0, max]
    baselines: tuple = ("paper_dob", "paper_learner")
    max_wall_s: float = 300.0          # per simulation (no run can hang)


def sample_scenario(seed: int, settings: MonteCarloSettings = MonteCarloSettings()) -> tuple[ScenarioConfig, dict]:
    """A seeded random scenario and the sampled parameters (for the CSV row)."""
    rng = np.random.default_rng([seed, 2017])
    e = settings.mass_error
    nominal = ArmParameters()
    mass_scale = rng.uniform(1 - e, 1 + e, nominal.n_joints)
    inertia_scale = rng.uniform(1 - e, 1 + e, nominal.n_joints)
    arm = dataclasses.replace(nominal, masses=tuple(float(v) for v in np.multiply(nominal.masses, mass_scale)),
                              inertias=tuple(float(v) for v in np.multiply(nominal.inertias, inertia_scale)))
    scale = float(rng.uniform(*settings.disturbance_scale))
    phase_free = DisturbanceConfig()
    disturbance = DisturbanceConfig(offset=phase_free.offset,
                                    amplitude=tuple(float(a * scale) for a in phase_free.amplitude),
                                    frequency_hz=float(rng.uniform(0.1, 0.5)))
    noise = float(rng.uniform(0.0, settings.force_noise_max))
    dropout = float(rng.uniform(0.0, settings.dropout_max))
    kind = str(rng.choice(["sinusoid", "sinusoid_fast", "constant", "step"]))
    Ke = float(rng.uniform(0.2, 1.2))
    Ce = float(rng.uniform(0.08, 0.3))
    n_steps = int(round(settings.duration / 0.01))
    if kind == "sinusoid":
        env = EnvironmentConfig(kind="sinusoid", Ke=Ke, Ce_offset=Ce, Ce_amplitude=float(rng.uniform(0, 0.9)) * Ce)
    elif kind == "sinusoid_fast":
        env = EnvironmentConfig(kind="sinusoid", Ke=Ke, Ce_offset=Ce, Ce_amplitude=float(rng.uniform(0, 0.9)) * Ce,
                                Ce_rate=5e-3)
    elif kind == "constant":
        env = EnvironmentConfig(kind="constant", Ke=Ke, Ce_offset=Ce)
    else:
        env = EnvironmentConfig(kind="step", Ke=Ke, Ce_offset=Ce, step_k=n_steps // 2,
                                Ke_after=float(rng.uniform(0.2, 1.2)), Ce_after=float(rng.uniform(0.08, 0.3)))
    config = ScenarioConfig(duration=settings.duration, arm=arm, disturbance=disturbance, environment=env,
                            exploration=ExplorationConfig(seed=int(seed)),
                            faults=FaultConfig(force_noise_std=noise, force_dropout_probability=dropout,
                                               seed=int(seed)),
                            max_wall_s=settings.max_wall_s)
    params = {"seed": int(seed), "mass_scale_1": mass_scale[0], "mass_scale_2": mass_scale[1],
              "inertia_scale_1": inertia_scale[0], "inertia_scale_2": inertia_scale[1],
              "disturbance_scale": scale, "disturbance_hz": disturbance.frequency_hz, "force_noise_std": noise,
              "dropout_probability": dropout, "environment": kind, "Ke": Ke, "Ce": Ce}
    return config, {k: (float(v) if isinstance(v, (np.floating, float)) else v) for k, v in params.items()}


def _joint_entry(prefix: str, outcome: Outcome, loop: str, bound: float | None) -> dict:
    if outcome.ok and loop in outcome.metrics.get("diverged_loops", {}):
        return {f"{prefix}_status": "SimulationDiverged", f"{prefix}_bounded": False, f"{prefix}_inside_bound": False,
                f"{prefix}_max_error": None, f"{prefix}_rms_error": None, f"{prefix}_saturation_fraction": None,
                f"{prefix}_gain_rel_error": outcome.metrics.get("gain_rel_error_median")}
    max_error = outcome.metrics.get(f"max_error_after_5s_{loop}") if outcome.ok else None
    bounded = bool(outcome.ok and max_error is not None and math.isfinite(max_error) and max_error < BOUNDED_ERROR_RAD)
    inside = bool(bounded and bound is not None and max_error <= bound)
    if prefix == CORRECTED:   # the certified controller: the certificate's definition (after the entry sample)
        inside = bool(bounded and outcome.metrics.get("inside_certified_bound_after_entry"))
    return {f"{prefix}_status": outcome.status if outcome.ok else outcome.error,
            f"{prefix}_bounded": bounded, f"{prefix}_inside_bound": inside, f"{prefix}_max_error": max_error,
            f"{prefix}_rms_error": outcome.metrics.get(f"rms_error_after_5s_{loop}") if outcome.ok else None,
            f"{prefix}_saturation_fraction": outcome.metrics.get(f"saturation_fraction_{loop}") if outcome.ok else None,
            f"{prefix}_gain_rel_error": outcome.metrics.get("gain_rel_error_median") if outcome.ok else None}


def monte_carlo_run(seed: int, settings: MonteCarloSettings = MonteCarloSettings()) -> dict:
    """One Monte-Carlo row: the corrected design and its in-diagram baselines (no_dob, pd: same
    learned reference, same true arm) on a sampled scenario, then the paper baselines on the same
    scenario. The scenario's Cartesian side is recorded once (:func:`certified_recording`): the
    certified run and the paper-DOB baseline replay it (``diagrams.run.replay``; the joint logs are
    the live runs' to integrator round-off). Never raises: an unexpected exception is recorded as status "crash" (a bug)."""
    config, row = sample_scenario(seed, settings)
    start = time.perf_counter()
    # the scenario's Cartesian side, simulated once: the certified run (and its repeats without a
    # diverged baseline) and the paper-DOB baseline (same scenario, other gains) replay it
    recording = certified_recording(config)
    try:
        main = run_guarded(config, f"mc{seed}", keep_result=True, recording=recording)
    except Exception as error:   # noqa: BLE001 - recorded, the study must go on
        main = Outcome(f"mc{seed}", "error", "crash", f"{type(error).__name__}: {error}\n{traceback.format_exc()}")
    main.result = None
    bound = main.metrics.get("certified_bound") if main.ok else None
    row.update({"status": main.status if main.ok else main.error, "message": (main.message or "")[:300],
                "certified": main.metrics.get("certified") if main.ok else False,
                "certified_bound": bound, "uncertified_design_bound": main.metrics.get("uncertified_design_bound"),
                "saturation_fraction": main.metrics.get("saturation_fraction_dob"),
                "reconvergence_time_s": main.metrics.get("reconvergence_time_s"),
                "reconverged": main.metrics.get("reconverged")})
    for loop in ("dob", "no_dob", "pd"):
        row.update(_joint_entry(loop, main, loop, bound))
    if "paper_dob" in settings.baselines:
        paper = dataclasses.replace(config, dob=dataclasses.replace(config.dob, preset="paper"))
        outcome = _guarded_quiet(paper, controllers=("dob",), include_lqr=True, recording=recording)
        row.update(_joint_entry("paper_dob", outcome, "dob", bound))
        row["paper_dob_message"] = (outcome.message or "")[:200]
    if "paper_learner" in settings.baselines:
        # only the corrected loop of this run is read (its no_dob / pd twins would be simulated for
        # nothing: each loop has its own plant, so dropping them leaves the dob trajectory as is)
        paper = dataclasses.replace(config, learner=dataclasses.replace(config.learner, method="paper"))
        outcome = _guarded_quiet(paper, controllers=(CORRECTED,))
        row.update(_joint_entry("paper_learner", outcome, "dob", outcome.metrics.get("certified_bound")))
        row["paper_learner_message"] = (outcome.message or "")[:200]
    row["wall_s"] = time.perf_counter() - start
    return row


def certified_recording(config: ScenarioConfig):
    """:func:`diagrams.run.replay.record_cartesian` of ``config`` with the LQR twin (a documented stop
    of its Cartesian side is kept in it and raised by its replays at its time), or None when the
    recording itself fails: the runs are then live, as without it."""
    try:
        return record_cartesian(config, include_lqr=True)
    except Exception:   # noqa: BLE001 - the live runs meet the same error where they always did
        return None


def _guarded_quiet(config, **kwargs) -> Outcome:
    try:
        return run_guarded(config, **kwargs)
    except Exception as error:   # noqa: BLE001
        return Outcome("baseline", "error", "crash", f"{type(error).__name__}: {error}")


def _worker(args) -> dict:
    seed, settings = args
    return monte_carlo_run(seed, settings)


def run_monte_carlo(runs: int, seed: int = 0, settings: MonteCarloSettings = MonteCarloSettings(),
                    workers: int = 2, progress: Callable[[int, int, dict], None] | None = None) -> list[dict]:
    """``runs`` seeded runs (seeds seed .. seed + runs - 1) on ``workers`` processes; rows in seed order."""
    jobs = [(seed + i, settings) for i in range(runs)]
    rows: list[dict] = []
    if workers <= 1:
        for i, job in enumerate(jobs):
            rows.append(_worker(job))
            if progress:
                progress(i + 1, runs, rows[-1])
    else:
        import multiprocessing

        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            for i, row in enumerate(pool.map(_worker, jobs)):
                rows.append(row)
                if progress:
                    progress(i + 1, runs, row)
    return rows


def summarise(rows: list[dict], controllers: tuple[str, ...] = CONTROLLERS) -> dict:
    """Per controller: ``runs``, ``bounded_fraction``, ``inside_bound_fraction`` (for ``dob``: the run is
    certified and its error stays inside the certified bound from the entry sample on, docs/certificate.md;
    for the baselines: max joint error after 5 s <= the run's certified bound of the corrected design), ``gain_rel_error_median`` (median over
    runs of the learner's median relative gain error over the second half of the run; the three
    joint controllers share one learner)."""
    summary = {}
    for name in controllers:
        present = [r for r in rows if f"{name}_bounded" in r]
        if not present:
            continue
        gains = [r[f"{name}_gain_rel_error"] for r in present if r.get(f"{name}_gain_rel_error") is not None]
        errors = [r[f"{name}_max_error"] for r in present if r.get(f"{name}_max_error") is not None]
        statuses: dict[str, int] = {}
        for r in present:
            statuses[str(r[f"{name}_status"])] = statuses.get(str(r[f"{name}_status"]), 0) + 1
        summary[name] = {
            "runs": len(present),
            "bounded_fraction": float(np.mean([bool(r[f"{name}_bounded"]) for r in present])),
            "inside_bound_fraction": float(np.mean([bool(r[f"{name}_inside_bound"]) for r in present])),
            "gain_rel_error_median": float(np.median(gains)) if gains else None,
            "max_error_after_5s_median": float(np.median(errors)) if errors else None,
            "statuses": statuses,
        }
    steps = [r for r in rows if r.get("environment") == "step" and r.get("status") == "ok"]
    if steps:
        times = [r["reconvergence_time_s"] for r in steps if r.get("reconverged")]
        summary["step_change_runs"] = {"runs": len(steps), "reconverged": len(times),
                                       "reconvergence_time_s_max": max(times) if times else None,
                                       "reconvergence_time_s_median": float(np.median(times)) if times else None}
    if rows:
        summary["certified_fraction"] = float(np.mean([bool(r.get("certified")) for r in rows]))
    bounds = [r["certified_bound"] for r in rows if r.get("certified_bound") is not None]
    if bounds:
        summary["certified_bound_median_rad"] = float(np.median(bounds))
    return summary

"""Force-sensor noise study of contact mode (``scripts/study_contact_noise.py``).

Each case runs the real contact diagram (continuous arm, DOB joint loop, Kelvin-Voigt contact,
averaging sensor) with one DOB design for all cases, the oracle twin off (the policy error uses the
oracle gain of the logged (Ce, Ke); costs are not compared), and records the per-axis policy error
over the evaluation window, the largest reference step, the joint RMS error, or the documented
error that stopped the run (a divergence is a result here, not a crash).
"""
from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

from diagrams.config import ScenarioConfig
from diagrams.results.contact_metrics import contact_metrics, joint_contact_metrics
from diagrams.run.contact_run import run_contact_once
from diagrams.wiring.full import design_controller, nominal_model
from diagrams.results.metrics import AXIS_NAMES
from diagrams.errors import SimulationDiverged
from systems.contact_learning import ContactConfig
from systems.impedance import LearnerDivergedError


@dataclasses.dataclass(frozen=True)
class NoiseCase:
    """One study case: white force-noise std [N], the learner's force model, the sensor seed."""

    noise_std: float
    force_model: str = "fitted"
    seed: int = 0


def run_case(config: ScenarioConfig, contact: ContactConfig, case: NoiseCase, design, model,
             quiet: bool = True) -> dict:
    """Run one case; returns its row (metrics per axis, or the error that stopped it)."""
    scenario = dataclasses.replace(config, faults=dataclasses.replace(config.faults, force_noise_std=case.noise_std,
                                                                      seed=case.seed))
    settings = dataclasses.replace(contact, force_model=case.force_model, include_oracle=False)
    row = {"noise_std_N": case.noise_std, "force_model": case.force_model, "seed": case.seed,
           "duration_s": config.duration}
    start = time.perf_counter()
    try:
        result = run_contact_once(scenario, settings, design, model, quiet=quiet,
                                  label=f"noise {1e3 * case.noise_std:g} mN, {case.force_model}, seed {case.seed}")
    except (LearnerDivergedError, SimulationDiverged) as error:
        row.update(diverged=True, error=f"{type(error).__name__}: {error}")
    else:
        metrics = contact_metrics(result)
        joint = joint_contact_metrics(result)
        row["diverged"] = False
        for axis in AXIS_NAMES[:2]:
            entry = metrics[axis]
            row[axis] = {key: entry[key] for key in ("policy_rel_error_median", "policy_rel_error_max",
                                                     "max_reference_step_m", "tip_tracking_rms_m")}
        row["joint_rms_error_after_5s_rad"] = joint["rms_error_after_5s"]["learned"]
        row["saturation_after_1s"] = joint["saturation_after_1s"]
    row["wall_s"] = time.perf_counter() - start
    return row


def noise_study(config: ScenarioConfig, cases: list[NoiseCase], contact: ContactConfig | None = None,
                wbar: float = 0.7, dbar: float = 0.6, out: str | Path | None = None, quiet: bool = True) -> list[dict]:
    """Run every case with one DOB design (bounds ``wbar``, ``dbar`` [N m], as measured on the default
    contact run); write ``contact_noise_study.json`` into ``out`` when given."""
    contact = contact if contact is not None else ContactConfig()
    contact.check_sample_period(config.T)
    model = nominal_model(config)
    design = design_controller(config, model, wbar, dbar)
    rows = []
    for case in cases:
        rows.append(run_case(config, contact, case, design, model, quiet))
        if out is not None:
            path = Path(out)
            path.mkdir(parents=True, exist_ok=True)
            (path / "contact_noise_study.json").write_text(json.dumps(rows, indent=2), encoding="utf-8")
    return rows


def format_table(rows: list[dict]) -> str:
    """A markdown table of the study rows (errors in %)."""
    lines = ["| noise [mN] | force model | seed | median x / y [%] | max x / y [%] | max step [mm] | joint RMS [rad] |",
             "|---|---|---|---|---|---|---|"]
    for row in rows:
        head = f"| {1e3 * row['noise_std_N']:g} | {row['force_model']} | {row['seed']} |"
        if row["diverged"]:
            lines.append(f"{head} diverged: {row['error'][:80]} | | | |")
            continue
        x, y = row["x"], row["y"]
        lines.append(f"{head} {100 * x['policy_rel_error_median']:.2f} / {100 * y['policy_rel_error_median']:.2f} | "
                     f"{100 * x['policy_rel_error_max']:.1f} / {100 * y['policy_rel_error_max']:.1f} | "
                     f"{1e3 * max(x['max_reference_step_m'], y['max_reference_step_m']):.2f} | "
                     f"{row['joint_rms_error_after_5s_rad']:.2e} |")
    return "\n".join(lines)

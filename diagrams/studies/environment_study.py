"""The learner's defaults across environments: a grid of eq. (69) profiles in the Cartesian diagram.

Each cell is ``Ce(k) = Ce_offset + 0.1 sin(Ce_rate k)`` with a constant ``Ke``; every cell keeps
``T Ke / Ce <= 0.4`` (``Ae >= 0.6``, as in the paper). A cell runs two periods of Ce in
``diagrams.run.simulate.run_cartesian`` (learned loop + LQR twin, both axes) and is scored over the
second period against the frozen-time discounted LQR gain (``cartesian_metrics``). Targets:
median relative gain error <= 0.5 %, max <= 5 %, max reference step <= 6 mm per sample.
Used by ``scripts/study_environments.py``; results in ``docs/environment_study.md``.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from diagrams.config import EnvironmentConfig, ScenarioConfig, config_to_dict  # noqa: E402
from diagrams.results.metrics import gain_relative_error
from diagrams.results.metrics import AXIS_NAMES
from diagrams.run.simulate import run_cartesian
from systems.qlearning import ExplorationConfig, LearnerConfig  # noqa: E402

RATES = (2.5e-4, 5e-4, 1e-3)                                  # Ce_rate [rad/sample]
STIFFNESS_DAMPING = ((0.2, 0.11), (0.4, 0.11), (0.2, 0.3), (2.0, 0.3))   # (Ke [N/m], Ce_offset [N s/m])
AMPLITUDE = 0.1                                               # Ce_amplitude [N s/m]
TARGETS = {"median": 0.005, "max": 0.05, "step_m": 0.006}
# learner configurations compared by the study: the default and the constant memory used before
LEARNERS = {"default (adaptive memory)": LearnerConfig(),
            "fixed memory (alpha 0.88, soft 0.95)": LearnerConfig(memory="fixed", step_clip=math.inf,
                                                                  trend_gain=0.0)}


@dataclasses.dataclass(frozen=True)
class Cell:
    """One environment of the grid; ``periods`` periods of Ce are simulated."""

    Ce_rate: float
    Ke: float
    Ce_offset: float
    periods: float = 2.0

    @property
    def period_steps(self) -> int:
        return int(round(2.0 * math.pi / self.Ce_rate))

    def label(self) -> str:
        return f"Ke {self.Ke:g}, Ce {self.Ce_offset:g} + 0.1 sin({self.Ce_rate:g} k)"


def grid_cells(periods: float = 2.0) -> list[Cell]:
    return [Cell(rate, Ke, offset, periods) for rate in RATES for Ke, offset in STIFFNESS_DAMPING]


def cell_config(cell: Cell, learner: LearnerConfig | None = None, seed: int = 0, T: float = 0.01
                ) -> ScenarioConfig:
    """The scenario of one cell: two periods (``cell.periods``) of Ce plus one sample, at sample period T."""
    environment = EnvironmentConfig(kind="sinusoid", Ke=cell.Ke, Ce_offset=cell.Ce_offset,
                                    Ce_amplitude=AMPLITUDE, Ce_rate=cell.Ce_rate)
    duration = (math.ceil(cell.periods * cell.period_steps) + 1) * T
    return ScenarioConfig(T=T, duration=duration, environment=environment,
                          learner=learner if learner is not None else LearnerConfig(),
                          exploration=ExplorationConfig(seed=seed))


def _pooled_max(values: np.ndarray, width: int) -> np.ndarray:
    """Max over consecutive blocks of ``width`` samples (keeps every spike visible in a plot)."""
    n = values.size // width * width
    return values[:n].reshape(-1, width).max(axis=1)


def run_cell(cell: Cell, learner: LearnerConfig | None = None, seed: int = 0, name: str = "default",
             pool: int = 20) -> dict:
    """Run one cell in the Cartesian diagram; metrics per axis, and the error trace pooled by ``pool``."""
    result = run_cartesian(cell_config(cell, learner, seed))
    error = gain_relative_error(result)
    row = {"learner": name, "seed": seed, "Ce_rate": cell.Ce_rate, "Ke": cell.Ke, "Ce_offset": cell.Ce_offset,
           "wall_s": result.wall_s, "pool": pool,
           "error_trace": {a: _pooled_max(error[:, i], pool).tolist() for i, a in enumerate(AXIS_NAMES[:2])}}
    for axis, m in result.metrics.items():
        row[axis] = {key: m[key] for key in ("gain_rel_error_median", "gain_rel_error_max", "max_reference_step_m",
                                             "steps_to_1pct", "cost_ratio_vs_lqr", "evaluation_window_samples")}
    row["meets_targets"] = all(row[a]["gain_rel_error_median"] <= TARGETS["median"]
                               and row[a]["gain_rel_error_max"] <= TARGETS["max"]
                               and row[a]["max_reference_step_m"] <= TARGETS["step_m"] for a in result.metrics)
    return row


def worst(row: dict) -> dict:
    """Worst axis of one row: median, max, step, cost ratio, steps to 1 %."""
    axes = [row[a] for a in AXIS_NAMES[:2] if a in row]
    steps = [a["steps_to_1pct"] for a in axes]
    return {"median": max(a["gain_rel_error_median"] for a in axes),
            "max": max(a["gain_rel_error_max"] for a in axes),
            "step_m": max(a["max_reference_step_m"] for a in axes),
            "cost_ratio": max(a["cost_ratio_vs_lqr"] for a in axes),
            "steps_to_1pct": None if None in steps else max(steps)}


CSV_HEADER = ["learner", "seed", "Ce_rate", "Ke", "Ce_offset", "axis", "median_pct", "max_pct", "max_step_mm",
              "steps_to_1pct", "cost_ratio", "meets_targets"]


def write_csv(rows: list[dict], path: str | Path) -> Path:
    lines = [",".join(CSV_HEADER)]
    for row in rows:
        for axis in AXIS_NAMES[:2]:
            m = row[axis]
            lines.append(",".join(str(v) for v in (
                f'"{row["learner"]}"', row["seed"], row["Ce_rate"], row["Ke"], row["Ce_offset"], axis,
                f"{100 * m['gain_rel_error_median']:.4f}", f"{100 * m['gain_rel_error_max']:.3f}",
                f"{1e3 * m['max_reference_step_m']:.3f}", m["steps_to_1pct"], f"{m['cost_ratio_vs_lqr']:.4f}",
                row["meets_targets"])))
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return Path(path)


def _mark(text: str, bad: bool) -> str:
    return f"**{text}**" if bad else text


def markdown_table(rows: list[dict]) -> str:
    """One line per (learner, seed, cell): worst axis; bold where a target is missed."""
    out = ["| learner | seed | Ce_rate | Ke | Ce_offset | median | max | max step | cost ratio | steps to 1 % | "
           "targets |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        w = worst(row)
        median = _mark(f"{100 * w['median']:.3f} %", w["median"] > TARGETS["median"])
        largest = _mark(f"{100 * w['max']:.2f} %", w["max"] > TARGETS["max"])
        step = _mark(f"{1e3 * w['step_m']:.2f} mm", w["step_m"] > TARGETS["step_m"])
        out.append(f"| {row['learner']} | {row['seed']} | {row['Ce_rate']:g} | {row['Ke']:g} | {row['Ce_offset']:g} | "
                   f"{median} | {largest} | {step} | {w['cost_ratio']:.4f} | {w['steps_to_1pct']} | "
                   f"{'met' if row['meets_targets'] else 'MISSED'} |")
    return "\n".join(out)


def grid_figure(rows: list[dict], path: str | Path) -> Path:
    """Relative gain error of every cell, worst axis per sample block, log scale.

    Rows of panels = Ce_rate, columns = (Ke, Ce_offset); one curve per (learner, seed); learners
    other than the first listed are drawn first, wider and lighter, so the default stays visible on top.
    """
    fig, axes = plt.subplots(len(RATES), len(STIFFNESS_DAMPING), figsize=(16, 9.5), sharey=True, squeeze=False)
    learners = list(dict.fromkeys(row["learner"] for row in rows))
    keys = list(dict.fromkeys((row["learner"], row["seed"]) for row in rows))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    styles = {key: dict(color=colours[index % len(colours)],
                        lw=0.7 if key[0] == learners[0] else 1.4, alpha=1.0 if key[0] == learners[0] else 0.55,
                        zorder=3 if key[0] == learners[0] else 2)
              for index, key in enumerate(keys)}
    for row in sorted(rows, key=lambda r: r["learner"] == learners[0]):
        i = RATES.index(row["Ce_rate"])
        j = STIFFNESS_DAMPING.index((row["Ke"], row["Ce_offset"]))
        ax = axes[i][j]
        trace = np.max([np.asarray(t) for t in row["error_trace"].values()], axis=0)
        k = np.arange(len(trace)) * row["pool"]
        ax.plot(k, 100 * np.maximum(trace, 1e-6), label=f"{row['learner']}, seed {row['seed']}",
                **styles[(row["learner"], row["seed"])])
        period = int(round(2 * math.pi / row["Ce_rate"]))
        ax.axvspan(period, 2 * period, color="0.92", zorder=0)
        ax.axhline(100 * TARGETS["max"], color="k", ls="--", lw=0.8)
        ax.axhline(100 * TARGETS["median"], color="k", ls=":", lw=0.8)
        ax.set_yscale("log")
        ax.set_ylim(1e-3, 50)
        ax.set_title(f"Ce_rate {row['Ce_rate']:g}, Ke {row['Ke']:g}, Ce_offset {row['Ce_offset']:g}", fontsize=9)
        ax.grid(alpha=0.3)
        if j == 0:
            ax.set_ylabel("|L - L*| / |L*| [%]")
        if i == len(RATES) - 1:
            ax.set_xlabel("sample k")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=max(1, min(4, len(labels))), fontsize=9)
    fig.suptitle(f"Relative gain error, worst of x / y, max over {rows[0]['pool']}-sample blocks; grey: second "
                 "period (scored); dashed 5 %, dotted 0.5 %", fontsize=10)
    fig.tight_layout(rect=(0, 0.05, 1, 0.97))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def study_config(learners: dict[str, LearnerConfig], seeds: list[int], periods: float) -> dict:
    """The configuration block of metrics.json."""
    return {"rates": list(RATES), "stiffness_damping": [list(c) for c in STIFFNESS_DAMPING],
            "Ce_amplitude": AMPLITUDE, "periods": periods, "seeds": list(seeds), "targets": TARGETS,
            "learners": {name: config_to_dict(config) for name, config in learners.items()},
            "exploration": config_to_dict(ExplorationConfig())}

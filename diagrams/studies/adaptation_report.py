"""The adaptation study's outputs: its figure, its markdown table and its CSV (``scripts/study_adaptation.py``).

The figure (:func:`adaptation_figure`): one row per scale; the first columns are maps of the grid at each rate
(damping amplitude down, stiffness range across), coloured by the best constant's excess over the oracle in
the oracle's criterion and annotated with the learner's, the mean-environment design's and the fraction of
unstable designs; the last column the materials media as bars (learner, best constant, mean environment).
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402

from diagrams.studies.adaptation_study import GRID, SCALES  # noqa: E402

#: the colour scale of the maps: excess over the oracle [%]
EXCESS_RANGE = (0.01, 50.0)
BARS = (("learned_loop", "learner", "C0"), ("best_constant", "best constant", "C1"),
        ("mean_environment", "mean-environment design", "C2"))


def excess(entry: dict, key: str = "oracle_criterion_ratio") -> float | None:
    """The entry's ratio to the oracle as an excess in per cent (None: unstable or not simulated)."""
    value = entry.get(key) if entry.get("stable") else None
    return None if value is None else 100.0 * (value - 1.0)


def _text(value: float | None) -> str:
    if value is None:
        return "unstable"
    return f"+{max(value, 0.0):.2f} %" if value > -0.005 else f"{value:.2f} %"


def _map_panel(ax, rows: list[dict], scale: str, rate: float, first: bool):
    fractions, ratios, _ = GRID[scale]
    values = np.full((len(fractions), len(ratios)), np.nan)
    for row in rows:
        m = row["medium"]
        if m["kind"] != "sinusoid" or m["scale"] != scale or m["rate"] != rate:
            continue
        i, j = fractions.index(m["damping_fraction"]), ratios.index(m["stiffness_ratio"])
        if "learner_error" in row:
            ax.text(j, i, "learner stopped", ha="center", va="center", fontsize=7)
            continue
        table = row["baselines"]
        best = excess(table["best_constant"])
        values[i, j] = max(best, EXCESS_RANGE[0]) if best is not None else np.nan
        lines = [f"best {_text(best)}", f"learner {_text(excess(table['learned_loop']))}",
                 f"mean {_text(excess(table['mean_environment']))}",
                 f"unstable {100 * row['unstable_fraction']:.0f} %"]
        dark = best is not None and best > 2.0
        ax.text(j, i, "\n".join(lines), ha="center", va="center", fontsize=7.5, color="white" if dark else "black")
    image = ax.imshow(values, cmap="viridis_r", norm=LogNorm(*EXCESS_RANGE), aspect="auto")
    ax.set_xticks(range(len(ratios)), [f"x{r:g}" for r in ratios])
    ax.set_yticks(range(len(fractions)), [f"+-{100 * a:.0f} %" if a else "0" for a in fractions])
    ax.set_xlabel("stiffness range Ke max / min")
    if first:
        ax.set_ylabel(f"{scale} scale\ndamping amplitude (of Ce0)")
    ax.set_title(f"{scale}: Ce0 {SCALES[scale].Ce0:g} N s/m, Ke0 {SCALES[scale].Ke0:g} N/m, rate {rate:g}", fontsize=9)
    return image


def _materials_panel(ax, rows: list[dict], scale: str) -> None:
    media = [row for row in rows if row["medium"]["kind"] == "materials" and row["medium"]["scale"] == scale]
    width = 0.26
    for g, row in enumerate(media):
        for b, (key, name, colour) in enumerate(BARS):
            value = None if "learner_error" in row else excess(row["baselines"][key])
            x = g + (b - 1) * width
            height = EXCESS_RANGE[1] if value is None else max(value, EXCESS_RANGE[0])
            ax.bar(x, height, width, color=colour, hatch=None if value is not None else "//", alpha=0.85,
                   label=name if g == 0 else None)
            label = "unstable" if value is None else f"+{max(value, 0.0):.3g} %"
            ax.text(x, height * 1.1, label, ha="center", va="bottom", fontsize=6.5)
    ax.axhline(2.0, color="k", ls=":", lw=0.8, label="2 %")
    ax.axhline(5.0, color="k", ls="--", lw=0.8, label="5 %")
    ax.set_yscale("log")
    ax.set_ylim(EXCESS_RANGE[0], 50 * EXCESS_RANGE[1])
    seconds = [row["medium"]["segment"] * 0.01 for row in media]
    ax.set_xticks(range(len(media)), [f"{s:g} s on each" for s in seconds])
    ax.set_xlim(-0.6, len(media) - 0.4)
    ax.set_ylabel("excess over the oracle [%]")
    ax.set_title(f"{scale}: a tool between two materials, Ke0 and 10 Ke0", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", ncol=2)


def adaptation_figure(rows: list[dict], path: str | Path) -> Path:
    """The study's figure (module docstring) as a PNG at ``path``."""
    scales = list(GRID)
    rates = GRID[scales[0]][2]
    fig = plt.figure(figsize=(5.0 * len(rates) + 6.5, 4.6 * len(scales)))
    grid = fig.add_gridspec(len(scales), len(rates) + 3, width_ratios=[1.0] * len(rates) + [0.06, 0.3, 1.15],
                            wspace=0.28, hspace=0.32)
    image = None
    for i, scale in enumerate(scales):
        for j, rate in enumerate(GRID[scale][2]):
            image = _map_panel(fig.add_subplot(grid[i, j]), rows, scale, rate, j == 0)
        _materials_panel(fig.add_subplot(grid[i, -1]), rows, scale)
    bar = fig.colorbar(image, cax=fig.add_subplot(grid[:, len(rates)]))
    bar.set_label("best constant in hindsight: excess over the oracle [%]")
    fig.suptitle("What adapting buys: each policy's oracle criterion (sum over the window of eta0' P_k eta0) over "
                 "the oracle's, as an excess in per cent\nmap cells: the best constant in hindsight (colour), the "
                 "learner, the mean-environment design, the fraction of unstable designs (guesses 0.1x .. 10x)",
                 fontsize=10)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def _ratios(entry: dict) -> str:
    """``1.0175 / 1.0002`` (criterion / realized cost), or ``unstable (radius 1.042)``."""
    if not entry["stable"]:
        return f"unstable (radius {entry['max_spectral_radius']:.3f})"
    return " / ".join("-" if entry.get(key) is None else f"{entry[key]:.4f}"
                      for key in ("oracle_criterion_ratio", "realized_cost_ratio"))


def markdown_table(rows: list[dict]) -> str:
    """One line per medium: criterion / realized-cost ratios of the learner, the best constant and the
    mean-environment design, and the fraction of unstable designs."""
    out = ["| medium | learner | best constant | mean-environment design | unstable designs |",
           "|---|---|---|---|---|"]
    for row in rows:
        if "learner_error" in row:
            out.append(f"| {row['label']} | stopped: {row['learner_error']} | | | |")
            continue
        table = row["baselines"]
        cells = [_ratios(table[key]) for key, _, _ in BARS]
        out.append(f"| {row['label']} | {' | '.join(cells)} | {100 * row['unstable_fraction']:.0f} % |")
    return "\n".join(out)


CSV_HEADER = ["scale", "kind", "damping_fraction", "stiffness_ratio", "rate", "segment", "policy",
              "oracle_criterion_ratio", "realized_cost_ratio", "stable", "max_spectral_radius", "unstable_fraction"]


def write_csv(rows: list[dict], path: str | Path) -> Path:
    """One line per medium and policy (the learner and every constant of the baselines)."""
    lines = [",".join(CSV_HEADER)]
    for row in rows:
        m = row["medium"]
        head = [m["scale"], m["kind"], f"{m['damping_fraction']:g}", f"{m['stiffness_ratio']:g}", f"{m['rate']:g}",
                str(m["segment"])]
        if "learner_error" in row:
            lines.append(",".join(head + ["learner_stopped"] + [""] * 5))
            continue
        for name, entry in row["baselines"].items():
            if isinstance(entry, dict):
                values = [entry.get("oracle_criterion_ratio"), entry.get("realized_cost_ratio"), entry["stable"],
                          entry["max_spectral_radius"], row["unstable_fraction"]]
                lines.append(",".join(head + [name] + ["" if v is None else f"{v}" for v in values]))
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return Path(path)


__all__ = ["adaptation_figure", "excess", "markdown_table", "write_csv"]

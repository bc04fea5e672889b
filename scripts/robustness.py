"""Monte-Carlo robustness study (docs/robustness.md).

    python scripts/robustness.py --out out/robustness --runs 100 --seed 0

Each run samples a scenario (seeded): true arm mass and inertia per link within +-30 % of the
nominal arm, external torque amplitude 0-3x the default, force-sensor noise and dropouts, and an
environment profile (eq. 69 at the paper's or 10x its rate, constant, or a step of Ce/Ke mid-run).
The corrected design (calibrated bounds + certified LMI, `dob`) runs with its in-diagram baselines
(`no_dob`, `pd`) on the same learned reference; the paper's DOB preset (`paper_dob`) and the paper's
learner (`paper_learner`) run on the same scenario. Writes

- ``DIR/robustness.csv``: one row per run (sampled parameters, per-controller status, bounded,
  inside the certified bound, max / RMS joint error after 5 s, saturation, learned-gain error);
- ``DIR/robustness.json``: per controller ``runs``, ``bounded_fraction``, ``inside_bound_fraction``,
  ``gain_rel_error_median`` (+ status counts), the step-change re-convergence summary and the
  settings;
- ``DIR/robustness.png``: fractions per controller and the corrected design's error / bound.
"""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

from diagrams import cli
from diagrams.studies.robustness import CONTROLLERS, MonteCarloSettings, run_monte_carlo, summarise
from diagrams.studies.sweep import write_csv


def plot(rows: list[dict], summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = [c for c in CONTROLLERS if c in summary]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    x = np.arange(len(names))
    axes[0].bar(x - 0.2, [summary[n]["bounded_fraction"] for n in names], 0.4, label="bounded (no NaN, no error)")
    axes[0].bar(x + 0.2, [summary[n]["inside_bound_fraction"] for n in names], 0.4,
                label="inside the certified bound\n(dob: certified, from entry;\nbaselines: max |e| after 5 s)")
    axes[0].set_xticks(x, names, rotation=20)
    axes[0].set_ylim(0, 1.05)
    axes[0].set_title(f"fraction of {len(rows)} runs")
    axes[0].legend(fontsize=8, loc="upper right")   # over the empty paper_* columns, not the bars
    ratio = [r["dob_max_error"] / r["certified_bound"] for r in rows
             if r.get("dob_max_error") is not None and r.get("certified_bound")]
    if ratio:
        axes[1].hist(ratio, bins=20)
    uncertified = sum(1 for r in rows if not r.get("certified"))
    axes[1].set_title(f"{len(ratio)} certified runs" + (f" ({uncertified} uncertified not shown)" if uncertified else ""))
    axes[1].axvline(1.0, color="k", ls="--", label="certified bound")
    axes[1].set_xlabel("corrected DOB: max joint error after 5 s / certified bound")
    axes[1].set_ylabel("runs")
    axes[1].legend(fontsize=8)
    for name in ("dob", "no_dob", "pd"):
        values = [r[f"{name}_max_error"] for r in rows if r.get(f"{name}_max_error") is not None]
        if values:
            axes[2].hist(np.log10(values), bins=25, alpha=0.5, label=name)
    axes[2].set_xlabel("log10 max joint error after 5 s [rad]")
    axes[2].legend(fontsize=8)
    gains = [r["dob_gain_rel_error"] for r in rows if r.get("dob_gain_rel_error") is not None]
    if gains:
        axes[2].set_title(f"joint error (learned-gain error median {np.median(gains):.3%})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def table(summary: dict) -> str:
    lines = ["| controller | runs | bounded | inside certified bound | learned-gain error (median) | max error after 5 s (median) [rad] |",
             "|---|---|---|---|---|---|"]
    for name in CONTROLLERS:
        if name not in summary:
            continue
        s = summary[name]
        gain = "-" if s["gain_rel_error_median"] is None else f"{s['gain_rel_error_median']:.2%}"
        err = "-" if s["max_error_after_5s_median"] is None else f"{s['max_error_after_5s_median']:.3g}"
        lines.append(f"| {name} | {s['runs']} | {s['bounded_fraction']:.1%} | {s['inside_bound_fraction']:.1%} | "
                     f"{gain} | {err} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = cli.ArgumentParser(description=__doc__)
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--runs", type=cli.positive_int, default=100, help="number of runs (default 100)")
    parser.add_argument("--seed", type=cli.nonnegative_int, default=0, help="seed of the first run (default 0)")
    parser.add_argument("--duration", type=cli.positive_float, default=MonteCarloSettings.duration,
                        help=f"simulated s per run, > 5 (default {MonteCarloSettings.duration:g})")
    parser.add_argument("--workers", type=cli.positive_int, default=2, help="process pool size (default 2)")
    parser.add_argument("--no-paper-baselines", action="store_true", help="skip paper_dob / paper_learner")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    if args.duration <= 5.0:
        raise cli.ConfigError(f"expected more than 5 s (errors are measured after 5 s), got {args.duration:g}",
                              source="--duration")
    out = cli.make_output_directory(args.out)
    settings = MonteCarloSettings(duration=args.duration,
                                  baselines=() if args.no_paper_baselines else MonteCarloSettings.baselines)
    start = time.perf_counter()

    def progress(done, total, row):
        if not args.quiet:
            print(f"[robustness] {done}/{total} seed {row['seed']}: {row['status']} dob max err "
                  f"{row.get('dob_max_error')} bound {row.get('certified_bound')} ({row['wall_s']:.1f} s), "
                  f"elapsed {time.perf_counter() - start:.0f} s", file=sys.stderr, flush=True)

    rows = run_monte_carlo(args.runs, args.seed, settings, workers=args.workers, progress=progress)
    wall = time.perf_counter() - start
    summary = summarise(rows)
    write_csv(rows, out / "robustness.csv")
    data = {**{k: v for k, v in summary.items()}, "settings": {**dataclasses.asdict(settings), "runs": args.runs,
                                                                "seed": args.seed, "workers": args.workers},
            "wall_s": wall}
    with open(out / "robustness.json", "w", encoding="utf-8") as handle:
        json.dump(data, handle, indent=2, default=float)
    plot(rows, summary, out / "robustness.png")
    print(table(summary))
    print(f"wall {wall:.0f} s for {args.runs} runs -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))

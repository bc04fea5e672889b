#!/usr/bin/env python
"""The exploration trade-off measured in the real Cartesian diagram (not the numpy harness).

    python scripts/exploration_tradeoff.py [--seeds 0 1 2] [--duration 251.4] [--out out/tradeoff]

For each exploration design x seed it runs ``diagrams.run.simulate.run_cartesian`` (learned loop and
LQR twin on the paper's environment) and prints a Markdown table of median / max relative gain
error over the second period, max reference step after 1 s and cost ratio (worst axis, worst
seed); writes ``tradeoff.json`` with every run.
"""
from __future__ import annotations

import json
import sys
from concurrent.futures import ProcessPoolExecutor

from diagrams import cli
from diagrams.config import ScenarioConfig, config_from_dict
from diagrams.run.simulate import run_cartesian

DESIGNS = {
    "scheduled J = 2 mm (default)": {},
    "scheduled J = 3 mm": {"target_step_m": 0.003},
    "white (uniform) 0.02 N RMS": {"kind": "white", "std": 0.02},
    "20 sines 0.2-10 Hz, 3.2 mN RMS": {"kind": "sines", "std": 0.0032},
    "20 sines 0.2-2 Hz, 3.2 mN RMS": {"kind": "sines", "std": 0.0032, "f_max_hz": 2.0},
}


def one_config(name: str, seed: int, duration: float) -> ScenarioConfig:
    """The scenario of one design and seed (raises ConfigError naming the field when invalid)."""
    return config_from_dict(ScenarioConfig, {"duration": duration, "exploration": {**DESIGNS[name], "seed": seed}},
                            source="command line")


def one_run(job: tuple[str, int, float]) -> dict:
    result = run_cartesian(one_config(*job))
    axes = result.metrics
    return {"design": name, "seed": seed,
            "median": max(a["gain_rel_error_median"] for a in axes.values()),
            "max": max(a["gain_rel_error_max"] for a in axes.values()),
            "step_mm": 1e3 * max(a["max_reference_step_m"] for a in axes.values()),
            "cost_ratio": max(a["cost_ratio_vs_lqr"] for a in axes.values())}


def main(argv: list[str] | None = None) -> int:
    parser = cli.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=cli.nonnegative_int, nargs="+", default=[0, 1, 2], help="exploration seeds")
    parser.add_argument("--duration", type=cli.positive_float, default=251.4, help="simulated seconds per run")
    parser.add_argument("--out", default="out/tradeoff", help="output directory")
    parser.add_argument("--workers", type=cli.positive_int, default=2, help="process pool size")
    args = parser.parse_args(argv)
    for name in DESIGNS:                                   # every design is valid before anything runs
        one_config(name, args.seeds[0], args.duration)
    out = cli.output_directory(args.out)
    jobs = [(name, seed, args.duration) for name in DESIGNS for seed in args.seeds]
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(one_run, jobs))
    out = cli.make_output_directory(out)
    (out / "tradeoff.json").write_text(json.dumps(rows, indent=1))
    print("| exploration design | median gain error | max gain error | max reference step | cost ratio |")
    print("|---|---|---|---|---|")
    for name in DESIGNS:
        mine = [r for r in rows if r["design"] == name]
        worst = {key: max(r[key] for r in mine) for key in ("median", "max", "step_mm", "cost_ratio")}
        print(f"| {name} | {100 * worst['median']:.2f} % | {100 * worst['max']:.1f} % | {worst['step_mm']:.1f} mm | "
              f"{worst['cost_ratio']:.3f} |")
    print(f"(worst axis and worst of seeds {args.seeds}, {args.duration:g} s, real diagram)")
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))

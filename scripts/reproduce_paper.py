#!/usr/bin/env python
"""Reproduce the paper's figures from the real Drake diagrams.

    python scripts/reproduce_paper.py --out out/

Writes, in ``--out``: fig3_impedance_gain.png, fig4_interaction_force.png, fig5_cost_to_go.png,
gain_error.png, cartesian.csv and metrics.json (configuration + the numbers plotted).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from diagrams.config import CartesianConfig, config_from_dict
from diagrams.figures import fig3_impedance_gain, fig4_interaction_force, fig5_cost_to_go, gain_error_figure
from diagrams.simulate import run_cartesian, write_cartesian_csv, write_metrics


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="out", help="output directory (default: out/)")
    parser.add_argument("--duration", type=float, default=None,
                        help="simulated seconds (default: two environment periods, 251.4 s)")
    parser.add_argument("--seed", type=int, default=None, help="exploration seed")
    parser.add_argument("--config", default=None, help="JSON file, nested by block (see README)")
    parser.add_argument("--method", choices=("lstdq", "vi_stat", "paper"), default=None, help="learner method")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return parser.parse_args(argv)


def build_config(args: argparse.Namespace) -> CartesianConfig:
    data: dict = {}
    if args.config:
        with open(args.config, encoding="utf-8") as handle:
            data = json.load(handle)
    overrides: dict = {}
    if args.duration is not None:
        overrides["duration"] = args.duration
    if args.seed is not None:
        overrides.setdefault("exploration", {})["seed"] = args.seed
    if args.method is not None:
        overrides.setdefault("learner", {})["method"] = args.method
    config = config_from_dict(CartesianConfig, data) if data else CartesianConfig()
    return config_from_dict(CartesianConfig, overrides, base=config) if overrides else config


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    config = build_config(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = run_cartesian(config, include_lqr=True, quiet=args.quiet)
    fig3_impedance_gain(result, out / "fig3_impedance_gain.png")
    fig4_interaction_force(result, out / "fig4_interaction_force.png")
    fig5_cost_to_go(result, out / "fig5_cost_to_go.png")
    gain_error_figure(result, out / "gain_error.png")
    write_cartesian_csv(result, out / "cartesian.csv")
    write_metrics(out / "metrics.json", config, {"cartesian": result.metrics,
                                                 "timing": {"cartesian_wall_s": result.wall_s}})
    if not args.quiet:
        for axis, entry in result.metrics.items():
            print(f"{axis}: " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                          for k, v in entry.items()), file=sys.stderr)
    print(f"wrote {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())

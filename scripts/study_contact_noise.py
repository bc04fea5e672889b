"""Force-sensor noise study of contact mode: the real diagram at several noise levels and force models.

Usage::

    python scripts/study_contact_noise.py                         # the table of docs/contact.md
    python scripts/study_contact_noise.py --levels 0 0.002 --duration 60 --models fitted
"""
from __future__ import annotations

import argparse
import sys

from diagrams.config import ScenarioConfig
from diagrams.studies.contact_study import NoiseCase, format_table, noise_study
from systems.contact_learning import FORCE_MODELS


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--levels", type=float, nargs="+", default=[0.0, 0.002, 0.005],
                        help="white force-noise std values [N]")
    parser.add_argument("--models", nargs="+", default=["fitted", "measured"], choices=FORCE_MODELS)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--duration", type=float, default=251.4, help="simulated seconds per case")
    parser.add_argument("--out", default="contact_noise_study")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    for name, values in (("--levels", args.levels), ("--seeds", args.seeds)):
        if any(v < 0 for v in values):
            print(f"error: {name}: expected values >= 0, got {values}", file=sys.stderr)
            return 2
    if not args.duration > 0:
        print(f"error: --duration: expected > 0, got {args.duration}", file=sys.stderr)
        return 2
    cases = [NoiseCase(level, model, seed) for level in args.levels for model in args.models for seed in args.seeds]
    rows = noise_study(ScenarioConfig(duration=args.duration), cases, out=args.out, quiet=args.quiet)
    print(format_table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

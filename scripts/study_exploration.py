#!/usr/bin/env python
"""Single-axis exploration study of the Q-learning impedance learner (numpy only, no Drake diagram).

    python scripts/study_exploration.py            # the table of docs/exploration_study.md
    python scripts/study_exploration.py --quick    # defaults only, 5 seeds

The study itself (environment of eq. 69, learned loop against a frozen-time LQR loop driven by the
same exploration, metrics) is ``diagrams/studies/exploration_study.py``.
"""
from __future__ import annotations

import sys

from diagrams import cli
from diagrams.studies.exploration_study import run_study


def main(argv: list[str] | None = None) -> int:
    parser = cli.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="defaults only")
    parser.add_argument("--seeds", type=cli.positive_int, default=5, help="number of seeds (0 .. N-1, default 5)")
    args = parser.parse_args(argv)
    table = run_study(args.seeds, quick=args.quick)
    print("\nmedians over seeds (worst seed in brackets); gain errors over the second period")
    print("| design | median gain error | max gain error | max step [mm] | cost ratio | first < 1 % [k] | failed |")
    print("|---|---|---|---|---|---|---|")
    for line in table:
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))

#!/usr/bin/env python
"""The learner's defaults on a grid of environments, in the real Cartesian diagram.

    python scripts/study_environments.py [--out out/environments] [--seeds 0] [--learners default fixed]
                                         [--workers 1]

Grid: Ce_rate in {2.5e-4, 5e-4, 1e-3} rad/sample x (Ke, Ce_offset) in {(0.2, 0.11), (0.4, 0.11),
(0.2, 0.3), (2.0, 0.3)}, Ce_amplitude 0.1, two periods each (``diagrams/studies/environment_study.py``).
Writes ``DIR/environments.csv`` (one row per learner, seed, cell and axis), ``DIR/environments.md``
(worst axis per cell), ``DIR/environments.png`` (every cell's gain error) and ``DIR/metrics.json``
(configuration and every plotted number). Exit 0 when the default learner meets the targets in
every cell, 1 otherwise, 2 on bad options.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from diagrams.studies.environment_study import (LEARNERS, grid_cells, grid_figure, markdown_table, run_cell, study_config,
                                        write_csv)

CHOICES = {"default": "default (adaptive memory)", "fixed": "fixed memory (alpha 0.88, soft 0.95)"}


def _job(job: tuple) -> dict:
    cell, name, seed = job
    return run_cell(cell, LEARNERS[name], seed, name)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="out/environments", help="output directory")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="exploration seed(s)")
    parser.add_argument("--learners", nargs="+", default=["default", "fixed"], choices=sorted(CHOICES))
    parser.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.exit(2, f"error: --workers: expected an integer >= 1, got {args.workers}\n")
    if any(seed < 0 for seed in args.seeds):
        parser.exit(2, f"error: --seeds: expected integers >= 0, got {args.seeds}\n")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    jobs = [(cell, CHOICES[name], seed) for name in args.learners for seed in args.seeds for cell in grid_cells()]
    print(f"environment study: {len(jobs)} run(s) of 2 periods each, {args.workers} worker(s)", flush=True)
    start = time.perf_counter()
    rows = []
    with ProcessPoolExecutor(args.workers) as pool:
        for index, row in enumerate(pool.map(_job, jobs), 1):
            rows.append(row)
            print(f"  [{index}/{len(jobs)}] {row['learner']}, seed {row['seed']}, rate {row['Ce_rate']:g}, "
                  f"Ke {row['Ke']:g}, Ce_offset {row['Ce_offset']:g}: "
                  f"median {100 * max(row[a]['gain_rel_error_median'] for a in 'xy'):.3f} %, "
                  f"max {100 * max(row[a]['gain_rel_error_max'] for a in 'xy'):.2f} %, "
                  f"{'met' if row['meets_targets'] else 'MISSED'} ({row['wall_s']:.0f} s)", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(rows, out / "environments.csv")
    table = markdown_table(rows)
    (out / "environments.md").write_text(table + "\n", encoding="utf-8")
    grid_figure(rows, out / "environments.png")
    learners = {CHOICES[name]: LEARNERS[CHOICES[name]] for name in args.learners}
    with open(out / "metrics.json", "w", encoding="utf-8") as handle:
        json.dump({"config": study_config(learners, args.seeds, 2.0), "rows": rows,
                   "wall_s": time.perf_counter() - start}, handle, indent=1, default=float)
    print(table)
    default_ok = all(row["meets_targets"] for row in rows if row["learner"] == CHOICES["default"])
    print(f"wrote {out}/environments.csv, .md, .png, metrics.json; default meets every target: {default_ok}")
    return 0 if default_ok else 1


if __name__ == "__main__":
    sys.exit(main())

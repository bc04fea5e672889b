#!/usr/bin/env python
"""Run a sweep of seeded scenarios in parallel (local process pool, or a Dask cluster).

    python scripts/sweep.py --out out/sweep --mass-error 0 0.2 0.4 --seeds 0 1 --duration 20
    python scripts/sweep.py --out out/sweep --random 16 --mass-error 0 0.5 --profile sinusoid step
    python scripts/sweep.py --out out/sweep --dask tcp://scheduler:8786 ...    # pip install '.[dask]'
    python scripts/sweep.py --out out/sweep --efficiency ...                   # also time 1 worker

Writes ``DIR/sweep.csv`` (one row per run: its parameters, metrics, status, wall time),
``DIR/sweep_summary.png`` and ``DIR/sweep.json`` (spec, wall time, workers, parallel efficiency
when ``--efficiency`` is given). Each worker builds its own diagram from the run's picklable dict
(``diagrams/studies/sweep.py``); rows do not depend on where they ran.
"""
from __future__ import annotations

import json
import os
import sys

from diagrams import cli
from diagrams.studies.sweep import SweepSpec, expand, identity_columns, run_sweep, summary_plot, write_csv


def parse_args(argv=None):
    parser = cli.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="out/sweep", help="output directory")
    parser.add_argument("--mass-error", type=cli.nonnegative_float, nargs="+", default=[0.2], help="link-2 mass/inertia error(s)")
    parser.add_argument("--disturbance-scale", type=cli.nonnegative_float, nargs="+", default=[1.0], help="factor(s) on d(t)")
    parser.add_argument("--profile", nargs="+", default=["sinusoid"], choices=("sinusoid", "constant", "step"))
    parser.add_argument("--alpha", type=float, nargs="+", default=[0.88], help="learner forgetting factor(s)")
    parser.add_argument("--soft-update", type=float, nargs="+", default=[0.95], help="policy low-pass value(s)")
    parser.add_argument("--seeds", type=cli.nonnegative_int, nargs="+", default=[0], help="exploration seed(s)")
    parser.add_argument("--random", type=cli.positive_int, default=None, metavar="N",
                        help="N random runs drawn from [min, max] of each list instead of the grid")
    parser.add_argument("--random-seed", type=cli.nonnegative_int, default=0)
    parser.add_argument("--duration", type=cli.positive_float, default=20.0, help="simulated seconds per run (default 20)")
    parser.add_argument("--mode", choices=("full", "cartesian"), default="full")
    parser.add_argument("--wbar", type=cli.positive_float, default=1.0, help="fixed DOB design bound wbar [N m]")
    parser.add_argument("--dbar", type=cli.nonnegative_float, default=0.58, help="fixed DOB design bound dbar [N m]")
    parser.add_argument("--workers", type=cli.positive_int, default=None, help="local pool size (default: CPU count)")
    parser.add_argument("--dask", default=None, metavar="ADDRESS", help="dask.distributed scheduler address")
    parser.add_argument("--efficiency", action="store_true",
                        help="also run the sweep with 1 worker and report the parallel efficiency")
    return parser.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        spec = SweepSpec(mass_error=tuple(args.mass_error), disturbance_scale=tuple(args.disturbance_scale),
                         profile=tuple(args.profile), alpha=tuple(args.alpha), soft_update=tuple(args.soft_update),
                         seeds=tuple(args.seeds), kind="random" if args.random else "grid",
                         n_random=args.random or 4, random_seed=args.random_seed, duration=args.duration,
                         mode=args.mode, wbar=args.wbar, dbar=args.dbar)
    except ValueError as error:                 # the sweep's own checks (names the sweep field)
        raise cli.ConfigError(str(error), source="command line") from error
    runs = expand(spec)
    out = cli.make_output_directory(args.out)
    workers = args.workers or os.cpu_count() or 1
    where = f"dask at {args.dask}" if args.dask else f"{workers} local worker(s)"
    print(f"sweep: {len(runs)} run(s) of {spec.duration:g} s ({spec.mode}) on {where}", flush=True)
    rows, wall = run_sweep(runs, workers=workers, dask_address=args.dask)
    report = {"spec": {k: list(v) if isinstance(v, tuple) else v for k, v in vars(spec).items()},
              "n_runs": len(runs), "wall_s": wall, "executor": "dask" if args.dask else "local",
              "workers": None if args.dask else workers,
              "failed": sum(row["status"] != "ok" for row in rows)}
    if args.efficiency:
        serial_rows, serial_wall = run_sweep(runs, workers=1)
        parallel_workers = workers if not args.dask else None
        report["serial_wall_s"] = serial_wall
        report["speedup"] = serial_wall / wall
        if parallel_workers:
            report["parallel_efficiency"] = serial_wall / (parallel_workers * wall)
        report["rows_identical_to_serial"] = ([identity_columns(r) for r in rows]
                                              == [identity_columns(r) for r in serial_rows])
    write_csv(rows, out / "sweep.csv")
    summary_plot(rows, out / "sweep_summary.png")
    with open(out / "sweep.json", "w", encoding="utf-8") as handle:
        json.dump(report, handle, indent=2)
    print(f"wall {wall:.2f} s, {report['failed']} failed; wrote {out / 'sweep.csv'}")
    if args.efficiency:
        print(f"serial {report['serial_wall_s']:.2f} s, speed-up {report['speedup']:.2f}"
              + (f", parallel efficiency {report['parallel_efficiency']:.2f}" if "parallel_efficiency" in report else "")
              + f", rows identical: {report['rows_identical_to_serial']}")
    return 0 if report["failed"] == 0 else 1


if __name__ == "__main__":
    sys.exit(cli.run(main))

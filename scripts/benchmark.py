#!/usr/bin/env python
"""How fast the diagrams simulate: wall time per row, real-time factor, cost per block and of the
LMI design (what is measured and how: docs/performance.md).

    python scripts/benchmark.py --out out/            # the full benchmark (several minutes)
    python scripts/benchmark.py --quick --out out/    # reduced: 2 s simulated, 1 repeat (CI)

Output: the header and the result table on stdout, progress (one line per timed run) on stderr
(``--quiet``: none), ``DIR/benchmark.json`` with every number.

Rows (every one simulated for ``--duration`` s, default 251.4 s = two environment periods):

- ``full``: the default full scenario = the diagram of the *final* run of
  ``scripts/reproduce_paper.py`` (``diagrams.wiring.full.build_full_diagram`` with ``ScenarioConfig()``:
  learned Cartesian loop + LQR twin + reference smoother + IK + three true plants ``dob``,
  ``no_dob``, ``pd``, all loggers), error-controlled RK3 at accuracy 1e-6, max step T, with the
  ``DivergenceMonitor`` as in production. The DOB design uses fixed bounds (``--wbar``,
  ``--dbar``); the calibration runs of ``run_full`` are not part of the row.
- ``dob_only``: the production loop without baselines: learned loop + DOB + one plant.
- ``cartesian``: learned loop + LQR twin (``build_cartesian_diagram``), monitor on.
- ``floor``: the ``full`` diagram with every Python block replaced by Drake systems of the same
  port sizes (``ZeroOrderHold`` for each held / discrete state, ``MatrixGain`` / ``AffineSystem``
  for each feedthrough output, ``ConstantVectorSource`` for time-only outputs), the same plants,
  disturbance sources, zero-order hold, loggers and integrator, no monitor: Drake's own cost.
  ``floor_dob_only`` and ``floor_cartesian`` likewise.

- ``panda_full``: the diagram of the certified run of ``scripts/reproduce_paper.py --robot panda``
  (3 learners + LQR twins, smoother, differential IK, three true 7-joint plants), over
  ``--panda-duration`` (default 130 s, the run's length), sector design at wbar = 8.53, dbar =
  0.395 N m; ``panda_contact``: the certified run's diagram of ``--robot panda --mode contact``
  (learned loop + oracle twin in the medium), over ``--panda-contact-duration`` (default 20 s of
  the run's 251.4 s: a contact second costs ~1 s). ``floor_panda_full``, ``floor_panda_contact``:
  the same diagrams built again with every Python block swapped for Drake systems of the same ports
  (``build_panda_diagram(..., floor=True)``), the controllers a PD law around q0. The Panda rows and
  ``controller_tick`` need example-robot-data (``pip install -e ".[robots]"``); without it they are
  skipped with one ``note:`` line and ``benchmark.json`` lists them under ``skipped_rows``.
- ``null_full``, ``null_dob_only``, ``null_cartesian``, ``null_panda_full``, ``null_panda_contact``: the
  row's diagram with every Python block replaced by a Python block of the same ports, state groups and
  period that does no math (``diagrams/studies/benchmark_null.py``), with the floor's physics (plants at
  rest; the contact floor's arm in a Drake bushing medium): the cost of the block structure itself.
  ``floor_panda_contact_live_steps``: the contact floor with the integrator's maximum step chosen so
  that it takes the live ``panda_contact`` run's steps (Drake's own cost at the live motion's step count).
  From them ``benchmark.json["lower_bounds"]``: the lowest ratio each target can reach with the rows'
  block structure (docs/performance.md, "What the block structure allows").

Per-block costs are microseconds per tick of one block on a context taken from a simulated state
(inputs fixed, time advanced by T before each call so nothing is served from the cache).

The rows, their timing and ``benchmark.json`` are ``diagrams/studies/benchmark.py``; the floors
``diagrams/studies/benchmark_floors.py``, the null rows ``diagrams/studies/benchmark_null.py``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from diagrams import cli
from diagrams.studies.benchmark import ROWS, run_benchmark

ROBUSTNESS_SCRIPT = Path(__file__).resolve().with_name("robustness.py")   # the Monte-Carlo row runs it


def _rows(text: str) -> list[str]:
    """``--rows``: comma-separated names of :data:`ROWS`."""
    wanted = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in wanted if name not in ROWS]
    if unknown or not wanted:
        raise argparse.ArgumentTypeError(f"expected row names among {', '.join(ROWS)}, got {text!r}")
    return wanted


def parse_args(argv=None) -> argparse.Namespace:
    parser = cli.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="out", help="output directory (default out/)")
    parser.add_argument("--quick", action="store_true", help="reduced: 2 s simulated, 1 repeat (CI)")
    parser.add_argument("--duration", type=cli.positive_float, default=None, help="simulated seconds (default 251.4)")
    parser.add_argument("--repeats", type=cli.positive_int, default=None, help="repeats per row (default 3)")
    parser.add_argument("--wbar", type=cli.positive_float, default=1.0, help="DOB design bound wbar [N m] (default 1.0)")
    parser.add_argument("--dbar", type=cli.nonnegative_float, default=0.58,
                        help="DOB design bound dbar [N m] (default 0.58)")
    parser.add_argument("--mc-runs", type=cli.nonnegative_int, default=None,
                        help="Monte-Carlo row: runs of scripts/robustness.py (default 40, --quick 2; 0 skips it)")
    parser.add_argument("--mc-duration", type=cli.positive_float, default=None,
                        help="Monte-Carlo seconds per run (default 20, --quick 6)")
    parser.add_argument("--mc-workers", type=cli.positive_int, default=2, help="Monte-Carlo worker processes (default 2)")
    parser.add_argument("--rows", type=_rows, default=list(ROWS), help=f"comma-separated rows to run (default: all: "
                        f"{','.join(ROWS)})")
    parser.add_argument("--panda-duration", type=cli.positive_float, default=None,
                        help="simulated seconds of the panda_full rows (default 130, the --robot panda run; --quick or "
                             "--duration: that)")
    parser.add_argument("--panda-contact-duration", type=cli.positive_float, default=None,
                        help="simulated seconds of the panda_contact rows (default 20 of the run's 251.4; --quick or "
                             "--duration: that)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return parser.parse_args(argv)


def main(argv=None) -> int:
    return run_benchmark(parse_args(argv), ROBUSTNESS_SCRIPT)


if __name__ == "__main__":
    sys.exit(cli.run(main))

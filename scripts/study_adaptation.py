#!/usr/bin/env python
"""Where adapting pays: the learner and constant impedances against the oracle, over a grid of media.

    python scripts/study_adaptation.py [--out out/adaptation] [--seed 0] [--quick] [--quiet]

Two scales (the paper's cascade; the Panda medium of contact mode on its sampled model), a grid of damping
amplitude x stiffness range x rate per scale, and a tool moving between two materials
(``diagrams/studies/adaptation_study.py``). Writes ``DIR/adaptation.png`` (the maps and the materials' bars),
``DIR/adaptation.md`` (the table), ``DIR/adaptation.csv`` (one line per medium and policy) and
``DIR/metrics.json`` (configuration and every number). ``--quick``: the grid's corners at the paper rate and
one materials medium per scale. Progress on stderr (``--quiet``: none); exit 2 on bad options.
"""
from __future__ import annotations

import json
import sys
import time

from diagrams import cli
from diagrams.studies.adaptation_report import adaptation_figure, markdown_table, write_csv
from diagrams.studies.adaptation_study import run_study, study_configuration, study_media


def main(argv: list[str] | None = None) -> int:
    parser = cli.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="out/adaptation", help="output directory (default out/adaptation)")
    parser.add_argument("--seed", type=cli.nonnegative_int, default=0, help="exploration seed (default 0)")
    parser.add_argument("--quick", action="store_true", help="the grid's corners at the paper rate only")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    args = parser.parse_args(argv)
    out = cli.make_output_directory(args.out)
    media = study_media(args.quick)
    start = time.perf_counter()
    rows = run_study(media, args.seed, log=(lambda text: None) if args.quiet else
                     (lambda text: print(text, file=sys.stderr, flush=True)))
    wall = time.perf_counter() - start
    adaptation_figure(rows, out / "adaptation.png")
    (out / "adaptation.md").write_text(markdown_table(rows) + "\n", encoding="utf-8")
    write_csv(rows, out / "adaptation.csv")
    with open(out / "metrics.json", "w", encoding="utf-8") as handle:
        json.dump({"config": study_configuration(media, args.seed), "rows": rows, "wall_s": wall}, handle, indent=1)
    print(f"adaptation study: {len(rows)} media in {wall:.0f} s; wrote {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))

"""``dino report RUN_DIR... [--out docs/results]``: the results, regenerated from the runs.

Writes ``<out>.md`` and its PNG figures in ``<out>/`` (the ``report`` package).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from report import seeds
from report.results import Run, run_folders
from report.tables import write_readme_table, write_report


def add_flags(parser: argparse.ArgumentParser) -> None:
    parser.description = __doc__.split("\n\n")[0]
    parser.add_argument("runs", nargs="+", metavar="RUN_DIR",
                        help="run folders (runs/<run> or results/<run>), or a folder of them "
                             "(results/)")
    parser.add_argument("--out", default="docs/results",
                        help="folder of the figures; the report is <out>.md (default: "
                             "docs/results)")
    parser.add_argument("--readme", metavar="PATH",
                        help="also rewrite the short results table between <!-- results --> and "
                             "<!-- /results --> in this file (README.md)")
    parser.add_argument("--ship", action="store_true",
                        help="first make results/best (--policy best) the kept agent of the best "
                             "seed of the default configuration, by its own evaluation; its "
                             "weights are read where its eval.json found them (runs/<run>/best)")


def ship(runs: list[Run]) -> None:
    chosen = seeds.choose(runs)
    if chosen is None:
        raise ValueError("no run of the default configuration has evaluated while training and "
                         "been evaluated: nothing to ship (run scripts/experiment.sh first)")
    done = "now holds" if seeds.ship(chosen) else "already holds"
    print(f"results/best {done} {chosen.name}'s kept agent")


def run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    try:
        runs = [Run.load(path) for path in run_folders(args.runs)]
        if args.ship:
            ship(runs)
        if args.readme:
            write_readme_table(runs, Path(args.readme))
    except (OSError, ValueError, KeyError) as exc:
        print(f"dino report: error: {exc}", file=sys.stderr)
        return 2
    md = write_report(runs, Path(args.out))
    print(f"wrote {md} and its figures in {args.out}/" + (f", and the table in {args.readme}"
                                                         if args.readme else ""))
    return 0

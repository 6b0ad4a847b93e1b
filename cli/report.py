"""``dino report RUN_DIR... [--out docs/results]``: the results, regenerated from the runs.

Writes ``<out>.md`` and its PNG figures in ``<out>/`` (the ``report`` package).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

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


def run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    try:
        runs = [Run.load(path) for path in run_folders(args.runs)]
        if args.readme:
            write_readme_table(runs, Path(args.readme))
    except (OSError, ValueError, KeyError) as exc:
        print(f"dino report: error: {exc}", file=sys.stderr)
        return 2
    md = write_report(runs, Path(args.out))
    print(f"wrote {md} and its figures in {args.out}/" + (f", and the table in {args.readme}"
                                                         if args.readme else ""))
    return 0

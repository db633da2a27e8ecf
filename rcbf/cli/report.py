"""``rcbf report``: markdown and plots from a sweep's results CSV."""

from __future__ import annotations

import argparse
import os

from rcbf.cli.common import UsageError, check_output_folder


def add_parser(sub) -> None:
    report = sub.add_parser("report", help="markdown and plots from sweep results",
                            description="Tables and plots of a sweep's results: where each effect first breaks "
                            "the safe set, by how much, and (with the prediction) whether the RC diverges.")
    report.add_argument("file", help="sweep results FILE.csv")
    report.add_argument("--out", default="out/report", help="folder for report.md and plots")


def cmd_report(args: argparse.Namespace) -> int:
    """Validate, write the report, print where it is."""
    from rcbf.robustness.report import make_report, read_results

    if not os.path.isfile(args.file):
        raise UsageError(f"report FILE {args.file}: no such file")
    check_output_folder("--out", args.out)
    read_results(args.file)  # bad input fails here, before anything is written
    print(make_report(args.file, args.out))
    return 0

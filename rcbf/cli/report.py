"""``rcbf report``: markdown and plots from a sweep's results CSV."""

from __future__ import annotations

import argparse
import os

from rcbf.cli.common import UsageError, check_output_folder, warn


def add_parser(sub) -> None:
    report = sub.add_parser("report", help="markdown and plots from sweep results",
                            description="Tables and plots of a sweep's results by controller and filter: where "
                            "each effect first breaks the safe set (over continuous time, with the violation at "
                            "the samples beside it), by how much, the swept parameters, the combined cases, and "
                            "(with the prediction) whether the RC diverges. Older results files are read with "
                            "defaults for the columns they lack (the report names them).")
    report.add_argument("file", help="sweep results FILE.csv")
    report.add_argument("--out", default="out/report", help="folder for report.md and plots")


def cmd_report(args: argparse.Namespace) -> int:
    """Validate, write the report, print where it is (a warning first for an older results layout)."""
    from rcbf.robustness.report import load_results, make_report

    if not os.path.isfile(args.file):
        raise UsageError(f"report FILE {args.file}: no such file")
    check_output_folder("--out", args.out)
    _, missing = load_results(args.file)  # bad input fails here, before anything is written
    if missing:
        shown = ", ".join(missing[:6]) + (f" and {len(missing) - 6} more" if len(missing) > 6 else "")
        warn(f"report FILE {args.file}: an older results layout without {shown}; read with defaults "
             "(the report's header says which)")
    print(make_report(args.file, args.out))
    return 0

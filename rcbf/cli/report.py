"""``rcbf report``: markdown and plots from a sweep's results CSV."""

from __future__ import annotations

import argparse
import os

from rcbf.cli.common import UsageError, check_output_folder, warn
from rcbf.views.files import OutputError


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
    from rcbf.robustness.report import make_report
    from rcbf.robustness.results import read_results_file

    if not os.path.isfile(args.file):
        raise UsageError(f"report FILE {args.file}: no such file")
    check_output_folder("--out", args.out)
    read = read_results_file(args.file)  # bad input fails here, before anything is written
    if read.missing:
        missing = read.missing
        shown = ", ".join(missing[:6]) + (f" and {len(missing) - 6} more" if len(missing) > 6 else "")
        warn(f"report FILE {args.file}: an older results layout without {shown}; read with defaults "
             "(the report's header says which)")
    if read.truncated is not None:
        warn(f"report FILE {args.file}: its last line has no line end (a sweep stopped while writing it): "
             f"dropped {read.truncated[:40]!r}{'...' if len(read.truncated) > 40 else ''}; "
             f"{len(read.rows)} complete rows read (the sweep's --resume runs that case again)")
    try:
        path = make_report(args.file, args.out, read=read)
    except OSError as ex:  # a full disk or the like, mid-report: name the flag and the file
        where = f" {ex.filename}" if ex.filename else ""
        raise OutputError(f"--out {args.out}: cannot write{where} ({ex.strerror or ex})") from None
    print(path)
    return 0

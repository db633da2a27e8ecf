"""``rcbf paper``: the paper's Tables 2 and 3, ours beside theirs, on either backend."""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import replace

from rcbf.backends import BACKENDS
from rcbf.cli import args as cli_args
from rcbf.cli.common import (
    UsageError,
    check_output_folder,
    jsonable,
    prepare_output,
    progress_lines,
    warn_amplifier,
)
from rcbf.core.config import PAPER_TS
from rcbf.views.files import OutputError

PAPER_VARIANTS = ("stated", "simulink-pd")
# Simulink's discrete PID filters the derivative as Kd N / (1 + N Ts/(z - 1)) (Forward Euler); its default
# N = 100 1/s with Ts = 5 ms equals our backward-difference filter with Tf = Ts (pole 0.5, gain Kd N).
SIMULINK_PD_FILTER_S = PAPER_TS
BOTH = "both"  # every registered backend, one table each


def add_parser(sub) -> None:
    paper = sub.add_parser("paper", help="the paper's Tables 2 and 3, ours beside theirs",
                           description="The paper's four controllers with and without its disturbance; our "
                           "metrics beside its Tables 2 and 3, with the residuals explained.")
    paper.add_argument("--backend", default="linear", choices=(*BACKENDS, BOTH),
                       help="the plant (both: every backend, one table each)")
    paper.add_argument("--json", action="store_true", help="print the tables as JSON")
    paper.add_argument("--markdown", default=None,
                       help="also write the tables here (default out/paper-tables[-VARIANT].md; '' for none)")
    paper.add_argument("--rerun", help="save one recording per backend into this folder")
    paper.add_argument(
        "--variant", default="stated", choices=PAPER_VARIANTS,
        help="stated: the paper's design; simulink-pd: PD and PD-CBF rows with the derivative filter of a "
        "Simulink discrete PID block (N = 100, Forward Euler: Tf = 0.005 s)",
    )
    cli_args.add_scenario(paper)
    cli_args.add_plant_and_gains(paper)
    cli_args.add_safety(paper)
    cli_args.add_physics(paper)


def markdown_path(args: argparse.Namespace) -> str | None:
    """Where the tables go: the given --markdown, or out/paper-tables.md (variant-named when not stated)."""
    if args.markdown is not None:
        return args.markdown or None
    suffix = "" if args.variant == "stated" else f"-{args.variant}"
    return os.path.join("out", f"paper-tables{suffix}.md")


def cmd_paper(args: argparse.Namespace) -> int:
    from rcbf.paper.tables import paper_tables, render_tables, render_text, write_markdown

    backends = list(BACKENDS) if args.backend == BOTH else [args.backend]
    # Validates every shared flag before any work; each run sets its own backend ("both" is not one).
    base = cli_args.spec_from_args(args, controller="rc", backend=backends[0])
    md = markdown_path(args)
    prepare_output("--markdown", md)
    if args.rerun:
        if not os.path.isdir(args.rerun):
            raise UsageError(f"--rerun {args.rerun}: not an existing folder")
        check_output_folder("--rerun", args.rerun)  # and one that takes a file
    failed: OutputError | None = None
    pd_rows = replace(base.gains, pd_filter_s=SIMULINK_PD_FILTER_S) if args.variant == "simulink-pd" else None
    result = paper_tables(base, backends, progress=None if args.json else progress_lines("paper"),
                          pd_rows_gains=pd_rows)
    over = {}  # the rows whose applied voltage the SRV02's amplifier could not give
    for (be, case, c), tr in result.trajectories.items():
        if tr.n_steps:
            over[f"{c} ({case}, {be})"] = float(abs(tr.u).max())
    if over:
        worst = max(over, key=over.get)
        from rcbf.core.datasheet import AMPLIFIER_RANGE_V

        beyond = [name for name, v in over.items() if v > AMPLIFIER_RANGE_V]
        warn_amplifier(over[worst], f"the applied voltage of {len(beyond)} of {len(over)} rows (worst: {worst})")
    if md:
        try:
            write_markdown(render_tables(result, variant=args.variant), md)
        except OSError as ex:  # a full disk or the like: the tables still print below, then exit 1
            failed = OutputError(f"--markdown {md}: cannot write ({ex.strerror or ex}); no file written")
    if args.rerun:
        from rcbf.views import recording

        for be in backends:
            runs = [(f"/{be}/{case}/{c}", tr) for (b, case, c), tr in result.trajectories.items() if b == be]
            recording.save_recording(os.path.join(args.rerun, f"paper-{be}.rrd"), runs)
    if args.json:
        print(json.dumps(jsonable({"variant": args.variant, **result.metrics_json()})))
    else:
        print(render_text(result, variant=args.variant), end="")
    if failed is not None:
        raise failed
    return 0

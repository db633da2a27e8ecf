"""The ``rcbf`` command: its parser and the dispatch to one module per command (rcbf.cli.*)."""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Sequence

from rcbf.cli.common import (
    EXIT_USAGE,
    Parser,
    Terminated,
    UsageError,
    exit_status_of,
    handle_stop_signals,
    interrupted_by,
    stop_signal_received,
)
from rcbf.core.config import ConfigError

DESCRIPTION = """\
rcbf: a test bench for safe periodic tracking on a Quanser SRV02 rotary servo. It runs the paper's PD and
repetitive controllers with a control-barrier-function safety filter, or your own controller and filter, on the
ideal linear model or a MuJoCo multibody model of the servo, with unmodelled effects, in sweeps and in the
Rerun viewer. `rcbf COMMAND --help` shows each command's flags and defaults."""

# command -> "module:function"; modules are imported only when their command runs (MuJoCo, Rerun, Dask are slow).
COMMANDS = {
    "run": "rcbf.cli.run:cmd_run",
    "paper": "rcbf.cli.paper:cmd_paper",
    "compare": "rcbf.cli.compare:cmd_compare",
    "identify": "rcbf.cli.identify:cmd_identify",
    "figures": "rcbf.cli.figures:cmd_figures",
    "recordings": "rcbf.cli.figures:cmd_recordings",
    "sweep": "rcbf.cli.sweep:cmd_sweep",
    "report": "rcbf.cli.report:cmd_report",
    "effects": "rcbf.cli.main:cmd_effects",
    "experiment": "rcbf.cli.experiment:cmd_experiment",
    "calibrate": "rcbf.cli.calibrate:cmd_calibrate",
}


def build_parser() -> Parser:
    from rcbf import __version__
    from rcbf.cli import calibrate, compare, experiment, figures, identify, paper, report, run, sweep

    parser = Parser(prog="rcbf", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"rcbf {__version__}")
    sub = parser.add_subparsers(dest="command", parser_class=Parser, metavar="COMMAND")
    run.add_parser(sub)
    paper.add_parser(sub)
    compare.add_parser(sub)
    identify.add_parser(sub)
    figures.add_parsers(sub)
    sweep.add_parser(sub)
    report.add_parser(sub)
    experiment.add_parser(sub)
    calibrate.add_parser(sub)
    sub.add_parser("effects", help="list the unmodelled effects: units, neutral and default values, sources",
                   description="Every effect --effect NAME=VALUE takes, with its unit, the value that changes "
                   "nothing, a realistic default and where that default comes from.")
    return parser


def cmd_effects(args) -> int:
    from rcbf.parts.effects import describe_all

    print(describe_all())
    return 0


def _dispatch(args) -> int:
    if args.command not in COMMANDS:
        raise UsageError(f"a command is required: {', '.join(COMMANDS)} (rcbf --help)")
    module, func = COMMANDS[args.command].split(":")
    return getattr(importlib.import_module(module), func)(args)


EXIT_BROKEN_PIPE = 128 + 13  # as a shell reports a process ended by SIGPIPE


def _tolerant_output() -> None:
    """Text the terminal's encoding cannot show (a case named in Unicode under PYTHONIOENCODING=ascii or a C
    locale) is written as backslash escapes instead of ending the command with UnicodeEncodeError."""
    for stream in (sys.stdout, sys.stderr):
        reconfigure = getattr(stream, "reconfigure", None)
        if reconfigure is not None:
            try:
                reconfigure(errors="backslashreplace")
            except (ValueError, OSError):  # a closed or detached stream: nothing to print to anyway
                pass


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``rcbf`` console script; returns the exit status."""
    _tolerant_output()
    # Rerun's own log lines (its write errors, for one) would interleave with rcbf's one-line reports; rcbf
    # checks every recording it writes and says what failed. RUST_LOG set by the user is kept.
    os.environ.setdefault("RUST_LOG", "off")
    handle_stop_signals()
    try:
        args = build_parser().parse_args(argv)
        return _dispatch(args)
    except (UsageError, ConfigError) as ex:
        print(f"rcbf: error: {ex}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as ex:
        print("rcbf: interrupted" if not isinstance(ex, Terminated) else f"rcbf: stopped by {interrupted_by()}",
              file=sys.stderr)
        return exit_status_of(ex)
    except ImportError:
        # A stop signal during a C extension's initialisation (MuJoCo's, numpy's) surfaces as "ImportError:
        # initialization failed", not as the signal's exception: it is still the signal.
        if stop_signal_received():
            print(f"rcbf: stopped by {interrupted_by()}", file=sys.stderr)
            return exit_status_of()
        raise
    except BrokenPipeError:  # stdout's reader left (`rcbf run --json | head`): the Unix way is a quiet exit
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at interpreter exit
        except (OSError, ValueError):
            pass
        return EXIT_BROKEN_PIPE
    except OSError as ex:  # a file could not be read or written mid-run (the inputs were checked up front)
        print(f"rcbf: error: {ex}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())

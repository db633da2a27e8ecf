"""The command line: argparse front end; the only module that prints and exits."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

from rcbf.core.config import (
    CONTROLLERS,
    DISTURBANCES,
    INJECTIONS,
    PAPER_AMPLITUDE,
    PAPER_DURATION,
    PAPER_KD,
    PAPER_KP,
    PAPER_LAMBDA,
    PAPER_PERIOD,
    PAPER_THETA_MAX,
    PAPER_TS,
    REFERENCES,
    CBFParams,
    ConfigError,
    ControllerParams,
    PlantParams,
    Scenario,
)

if TYPE_CHECKING:
    from rcbf.cli.recorder import BackgroundRecording

EXIT_USAGE = 2
PAPER_VARIANTS = ("stated", "simulink-pd")
# Simulink's discrete PID filters the derivative as Kd N / (1 + N Ts/(z - 1)) (Forward Euler); its default
# N = 100 1/s with Ts = 5 ms equals our backward-difference filter with Tf = Ts (pole 0.5, gain Kd N).
SIMULINK_PD_FILTER_S = PAPER_TS
EXIT_INTERRUPTED = 130


class UsageError(Exception):
    """Bad input discovered after parsing; printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump), exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)


def _finite_float(name: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number (got {text!r})") from None
        if math.isnan(value):
            raise argparse.ArgumentTypeError(f"{name} must be a number (got {text!r})")
        return value

    return parse


def _seed(text: str) -> int:
    """``--seed``: a whole number >= 0 (numpy's generators refuse negative seeds)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"--seed must be a whole number >= 0 (got {text!r})")
    return value


def _probe_writable(folder: str) -> None:
    """Create and remove a temporary file in ``folder`` (``os.access`` says yes to root everywhere)."""
    fd, probe = tempfile.mkstemp(prefix=".rcbf-probe.", dir=folder)
    os.close(fd)
    os.unlink(probe)


def _check_output_path(flag: str, path: str | None) -> None:
    """Refuse an output file whose folder does not exist or does not take a file, before any work is done."""
    if not path:
        return
    folder = os.path.dirname(os.path.abspath(path)) or "."
    if os.path.isdir(path):
        raise UsageError(f"{flag} {path}: is a folder; give a file name")
    if not os.path.isdir(folder):
        raise UsageError(f"{flag} {path}: folder {folder} does not exist")
    try:
        _probe_writable(folder)
    except OSError:
        raise UsageError(f"{flag} {path}: folder {folder} is not writable") from None


def check_rerun_path(path: str | None) -> None:
    """``--rerun FILE.rrd``: the viewer opens a recording by its .rrd suffix, so no other name is taken."""
    if path and not path.endswith(".rrd"):
        raise UsageError(f"--rerun {path}: give a FILE.rrd (the Rerun viewer opens recordings by that suffix)")
    _check_output_path("--rerun", path)


DEFAULT_OUT_DIR = "out"  # default outputs go here; it is created on demand (and ignored by git)


def _make_default_out(path: str) -> None:
    """Create ``out/`` when ``path`` lies directly in it: the default outputs' folder exists on demand."""
    if os.path.dirname(os.path.normpath(path)) == DEFAULT_OUT_DIR:
        os.makedirs(DEFAULT_OUT_DIR, exist_ok=True)


def check_output_folder(flag: str, path: str) -> None:
    """Refuse an output folder that could not be written, before any work is done; create nothing.

    An existing folder must take a file; a missing one must be creatable (its parent exists). Both are
    probed by creating and removing a temporary entry. The default output folder ``out/`` is the exception:
    it is created on demand, as for files.
    """
    _make_default_out(path)
    if os.path.exists(path) and not os.path.isdir(path):
        raise UsageError(f"{flag} {path}: exists and is not a folder")
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(path) and not os.path.isdir(parent):
        raise UsageError(f"{flag} {path}: folder {parent} does not exist")
    try:
        if os.path.isdir(path):
            _probe_writable(path)
        else:
            os.mkdir(path)
            os.rmdir(path)
    except OSError as ex:
        raise UsageError(f"{flag} {path}: cannot write there ({ex.strerror})") from None


def _prepare_output(flag: str, path: str | None) -> None:
    """Create the default output folder, or refuse a user-given path whose folder is missing or read-only."""
    if not path:
        return
    _make_default_out(path)
    _check_output_path(flag, path)


def _add_physical(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("plant and controller parameters (paper defaults)")
    g.add_argument("--K", type=_finite_float("--K"), default=PlantParams().K, help="plant gain, rad/(V s)")
    g.add_argument("--tau", type=_finite_float("--tau"), default=PlantParams().tau, help="time constant, s")
    g.add_argument("--ts", type=_finite_float("--ts"), default=PAPER_TS, help="control period, s")
    g.add_argument("--kp", type=_finite_float("--kp"), default=PAPER_KP, help="PD proportional gain, V/rad")
    g.add_argument("--kd", type=_finite_float("--kd"), default=PAPER_KD, help="PD derivative gain, V s/rad")
    g.add_argument(
        "--pd-filter", type=_finite_float("--pd-filter"), default=0.0,
        help="derivative filter time constant, s (0 = the paper's stated pure backward difference)",
    )
    g.add_argument("--lambda", dest="lambda_", type=_finite_float("--lambda"), default=PAPER_LAMBDA,
                   help="CBF poles p1 = p2 = lambda, 1/s")
    g.add_argument("--theta-max", type=_finite_float("--theta-max"), default=PAPER_THETA_MAX,
                   help="position limit, rad")
    g.add_argument("--u-min", type=_finite_float("--u-min"), default=-math.inf,
                   help="optional lower input bound in the CBF-QP, V")
    g.add_argument("--u-max", type=_finite_float("--u-max"), default=math.inf,
                   help="optional upper input bound in the CBF-QP, V")
    g.add_argument("--physics-dt", type=_finite_float("--physics-dt"), default=1e-4,
                   help="MuJoCo physics timestep, s (the control period must be a whole number of them)")
    g.add_argument("--model", default=None, help="MJCF file for the MuJoCo backend (default models/srv02.xml)")


def _add_scenario(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("scenario")
    g.add_argument("--reference", default="paper", help=f"one of {', '.join(REFERENCES)}")
    g.add_argument("--reference-file", default="", help="CSV with one period of samples (for --reference csv)")
    g.add_argument("--amplitude", type=_finite_float("--amplitude"), default=PAPER_AMPLITUDE, help="rad")
    g.add_argument("--period", type=_finite_float("--period"), default=PAPER_PERIOD, help="s")
    g.add_argument("--ramp-fraction", type=_finite_float("--ramp-fraction"), default=0.25,
                   help="for --reference trapezoid: fraction of the half period spent ramping")
    g.add_argument("--disturbance", default="none", help=f"one of {', '.join(DISTURBANCES)}")
    g.add_argument("--injection", default="input", help=f"one of {', '.join(INJECTIONS)}")
    g.add_argument("--duration", type=_finite_float("--duration"), default=PAPER_DURATION, help="s")


def build_parser() -> _Parser:
    parser = _Parser(prog="rcbf", description=__doc__)
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)

    run = sub.add_parser("run", help="one closed-loop run")
    run.add_argument("--controller", default="rc-cbf", help=f"one of {', '.join(CONTROLLERS)}")
    run.add_argument("--backend", default="linear", help="linear or mujoco")
    _add_scenario(run)
    _add_physical(run)
    run.add_argument("--trace", help="write the per-step trace to FILE.csv")
    run.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    run.add_argument("--rerun", help="save a Rerun recording to FILE.rrd")
    run.add_argument("--spawn", action="store_true", help="open the Rerun viewer on the run")
    run.add_argument("--effect", action="append", default=[], metavar="NAME=VALUE",
                     help="unmodeled effect (repeatable); see `rcbf effects`")
    run.add_argument("--seed", type=_seed, default=0, help="seed for random effects (noise)")

    paper = sub.add_parser("paper", help="the paper's Tables 2 and 3, ours beside theirs")
    paper.add_argument("--backend", default="linear", help="linear, mujoco or both")
    paper.add_argument("--json", action="store_true", help="print the tables as JSON")
    paper.add_argument("--markdown", default="out/paper-tables.md", help="also write the tables here")
    paper.add_argument("--rerun", help="save one recording per backend into this folder")
    paper.add_argument(
        "--variant", default="stated",
        help="stated (the paper's design, default) or simulink-pd (PD and PD-CBF rows with the derivative "
        "filter of a Simulink discrete PID block, N = 100, Forward Euler: Tf = 0.005 s)",
    )
    _add_scenario(paper)
    _add_physical(paper)

    compare = sub.add_parser("compare", help="every controller on both backends; max |theta_mujoco - theta_linear|")
    compare.add_argument("--json", action="store_true")
    compare.add_argument("--rerun", help="save both backends' runs to FILE.rrd")
    compare.add_argument("--dt-sweep", action="store_true", help="also show the scaling with the physics timestep")
    _add_scenario(compare)
    _add_physical(compare)

    ident = sub.add_parser("identify", help="identify K and tau from a backend")
    ident.add_argument("--backend", default="mujoco", help="linear or mujoco")
    ident.add_argument("--json", action="store_true")
    ident.add_argument("--plot", default="out/identify-bode.png", help="Bode plot PNG ('' for none)")
    ident.add_argument("--effect", action="append", default=[], metavar="NAME=VALUE")
    ident.add_argument("--physics-dt", type=_finite_float("--physics-dt"), default=1e-4)
    ident.add_argument("--model", default=None, help="MJCF file (default models/srv02.xml)")

    figs = sub.add_parser("figures", help="render the paper's figures as PNGs")
    figs.add_argument("--out", default="out/figures", help="folder for the PNGs")
    figs.add_argument("--backend", default="linear", help="linear or mujoco (mujoco adds the residual plot)")
    figs.add_argument("--duration", type=_finite_float("--duration"), default=PAPER_DURATION)

    recs = sub.add_parser("recordings", help="regenerate the example Rerun recordings in recordings/")
    recs.add_argument("--out", default="recordings", help="folder for the .rrd files")
    recs.add_argument("--duration", type=_finite_float("--duration"), default=PAPER_DURATION)

    sweep = sub.add_parser("sweep", help="run a robustness scenario file")
    sweep.add_argument("file", help="scenario FILE.toml")
    sweep.add_argument("--workers", type=int, default=2)
    sweep.add_argument("--out", required=True, help="results FILE.csv (one row per finished case)")
    sweep.add_argument("--resume", action="store_true", help="run only the cases missing from --out")
    sweep.add_argument("--dask", default="", metavar="ADDRESS", help="Dask scheduler address")

    report = sub.add_parser("report", help="markdown and plots from sweep results")
    report.add_argument("file", help="sweep results FILE.csv")
    report.add_argument("--out", default="out/report", help="folder for report.md and plots")

    sub.add_parser("effects", help="list the unmodeled effects, their units, neutral and default values")
    return parser


def _params(args: argparse.Namespace) -> tuple[PlantParams, ControllerParams, CBFParams]:
    plant = PlantParams(K=args.K, tau=args.tau)
    ctrl = ControllerParams(kp=args.kp, kd=args.kd, ts=args.ts, period_s=args.period, pd_filter_s=args.pd_filter)
    cbf = CBFParams(lambda_=args.lambda_, theta_max_rad=args.theta_max, u_min_V=args.u_min, u_max_V=args.u_max)
    return plant, ctrl, cbf


def _scenario(args: argparse.Namespace, controller: str, disturbance: str | None = None) -> Scenario:
    return Scenario(
        controller=controller,
        reference=args.reference,
        amplitude_rad=args.amplitude,
        disturbance=args.disturbance if disturbance is None else disturbance,
        injection=args.injection,
        duration_s=args.duration,
        ramp_fraction=args.ramp_fraction,
        csv_path=args.reference_file,
    )


def jsonable(value):
    """Metrics to JSON: NaN and infinities become null."""
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _progress_bar(total: int, desc: str, enabled: bool):
    """A tqdm bar on stderr (only on a terminal unless forced), returned as a progress(k, n) callback."""
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit="step", file=sys.stderr, disable=None if enabled else True,
               leave=False)

    def update(k: int, n: int) -> None:
        bar.update(k - bar.n)
        if k >= n:
            bar.close()

    return update, bar


def cmd_run(args: argparse.Namespace) -> int:
    if args.backend not in ("linear", "mujoco"):
        raise UsageError(f"--backend must be one of linear, mujoco (got {args.backend!r})")
    plant, ctrl, cbf = _params(args)
    scenario = _scenario(args, args.controller)
    _check_output_path("--trace", args.trace)
    check_rerun_path(args.rerun)
    if args.spawn:
        from rcbf.views.recording import check_viewer

        try:
            check_viewer()
        except (FileNotFoundError, RuntimeError) as ex:
            raise UsageError(f"--spawn: {ex}") from None
    # A single run logs at the root: /signals, /cbf, /servo (DESIGN.md). The recorder starts before
    # _run_and_report imports python-control, so that it imports Rerun and opens the file meanwhile.
    from rcbf.cli.recorder import BackgroundRecording

    with BackgroundRecording(args.rerun, [""]) if args.rerun else contextlib.nullcontext() as recorder:
        return _run_and_report(args, plant, ctrl, cbf, scenario, recorder)


def _run_and_report(
    args: argparse.Namespace,
    plant: PlantParams,
    ctrl: ControllerParams,
    cbf: CBFParams,
    scenario: Scenario,
    recorder: BackgroundRecording | None,
) -> int:
    """The body of ``rcbf run`` once its inputs are checked; ``recorder`` (if any) is given the run."""
    from rcbf.cli.recorder import RecordingError
    from rcbf.core.metrics import compute_metrics
    from rcbf.core.trajectory import write_trace_csv
    from rcbf.robustness.effects import build_effects
    from rcbf.runner import n_steps_for, simulate

    fx = build_effects(args.effect, args.backend, seed=args.seed, plant=plant, ts=ctrl.ts, cbf=cbf)
    n = n_steps_for(scenario.duration_s, ctrl.ts)
    progress, bar = _progress_bar(n, f"{args.controller} on {args.backend}", enabled=n >= 20000)
    traj = simulate(
        scenario, fx.plant, ctrl, fx.cbf, backend=fx.backend(args.backend, plant, ctrl.ts, args.physics_dt, args.model),
        sensor=fx.sensor, actuator=fx.actuator, design_plant=plant, progress=progress,
    )
    bar.close()
    interrupted = bool(traj.meta.get("interrupted"))
    traj.meta["effects"] = fx.describe()
    if args.trace:
        write_trace_csv(traj, args.trace)
    runs = [("", traj)]
    metrics = compute_metrics(traj)
    metrics["interrupted"] = interrupted
    if args.json:
        print(json.dumps(jsonable(metrics)))
    else:
        _print_metrics(metrics)
    if recorder is not None:  # after the metrics, which are out even if the recording fails
        try:
            recorder.finish(runs)
        except RecordingError as ex:
            print(f"rcbf: error: --rerun {args.rerun}: {ex}", file=sys.stderr)
            return 1
    if args.spawn:  # last: the run's files and metrics are out even if the viewer fails
        from rcbf.views import recording

        try:
            recording.spawn_viewer(runs)
        except RuntimeError as ex:
            print(f"rcbf: error: --spawn: the Rerun viewer did not take the run: {str(ex).splitlines()[0]}",
                  file=sys.stderr)
            return 1
    if interrupted:
        print(f"rcbf: interrupted after {traj.n_steps} of {n} steps; what was computed is kept", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


def _print_metrics(metrics: dict) -> None:
    for key, value in metrics.items():
        if isinstance(value, float):
            print(f"{key:>22}: {value:.6g}")
        else:
            print(f"{key:>22}: {value}")


def cmd_paper(args: argparse.Namespace) -> int:
    from rcbf.paper.tables import paper_tables, render_tables, write_markdown

    backends = {"linear": ["linear"], "mujoco": ["mujoco"], "both": ["linear", "mujoco"]}.get(args.backend)
    if backends is None:
        raise UsageError(f"--backend must be one of linear, mujoco, both (got {args.backend!r})")
    plant, ctrl, cbf = _params(args)
    _scenario(args, "rc")  # validate the scenario flags before any work
    _prepare_output("--markdown", args.markdown)
    if args.rerun:
        if not os.path.isdir(args.rerun):
            raise UsageError(f"--rerun {args.rerun}: not an existing folder")
        check_output_folder("--rerun", args.rerun)  # and one that takes a file
    if args.variant not in PAPER_VARIANTS:
        raise UsageError(f"--variant must be one of {', '.join(PAPER_VARIANTS)} (got {args.variant!r})")
    pd_rows = replace(ctrl, pd_filter_s=SIMULINK_PD_FILTER_S) if args.variant == "simulink-pd" else None
    result = paper_tables(
        backends, lambda c, dist: _scenario(args, c, dist), plant, ctrl, cbf, physics_dt_s=args.physics_dt,
        progress=not args.json, pd_rows_ctrl=pd_rows, model_path=args.model,
    )
    text = render_tables(result)
    if args.markdown:
        write_markdown(text, args.markdown)
    if args.rerun:
        from rcbf.views import recording

        for be in backends:
            runs = [(f"/{be}/{case}/{c}", tr) for (b, case, c), tr in result.trajectories.items() if b == be]
            recording.save_recording(os.path.join(args.rerun, f"paper-{be}.rrd"), runs)
    if args.json:
        print(json.dumps(jsonable(result.metrics_json())))
    else:
        print(text)
    return 0


# Subcommands implemented elsewhere, imported only when used (MuJoCo, Rerun and Dask load slowly).
LAZY_COMMANDS = {
    "compare": "rcbf.paper.compare:cmd_compare",
    "identify": "rcbf.cli.identify:cmd_identify",
    "figures": "rcbf.cli.figures:cmd_figures",
    "recordings": "rcbf.cli.figures:cmd_recordings",
    "sweep": "rcbf.robustness.sweep:cmd_sweep",
    "report": "rcbf.robustness.report:cmd_report",
}


def cmd_effects(args: argparse.Namespace) -> int:
    from rcbf.robustness.effects import describe_all

    print(describe_all())
    return 0


def _dispatch(args: argparse.Namespace) -> int:
    local = {"run": cmd_run, "paper": cmd_paper, "effects": cmd_effects}
    if args.command in local:
        return local[args.command](args)
    if args.command in LAZY_COMMANDS:
        import importlib

        module, func = LAZY_COMMANDS[args.command].split(":")
        return getattr(importlib.import_module(module), func)(args)
    raise UsageError(f"a command is required: {', '.join([*local, *LAZY_COMMANDS])}")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``rcbf`` console script; returns the exit status."""
    try:
        args = build_parser().parse_args(argv)
        return _dispatch(args)
    except (UsageError, ConfigError) as ex:
        print(f"rcbf: error: {ex}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("rcbf: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as ex:  # a file could not be read or written mid-run (the inputs were checked up front)
        print(f"rcbf: error: {ex}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())

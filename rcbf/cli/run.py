"""``rcbf run``: one closed-loop run; its metrics, trace, recording, and warnings when it cannot be trusted."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from typing import TYPE_CHECKING

from rcbf.cli import args as cli_args
from rcbf.cli.common import (
    DeferredInterrupt,
    UsageError,
    check_no_alias,
    check_output_path,
    check_rerun_path,
    exit_status_of,
    interrupted_by,
    jsonable,
    progress_bar,
    stdout_to_stderr,
    user_code_file,
    warn,
    warn_amplifier,
)

if TYPE_CHECKING:
    from rcbf.builder import RunSpec
    from rcbf.cli.recorder import BackgroundRecording
    from rcbf.core.trajectory import Trajectory

EXIT_RUN_FAILED = 1
# Runs of at least this many steps show a progress bar on a terminal (20000 steps: 100 s simulated at 5 ms).
PROGRESS_MIN_STEPS = 20000
# Memory a run holds per control step (its arrays, 24 columns of 8 bytes, plus the lists of the chunk in
# progress and the concatenation at the end; measured about 380 B/step on a 2e5-step run), and the share of
# the machine's available memory a run may take before it is refused.
BYTES_PER_STEP = 400
MEMORY_SHARE = 0.8
LONG_RUN_S = 600.0  # warn before a run estimated (from its backend's measured speed) to take longer than this


def add_parser(sub) -> None:
    run = sub.add_parser("run", help="one closed-loop run", description="One closed-loop run: a controller (the "
                         "paper's or yours), an optional safety filter, a backend, effects; metrics on stdout.")
    cli_args.add_run_choice(run)
    cli_args.add_scenario(run)
    cli_args.add_plant_and_gains(run)
    cli_args.add_safety(run)
    cli_args.add_physics(run)
    out = run.add_argument_group("outputs")
    out.add_argument("--trace", help="write the per-step trace to FILE.csv")
    out.add_argument("--json", action="store_true", help="print the metrics and settings as one JSON object")
    out.add_argument("--rerun", help="save a Rerun recording to FILE.rrd")
    out.add_argument("--spawn", action="store_true", help="open the Rerun viewer on the run")


def _check_size(spec: RunSpec, dt_check: bool = True) -> None:
    """Refuse a run whose arrays would not fit in memory; warn before a very long one."""
    from rcbf.cli.common import available_memory_bytes

    n = spec.scenario.n_steps
    need = n * BYTES_PER_STEP
    have = available_memory_bytes()
    if have is not None and need > MEMORY_SHARE * have:
        raise UsageError(f"--duration {spec.scenario.duration_s:g} s is {n:.3g} control steps, about "
                         f"{need / 2**30:.1f} GiB in memory; {have / 2**30:.1f} GiB are available (shorten "
                         "--duration, or raise --ts)")
    from rcbf.backends import backend_type
    from rcbf.robustness.spread import estimated_wall_s

    # a step the backend refuses is its one-line error, not a time estimate first
    backend_type(spec.backend).check_request(spec.backend_request())
    wall = estimated_wall_s(spec, dt_check)
    if wall > LONG_RUN_S:
        warn(f"this run is estimated at {wall / 60:.0f} min; Ctrl-C stops it and keeps what was computed")


def cmd_run(args: argparse.Namespace) -> int:
    spec = cli_args.spec_from_args(args)
    _check_size(spec, getattr(args, "dt_check", True))
    check_output_path("--trace", args.trace)
    check_rerun_path(args.rerun)
    check_no_alias({"--trace": args.trace, "--rerun": args.rerun},
                   {"--controller": user_code_file(args.controller), "--filter": user_code_file(args.filter),
                    "--reference-file": args.reference_file or None, "--model": args.model})
    if args.spawn:
        from rcbf.views.recording import check_viewer

        try:
            check_viewer()
        except (FileNotFoundError, RuntimeError) as ex:
            raise UsageError(f"--spawn: {ex}") from None
    # A single run logs at the root: /signals, /cbf, /servo. The recorder starts before the run is built, so
    # that it imports Rerun and opens the file meanwhile.
    from rcbf.cli.recorder import BackgroundRecording

    with BackgroundRecording(args.rerun, [""]) if args.rerun else contextlib.nullcontext() as recorder:
        return _run_and_report(args, spec, recorder)


def _who(spec: RunSpec, part: str) -> str:
    """``--controller NAME`` or ``--filter NAME``: whose code a run error came from."""
    return f"--filter {spec.filter_name}" if part == "filter" else f"--controller {spec.controller_name}"


def _label(spec: RunSpec) -> str:
    return f"{spec.label} on {spec.backend}"


def _run_and_report(args: argparse.Namespace, spec: RunSpec, recorder: BackgroundRecording | None) -> int:
    """The body of ``rcbf run`` once its inputs are checked; ``recorder`` (if any) is given the run."""
    from rcbf.builder import build
    from rcbf.core.loop import RunError
    from rcbf.views.trace import TraceWriter

    with stdout_to_stderr():  # user code's prints (at import or in a step) must not corrupt --json
        run = build(spec)
    n = spec.scenario.n_steps
    progress, bar = progress_bar(n, _label(spec), enabled=n >= PROGRESS_MIN_STEPS)
    failure: RunError | None = None
    with contextlib.ExitStack() as stack:
        trace = stack.enter_context(TraceWriter(args.trace)) if args.trace else None

        trace_error: list[OSError] = []

        def write_chunk(arrays) -> None:  # the trace goes out as the run goes on; Ctrl-C waits for each chunk
            if trace_error:
                return
            try:
                with DeferredInterrupt():
                    trace.write(arrays)
            except OSError as ex:  # e.g. a full disk: the run goes on, the trace is dropped and said so
                trace_error.append(ex)

        try:
            with stdout_to_stderr():
                traj = run.simulate(progress, on_chunk=write_chunk if trace is not None else None)
        except RunError as ex:
            if ex.step == 0 and "not a number" in str(ex):
                # The controller or filter returns something that is not a voltage: bad input, nothing computed.
                raise UsageError(f"{_who(spec, ex.part)}: {str(ex).split(': ', 2)[-1]}") from None
            failure, traj = ex, ex.trajectory
        finally:
            bar.close()
        if trace_error:
            trace.abort()
            stack.pop_all()
        with DeferredInterrupt() as late:  # a Ctrl-C now must not cost the outputs of the run
            status = _report(args, spec, traj, recorder, failure, stack)
        if trace_error:
            print(f"rcbf: error: --trace {args.trace}: could not be written ({trace_error[0].strerror}); "
                  "nothing was left there", file=sys.stderr)
            status = status or EXIT_RUN_FAILED
    if late.pending is not None and status == 0:
        return late.status
    return status


def _report(args, spec: RunSpec, traj: Trajectory, recorder, failure, stack: contextlib.ExitStack) -> int:
    from rcbf.cli.recorder import RecordingError
    from rcbf.core.metrics import compute_metrics, timing_metrics

    trace_failed = None
    try:
        stack.close()  # the trace is complete: put it in place before anything else can fail
    except OSError as ex:  # e.g. the disk filled at the last write: the metrics are still reported
        trace_failed = ex
    metrics = compute_metrics(traj)
    metrics["interrupted"] = traj.stop_reason == "interrupted"
    if metrics["interrupted"]:
        metrics["interrupted_by"] = interrupted_by()
    spread = None
    if spec.finer(2) is not None and getattr(args, "dt_check", True) and failure is None \
            and not metrics["interrupted"]:
        from rcbf.robustness.spread import numerical_spread

        with stdout_to_stderr():
            spread = numerical_spread(spec, traj)
        metrics["numerical_spread"] = spread
    if args.json:
        out = {**metrics, "settings": spec.settings(), "timing": timing_metrics(traj)}
        if failure is not None:
            out["error"] = str(failure)
        print(json.dumps(jsonable(out)), flush=True)
    else:
        _print_metrics(metrics)
    _warnings(spec, traj, metrics)
    if spread is not None and not spread["within_tolerance"]:
        from rcbf.backends import backend_type
        from rcbf.robustness.spread import describe_spread

        why = backend_type(spec.backend).note(spec.backend_request())
        warn(describe_spread(spread) + (f"; {why}" if why else ""))
    status = 0
    if trace_failed is not None:
        print(f"rcbf: error: --trace {args.trace}: could not be written ({trace_failed.strerror or trace_failed}); "
              "nothing was left there", file=sys.stderr)
        status = EXIT_RUN_FAILED
    if failure is not None:
        kept = f"the {traj.n_steps} steps before it are kept" if traj.n_steps else "no step was run"
        print(f"rcbf: error: {_who(spec, failure.part)} failed {failure}; {kept}", file=sys.stderr)
        status = EXIT_RUN_FAILED
    runs = [("", traj)]
    if recorder is not None:  # after the metrics, which are out even if the recording fails
        try:
            recorder.finish(runs)
        except RecordingError as ex:
            print(f"rcbf: error: --rerun {args.rerun}: {ex}", file=sys.stderr)
            return EXIT_RUN_FAILED
    if args.spawn:  # last: the run's files and metrics are out even if the viewer fails
        from rcbf.views import recording

        try:
            recording.spawn_viewer(runs)
        except RuntimeError as ex:
            print(f"rcbf: error: --spawn: the Rerun viewer did not take the run: {str(ex).splitlines()[0]}",
                  file=sys.stderr)
            return EXIT_RUN_FAILED
    if traj.stop_reason == "interrupted":
        print(f"rcbf: interrupted after {traj.n_steps} of {traj.n_planned} steps ({interrupted_by()}); what was "
              "computed is kept", file=sys.stderr)
        return exit_status_of()
    if traj.stop_reason.startswith("unstable"):
        print("rcbf: error: the physics became unstable; this run cannot be trusted", file=sys.stderr)
        return EXIT_RUN_FAILED
    if traj.stop_reason.startswith("non-finite"):
        print(f"rcbf: error: {traj.stop_reason}; this run cannot be trusted (every safety figure counts that step "
              "as outside)", file=sys.stderr)
        return EXIT_RUN_FAILED
    return status


def idle_remedies(spec: RunSpec) -> list[str]:
    """One line for each remedy of ``spec`` that has nothing to act on (it ran, and changed nothing)."""
    from rcbf.parts.effects import build_effects
    from rcbf.parts.remedies import parse_remedy

    remedies = parse_remedy(spec.remedy)
    if not remedies:
        return []
    fx = build_effects(spec.effects, spec.backend, seed=spec.seed, plant=spec.plant, ts=spec.scenario.ts)
    own = ""
    if spec.backend == "mujoco" and not fx.delay_samples:
        from rcbf.backends.mujoco.config import model_drive  # None for the shipped model, which has no delay

        drive = model_drive(spec.backend_options.get("model_path"))
        delay_s = drive.input_delay_s if drive is not None else 0.0
        if delay_s > 0:
            own = (f"; the model's own input delay ({delay_s * 1e3:.4g} ms, its motor's MJCF delay) is applied "
                   "inside the backend, where no remedy sees it: give it as --effect delay_samples=N instead")
    out = []
    for remedy in remedies:
        reason = remedy.idle_reason(fx)
        if reason:
            out.append(f"--remedy {remedy.name} changed nothing: {reason}{own}")
    return out


def _warnings(spec: RunSpec, traj: Trajectory, metrics: dict) -> None:
    """Say loudly what makes a run untrustworthy or unlike the hardware."""
    if traj.stop_reason and traj.stop_reason not in ("interrupted", "error") \
            and not traj.stop_reason.startswith("non-finite"):
        warn(f"the run stopped early ({traj.stop_reason}) at step {traj.n_steps} of {traj.n_planned} "
             f"(t = {traj.n_steps * traj.ts:g} s); its metrics cover only the steps simulated")
    if metrics.get("qp_fallback"):
        warn(f"the safety filter's QP failed its check at {metrics['qp_fallback']} of {metrics['qp_solves']} "
             "steps; the closed-form projection was applied there (see qp_status in the trace)")
    if metrics.get("qp_infeasible"):
        warn(f"the safety constraints could not all hold at {metrics['qp_infeasible']} steps "
             "(qp_infeasible): the filter's guarantee does not cover this run")
    warn_amplifier(metrics.get("peak_u_V"))
    for text in idle_remedies(spec):
        warn(text)
    if metrics.get("rms_ess_note"):
        warn(f"rms_ess_deg is null: {metrics['rms_ess_note']}")


def _print_metrics(metrics: dict) -> None:
    for key, value in metrics.items():
        if key == "rms_ess_note" and not value:
            continue
        if isinstance(value, dict):  # numerical_spread: its largest difference and tolerance
            print(f"{key:>26}: {value['max_rad']:.3g} rad (tolerance {value['tolerance_rad']:.3g}; physics dt "
                  f"{value['physics_dt_s']:.3g} s against {value['check_dt_s']:.3g} s)")
        elif isinstance(value, float):
            print(f"{key:>26}: {value:.6g}")
        else:
            print(f"{key:>26}: {value}")

"""``rcbf calibrate``: fit the MJCF's physical parameters to measured runs (mujoco.sysid); write the twin."""

from __future__ import annotations

import argparse
import json
import math
import sys

from rcbf.cli.common import finite_float, prepare_output, warn, whole_number
from rcbf.core.config import ConfigError

EXIT_FIT_FAILED = 1


def _pairs(flag: str, items: list[str], parse) -> dict:
    out = {}
    for text in items:
        if "=" not in text:
            raise ConfigError(f"{flag} must be NAME=VALUE (got {text!r})")
        name, raw = (p.strip() for p in text.split("=", 1))
        try:
            out[name] = parse(raw)
        except ValueError:
            raise ConfigError(f"{flag} {name}: not a number or LO:HI pair ({raw!r})") from None
    return out


def _bound(raw: str) -> tuple[float, float]:
    lo, hi = raw.split(":")
    lo_v, hi_v = float(lo), float(hi)
    if not (math.isfinite(lo_v) and math.isfinite(hi_v)):
        raise ValueError(raw)
    return lo_v, hi_v


def _number(raw: str) -> float:
    v = float(raw)
    if math.isnan(v):
        raise ValueError(raw)
    return v


def add_parser(sub) -> None:
    from rcbf.calibration.params import PARAMS

    p = sub.add_parser(
        "calibrate", help="fit the MJCF's parameters to measured runs; write a calibrated model",
        description="Replay the measured voltages through the MJCF in 1 s segments and fit the chosen physical "
        "parameters (mujoco.sysid least squares) to the measured angle. Reports values with 95 %% intervals, "
        "what the data cannot tell apart, the residual, and (--validate) held-out RMS of the calibrated vs the "
        "start model. Parameters: " + ", ".join(f"{n} ({q.unit}: {q.doc})" for n, q in PARAMS.items()))
    p.add_argument("files", nargs="+", metavar="FILE.csv", help="measured runs (t,u,theta or t,u,counts)")
    p.add_argument("--fit", required=True, help="comma-separated parameter names to fit")
    p.add_argument("--out", required=True, help="the calibrated MJCF to write")
    p.add_argument("--model", default=None, help="the start MJCF (default: the shipped SRV02)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="set a parameter you know (not fitted), e.g. J_load of your load")
    p.add_argument("--start", action="append", default=[], metavar="NAME=VALUE", help="start of a fitted one")
    p.add_argument("--bound", action="append", default=[], metavar="NAME=LO:HI", help="bounds of a fitted one")
    p.add_argument("--validate", action="append", default=[], metavar="FILE.csv", help="held-out measured run")
    p.add_argument("--counts-per-rev", type=whole_number("--counts-per-rev", 1), default=4096,
                   help="encoder counts per turn for a counts column")
    p.add_argument("--noise-rad", type=finite_float("--noise-rad"), default=0.0,
                   help="known sensor noise RMS beyond quantisation, rad (for the noise-floor test)")
    p.add_argument("--segment", type=finite_float("--segment"), default=1.0, help="replay segment length, s")
    p.add_argument("--physics-dt", type=finite_float("--physics-dt"), default=None,
                   help="replay physics step, s (default 1 ms rigid, 0.2 ms with gear play, with a compliant mesh "
                   "the step that resolves its mode, at most 1 ms)")
    p.add_argument("--max-iters", type=whole_number("--max-iters", 1), default=30, help="optimiser iterations")
    p.add_argument("--json", default=None, help="fit JSON (default: OUT with .json)")
    p.add_argument("--plots", default=None, help="plot PNG (default: OUT with .png; '' for none)")
    p.add_argument("--report", default=None, help="sysid HTML report folder (default: OUT with -report; '' none)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def cmd_calibrate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rcbf.backends.mujoco.srv02 import MODEL_PATH
    from rcbf.calibration.calibrate import FitSettings, calibrate, replay_rms
    from rcbf.calibration.measured import read_measured
    from rcbf.calibration.params import write_model
    from rcbf.calibration.report import plot_fit, write_html_report
    from rcbf.views.files import atomic_path

    model = args.model or str(MODEL_PATH)
    out = Path(args.out)
    json_path = args.json if args.json is not None else str(out.with_suffix(".json"))
    plots = args.plots if args.plots is not None else str(out.with_suffix(".png"))
    report = args.report if args.report is not None else str(out.with_name(out.stem + "-report"))
    for flag, path in (("--out", str(out)), ("--json", json_path), ("--plots", plots or None)):
        prepare_output(flag, path)
    settings = FitSettings(
        fit=tuple(n.strip() for n in args.fit.split(",") if n.strip()), start=_pairs("--start", args.start, _number),
        fixed=_pairs("--set", args.set, _number), bounds=_pairs("--bound", args.bound, _bound),
        physics_dt_s=args.physics_dt, segment_s=args.segment, max_iters=args.max_iters, noise_rad=args.noise_rad)
    runs = [read_measured(f, args.counts_per_rev) for f in args.files]
    held = [read_measured(f, args.counts_per_rev) for f in args.validate]
    def say(text: str) -> None:  # every message of the fit starts with "calibrate: "
        if not args.quiet:
            print(f"rcbf: {text}", file=sys.stderr, flush=True)

    result, replay = calibrate(runs, model, settings, say)
    try:
        fitted = {n: result.values[n] for n in result.names}
        values = {**settings.fixed, **fitted}
        # Outputs written only after the fit: a failure above leaves nothing behind.
        write_model(out, model, values)
        summary = result.to_dict()
        summary["start_model"], summary["model"], summary["set"] = model, str(out), dict(settings.fixed)
        if held:
            say("calibrate: validating on held-out runs")
            rms_cal, rp_cal = replay_rms(held, str(out))
            rms_ship, rp_ship = replay_rms(held, model)
            summary["validation"] = {"files": args.validate, "rms_rad_calibrated": rms_cal,
                                     "rms_rad_start_model": rms_ship, "ratio": rms_ship / rms_cal}
            rp_cal.close()
            rp_ship.close()
        if plots:
            plot_fit(replay, result, plots)
            summary["plots"] = plots
        if report:
            summary["report"] = write_html_report(replay, result, report)
        with atomic_path(json_path) as tmp, open(tmp, "w") as f:
            json.dump(summary, f, indent=2)
    finally:
        replay.close()
    print(format_table(result, summary))
    for line in result.warnings():
        warn(line)
    bad = result.at_bound or not result.converged
    return EXIT_FIT_FAILED if bad else 0


def format_table(result, summary: dict) -> str:
    from rcbf.calibration.params import PARAMS

    rows = [f"{'parameter':<16}{'value':>13}{'95 % interval':>28}  {'start':>11}  unit"]
    for n in result.names:
        v, h = result.values[n], result.half_width[n]
        rows.append(f"{n:<16}{v:>13.5g}  [{v - h:>11.5g}, {v + h:>11.5g}]  {result.initial[n]:>11.5g}  "
                    f"{PARAMS[n].unit}")
    rows.append(f"residual RMS {result.rms_rad:.3g} rad ({100 * result.rms_rel:.2f} % of the motion; start model "
                f"{result.rms_start_rad:.3g} rad); measurement floor {result.noise_floor_rad:.3g} rad; "
                f"{'structured' if result.structured else 'noise-like'}; {result.iterations} iterations in "
                f"{result.fit_time_s:.0f} s")
    if "validation" in summary:
        v = summary["validation"]
        rows.append(f"held-out RMS: calibrated {v['rms_rad_calibrated']:.3g} rad, start model "
                    f"{v['rms_rad_start_model']:.3g} rad ({v['ratio']:.1f}x smaller)")
    rows.append(f"wrote {summary['model']}")
    return "\n".join(rows)

"""Print the remedies table (max violation rad over continuous time / RMS-ESS deg) from a remedies CSV.

A case that does not converge in the physics step (gear play, stick-slip) was run as an ensemble: its cell is
``k/n: min–max / median``, k of the n members outside the safe set, the range of their violations and the
median RMS-ESS.

Run: .venv/bin/python bench/remedies_table.py bench/results/remedies.csv
"""

from __future__ import annotations

import csv
import math
import sys

from rcbf.parts.effects import EFFECTS, parse_effect

COLUMNS = ("none", "predictive", "rc-freeze", "margin", "predictive+margin", "predictive+delay-rc+margin",
           "sampled-cbf", "sampled-cbf D", "sampled-cbf D+predictive+delay-rc", "sampled-cbf D+margin", "flex-cbf")


def label_and_column(row: dict) -> tuple[str, str]:
    """The row's controller as the paper names it (rc-cbf, pd-cbf) and its column (remedy, or filter+remedy)."""
    controller, flt, remedy = row["controller"], row.get("filter", ""), row["remedy"]
    if flt in ("", "cbf"):
        return (controller if controller.endswith("cbf") else f"{controller}-cbf"), remedy
    told = row.get("disturbance_bound", "") not in ("", "0", "0.0")
    name = f"{flt} D" if told else flt
    column = name if remedy == "none" else f"{name}+{remedy}"
    return f"{controller}-cbf", column


def effects_of(row: dict) -> str:
    """The row's non-neutral effects as NAME=VALUE, in registry order."""
    out = []
    for name, spec in EFFECTS.items():
        raw = row[name]
        try:
            value = parse_effect(f"{name}={raw}")[1]
        except Exception:  # noqa: BLE001 - a column the registry cannot parse is shown as is
            value = raw
        if value != spec.neutral:
            out.append(f"{name}={raw}")
    return ", ".join(out) or "nominal"


def _number(text: str | None) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def _short(v: float) -> str:
    return "0" if v == 0 else f"{v:.2g}"


def cell(row: dict | None) -> str:
    """``violation / RMS-ESS`` of a single run; of an ensemble (a case that does not converge in the physics
    step), ``k/n: min–max / median RMS-ESS``: k of its n members leave the safe set, the violation's range."""
    if row is None:
        return ""
    members = _number(row.get("ensemble_members"))
    if members > 0:
        out = int(_number(row.get("ensemble_outside")) or 0)
        lo, hi = _number(row.get("max_violation_rad_min")), _number(row.get("max_violation_rad_max"))
        rms = _number(row.get("rms_ess_deg_median"))
        viol = f"{out}/{int(members)}" + (f": {_short(lo)}–{_short(hi)}" if out else "")
    else:
        viol, rms = _short(_number(row["max_violation_rad"])), _number(row["rms_ess_deg"])
    return f"{viol} / {'–' if math.isnan(rms) else f'{rms:.3g}'}"


def main(path: str) -> None:
    table: dict[tuple[str, str], dict[str, dict]] = {}
    for row in csv.DictReader(open(path)):
        label, column = label_and_column(row)
        table.setdefault((label, effects_of(row)), {})[column] = row
    print("| controller | effects | " + " | ".join(COLUMNS) + " |")
    print("|---" * (2 + len(COLUMNS)) + "|")
    for (controller, fx), rows in sorted(table.items(), key=lambda kv: (kv[0][0] != "rc-cbf", kv[0][1])):
        cells = []
        for c in COLUMNS:
            row = rows.get(c)
            if row is None and "delay-rc" in c and "delay_samples" not in fx:
                # Without a delay, delay-rc (and predictive) change nothing: the run is the one without them.
                row = rows.get(c.replace("+delay-rc", "").replace("delay-rc+", ""))
                if row is None and c.startswith("sampled-cbf"):
                    row = rows.get(c.split("+")[0])
            cells.append(cell(row))
        print(f"| {controller} | {fx} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "bench/results/remedies.csv")

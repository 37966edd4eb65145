"""Terminal tables for one result record and for a comparison (views of records)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from tabulate import tabulate

from benchmark.compare import Difference
from benchmark.leaderboard import set_title
from benchmark.metrics import ECE, METRICS
from benchmark.results import evaluation_sets


def _interval(value: float | None, ci: Sequence[float | None], decimals: int) -> str:
    if value is None:
        return "—"
    text = f"{value:.{decimals}f}"
    if ci and None not in ci:
        text += f" [{ci[0]:.{decimals}f}, {ci[1]:.{decimals}f}]"
    return text


def run_table(record: Mapping[str, Any], *, intervals: bool = True) -> str:
    """Metrics as rows, every evaluation set of the record (Full, Motion changes, then the
    others by name) at each horizon as columns; an empty set shows "—"; multimodal records
    add a line with the ECE of the mode weights per set."""
    evaluations = record["evaluations"]
    sets = evaluation_sets(record)
    names = [m for m in METRICS if m in evaluations["full"]["metrics"]]
    horizons = list(evaluations["full"]["metrics"][names[0]])
    header = ["metric"] + [f"{set_title(s)} {float(h):g} s" for s in sets for h in horizons]
    rows = []
    for name in names:
        decimals = METRICS[name].decimals + 1
        row = [name]
        for subset in sets:
            block = evaluations[subset]
            for h in horizons:
                value = block["metrics"].get(name, {}).get(h)
                ci = block["ci95"].get(name, {}).get(h, []) if intervals else []
                row.append(_interval(value, ci, decimals))
        rows.append(row)
    counts = ", ".join(f"{set_title(s)} n = {evaluations[s]['n']}" for s in sets)
    p, d = record["predictor"], record["dataset"]
    title = (f"{p['name']} ({p['distribution']} {p['version']}) on {d['name']} "
             f"[{d['fingerprint'][:12]}]; {counts}")
    note = "values with 95 % bootstrap intervals; metres, NLL in nats" if intervals else ""
    table = tabulate(rows, header, disable_numparse=True)
    return "\n".join(x for x in (title, table, _calibration_line(record), note) if x)


def _calibration_line(record: Mapping[str, Any]) -> str:
    """"ECE of the mode weights at 3 s: Full 0.031, …" ("" when no set has calibration)."""
    blocks = {s: record["evaluations"][s].get("calibration") for s in evaluation_sets(record)}
    horizons = {b["horizon"] for b in blocks.values() if b}
    if not horizons:
        return ""
    shown = ", ".join(
        f"{set_title(s)} {_interval(b['ece'] if b else None, [], ECE.decimals)}"
        for s, b in blocks.items()
    )
    at = " and ".join(f"{float(h):g} s" for h in sorted(horizons, key=float))
    return f"ECE of the mode weights at {at}: {shown}"


def compare_table(differences: Sequence[Difference], a: str, b: str) -> str:
    rows = [[d.metric, f"{float(d.horizon):g} s", f"{d.value_a:.3f}", f"{d.value_b:.3f}",
             f"{d.difference:+.3f}", f"[{d.ci95[0]:+.3f}, {d.ci95[1]:+.3f}]",
             d.verdict(a, b)] for d in differences]
    header = ["metric", "horizon", a, b, f"{a} − {b}", "95 % CI", "verdict"]
    return tabulate(rows, header, disable_numparse=True)

"""Terminal tables for one result record and for a comparison (views of records)."""

from __future__ import annotations

from collections.abc import Sequence

from tabulate import tabulate

from benchmark.compare import Difference
from benchmark.data.sets import set_title
from benchmark.metrics import ECE, METRICS, shown_number
from benchmark.results import Estimate, Record


def _estimate(estimate: Estimate | None, decimals: int, intervals: bool) -> str:
    if estimate is None or estimate.value is None:
        return "—"
    text = shown_number(estimate.value, decimals)
    lo, hi = estimate.ci95
    if intervals and lo is not None and hi is not None:
        text += f" [{lo:.{decimals}f}, {hi:.{decimals}f}]"
    return text


def _k(modes: int | None) -> str:
    """"K = 5": the number of modes a table's best-of-K values rest on ("K = ?" unknown)."""
    return f"K = {'?' if modes is None else modes}"


def run_table(record: Record, *, intervals: bool = True) -> str:
    """Metrics as rows, every evaluation set of the record (Full, Motion changes, then the
    others by name) at each horizon as columns; an empty set shows "—"; multimodal records
    add a line with the ECE of the mode weights per set. The title states the predictor's
    number of modes K, on which minADE, minFDE, brier-minFDE and MR depend."""
    names = [m for m in METRICS if m in record.full.metrics]
    horizons = record.full.horizons
    header = ["metric"] + [f"{set_title(s)} {float(h):g} s" for s in record.sets
                           for h in horizons]
    rows = []
    for name in names:
        decimals = METRICS[name].decimals + 1
        row = [name]
        for evaluation in record.evaluations.values():
            for h in horizons:
                row.append(_estimate(evaluation.metrics.get(name, {}).get(h), decimals,
                                     intervals))
        rows.append(row)
    counts = ", ".join(f"{set_title(s)} n = {e.n}" for s, e in record.evaluations.items())
    p, d = record.predictor, record.dataset
    title = (f"{p.name} ({p.distribution} {p.version}, {_k(p.modes)}) on {d.name} "
             f"[{d.fingerprint[:12]}]; {counts}")
    note = ("values with 95 % bootstrap intervals; metres, NLL in nats, MR a fraction of "
            "instances" if intervals else "")
    table = tabulate(rows, header, disable_numparse=True)
    return "\n".join(x for x in (title, table, _calibration_line(record), note) if x)


def _calibration_line(record: Record) -> str:
    """"ECE of the mode weights at 3 s: Full 0.031, …" ("" when no set has calibration)."""
    blocks = {s: e.calibration for s, e in record.evaluations.items()}
    horizons = {b.horizon for b in blocks.values() if b}
    if not horizons:
        return ""
    shown = ", ".join(f"{set_title(s)} {shown_number(b.ece if b else None, ECE.decimals)}"
                      for s, b in blocks.items())
    at = " and ".join(f"{float(h):g} s" for h in sorted(horizons, key=float))
    return f"ECE of the mode weights at {at}: {shown}"


def compare_table(differences: Sequence[Difference], a: str, b: str,
                  modes: tuple[int | None, int | None] = (None, None)) -> str:
    """One row per cell: set, metric, horizon, both values, A − B with its interval, the
    Holm-adjusted p-value, the verdict, and the instances and pedestrians it rests on.
    Values show one decimal more than the leaderboard (:attr:`MetricInfo.decimals` + 1, as
    the run table); the two value columns are headed by each side's K (``modes``)."""
    rows = []
    for d in differences:
        dec = METRICS[d.metric].decimals + 1
        rows.append([d.subset, d.metric, f"{float(d.horizon):g} s", f"{d.value_a:.{dec}f}",
                     f"{d.value_b:.{dec}f}", f"{d.difference:+.{dec}f}",
                     f"[{d.ci95[0]:+.{dec}f}, {d.ci95[1]:+.{dec}f}]", _p(d.p_holm),
                     d.verdict(a, b), f"{d.n} / {d.pedestrians}"])
    header = ["set", "metric", "horizon", f"{a} ({_k(modes[0])})", f"{b} ({_k(modes[1])})",
              f"{a} − {b}", "95 % CI", "p (Holm)", "verdict", "n / pedestrians"]
    return tabulate(rows, header, disable_numparse=True)


def _p(p: float) -> str:
    return "< 1e-6" if p < 1e-6 else f"{p:.2g}"

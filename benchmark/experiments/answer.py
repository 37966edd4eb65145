"""The answer of the leak experiment: one value matrix of the appearance advantage, written
as Markdown and LaTeX, and one figure.

Every number is a paired difference *P − dipa* from :func:`benchmark.compare.compare` over
the variant's stored per-instance values (two-level paired bootstrap over the seeds and the
pedestrians, 2000 resamples, 95 % interval), on ``initiation`` and ``motion_changes``, for
predRMS and NLL at each horizon; negative = P better. Rows: evaluation set, anchor,
smoothing level; beside them the leak the variant's anchor shows a model (median and 90th
percentile, seconds; :mod:`benchmark.experiments.leak_measure`).

With several training seeds, a cell is the mean of the seeds' differences, the interval
over seeds and pedestrians, and the range (min…max) of the seeds' differences.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from benchmark import compare
from benchmark.data.sets import INITIATION, MOTION_CHANGES
from benchmark.experiments.leak_measure import TRAJECTORY_OF_ANCHOR
from benchmark.experiments.leak_plan import BASELINE, LeakPlan, Variant
from benchmark.fileio import write_json_atomic, write_text_atomic
from benchmark.metrics import METRICS
from benchmark.results import horizon_key

SETS = (INITIATION, MOTION_CHANGES)
METRIC_NAMES = ("predRMS", "NLL")
#: Digits of a difference: the table's for NLL (0.01 nat), one more for predRMS (millimetres,
#: the digits of the run report's intervals).
DIFFERENCE_DECIMALS = {"predRMS": METRICS["predRMS"].decimals + 1, "NLL": METRICS["NLL"].decimals}
MARKDOWN, LATEX, FIGURE, JSON = "LEAK.md", "leak.tex", "leak.png", "answer.json"


@dataclass(frozen=True)
class Cell:
    """One paired difference: mean over seeds, its interval over seeds and pedestrians, the
    seeds' range (None with one seed), n."""

    difference: float
    ci95: tuple[float, float]
    seed_range: tuple[float, float] | None
    n: int

    def as_json(self) -> dict[str, Any]:
        return {"difference": self.difference, "ci95": list(self.ci95), "n": self.n,
                "seed_range": None if self.seed_range is None else list(self.seed_range)}


@dataclass(frozen=True)
class Row:
    predictor: str
    subset: str
    variant: Variant
    leak: dict[str, float] | None  # median_s, p90_s of the anchor's trajectory
    cells: dict[tuple[str, str], Cell | None]  # (metric, horizon key) -> cell (None: n = 0)


def _horizons(plan: LeakPlan) -> tuple[str, ...]:
    from benchmark.data.format import open_dataset

    dataset = open_dataset(plan.dataset_path(plan.variants[0]))
    return tuple(horizon_key(h) for h in dataset.horizons_s)


def _group(plan: LeakPlan, variant: Variant, predictor: str) -> compare.RunGroup:
    """Every seed's record of ``predictor`` on ``variant`` as one run group (the experiment
    keeps each seed's records in a folder of its own)."""
    parts = [compare.load_group(plan.results_dir(seed), variant.name, predictor)
             for seed in range(plan.seeds)]
    if not parts[0].trains:  # one record stands for every seed
        return parts[0]
    return compare.RunGroup(predictor, *(tuple(x for part in parts for x in getattr(part, f))
                                         for f in ("seeds", "records", "tables", "paths")))


def _differences(plan: LeakPlan, variant: Variant, predictor: str, subset: str
                 ) -> dict[tuple[str, str], Cell | None] | None:
    """Cells of one row; None when the variant's dataset has no such evaluation set."""
    a, b = _group(plan, variant, predictor), _group(plan, variant, BASELINE)
    if subset not in a.sets or subset not in b.sets:
        return None
    if not a.record.evaluations[subset].n:
        return {}
    # All shared metrics, then ours: a unimodal side has RMS for predRMS and no NLL.
    found = [d for d in compare.compare(a, b, subsets=[subset]) if d.metric in METRIC_NAMES]
    cells: dict[tuple[str, str], Cell | None] = {}
    for d in found:
        spread = None
        if len(a.seeds) > 1 and len(a.seeds) == len(b.seeds):
            per_seed = [compare.group_value(replace(a, records=(ra,), tables=(ta,)), subset,
                                            d.metric_a, d.horizon)
                        - compare.group_value(replace(b, records=(rb,), tables=(tb,)), subset,
                                              d.metric_b, d.horizon)
                        for ra, ta, rb, tb in zip(a.records, a.tables, b.records, b.tables,
                                                  strict=True)]
            spread = (min(per_seed), max(per_seed))
        cells[(d.metric, d.horizon)] = Cell(d.difference, d.ci95, spread, d.n)
    return cells


def rows(plan: LeakPlan) -> list[Row]:
    """Every row of the answer, by predictor, evaluation set, anchor and smoothing."""
    leaks = _read_json(plan.out / "leak.json")
    out = []
    for predictor in (p for p in plan.predictors if p != BASELINE):
        for subset in SETS:
            for anchor in plan.anchors:
                for variant in (v for v in plan.variants if v.anchor == anchor):
                    cells = _differences(plan, variant, predictor, subset)
                    if cells is None:
                        continue
                    level = leaks.get(f"s{variant.smoothing_s:g}") \
                        if variant.smoothing_s is not None else None
                    leak = level[TRAJECTORY_OF_ANCHOR[anchor]] if level else None
                    out.append(Row(predictor, subset, variant, leak, cells))
    return out


def _read_json(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text("utf-8")) if path.is_file() else {}


# --- the value matrix and its two writers -------------------------------------------------


def _fmt(value: float, metric: str) -> str:
    return f"{value:+.{DIFFERENCE_DECIMALS[metric]}f}".replace("-", "−")


def _cell_text(cell: Cell | None, metric: str) -> str:
    if cell is None:
        return "—"
    text = f"{_fmt(cell.difference, metric)} [{_fmt(cell.ci95[0], metric)}, " \
           f"{_fmt(cell.ci95[1], metric)}]"
    if cell.seed_range is not None:
        text += f" seeds {_fmt(cell.seed_range[0], metric)}…{_fmt(cell.seed_range[1], metric)}"
    return text


def _smoothing_text(variant: Variant) -> str:
    return "as annotated" if variant.smoothing_s is None else f"{variant.smoothing_s:g}"


def _leak_text(leak: dict[str, float] | None) -> str:
    if leak is None:
        return "—"
    return f"{leak['median_s']:.2f} [{leak['p90_s']:.2f}]"


def matrix(table_rows: Sequence[Row], horizons: Sequence[str]) -> tuple[list[str], list[list[str]]]:
    """(header, rows of cell texts): the one table both writers render."""
    header = ["difference", "set", "anchor", "smoothing (s)", "leak median [p90] (s)", "n"]
    header += [f"{m} {float(h):g} s" for m in METRIC_NAMES for h in horizons]
    body = []
    for row in table_rows:
        n = next((c.n for c in row.cells.values() if c is not None), 0)
        body.append([f"{row.predictor} − {BASELINE}", row.subset, row.variant.anchor,
                     _smoothing_text(row.variant), _leak_text(row.leak), str(n)]
                    + [_cell_text(row.cells.get((m, h)), m) for m in METRIC_NAMES
                       for h in horizons])
    return header, body


def markdown(header: list[str], body: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join("---" if i < 4 else "---:" for i in range(len(header))) + "|"]
    lines += ["| " + " | ".join(cells) + " |" for cells in body]
    return "\n".join(lines) + "\n"


_TEX = {"_": r"\_", "%": r"\%", "&": r"\&", "#": r"\#", "−": "$-$", "…": r"\dots{}",
        "—": "--", "[": "[", "]": "]"}


def _tex(text: str) -> str:
    return "".join(_TEX.get(char, char) for char in text)


def latex(header: list[str], body: list[list[str]]) -> str:
    lines = [r"\begin{table}[t]", r"\centering", r"\scriptsize",
             r"\begin{tabular}{" + "llll" + "r" * (len(header) - 4) + "}", r"\toprule",
             " & ".join(_tex(h) for h in header) + r" \\", r"\midrule"]
    lines += [" & ".join(_tex(c) for c in cells) + r" \\" for cells in body]
    lines += [r"\bottomrule", r"\end{tabular}",
              r"\caption{Appearance advantage (paired difference against dipa, 95\,\% "
              r"interval of a paired bootstrap over training seeds and pedestrians) and the "
              r"annotation leak per variant.}",
              r"\label{tab:pedbench-leak}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def write(plan: LeakPlan) -> Path:
    """Write LEAK.md, leak.tex, leak.png and answer.json into the experiment folder; returns
    the Markdown file."""
    from benchmark.experiments.figure import answer_figure

    horizons = _horizons(plan)
    table_rows = rows(plan)
    header, body = matrix(table_rows, horizons)
    seeds = (f"the mean over {plan.seeds} training seeds, its 95 % interval from a two-level "
             "paired bootstrap (the seeds, then the pedestrians), and the range of the single "
             "seeds' differences" if plan.seeds > 1 else
             "95 % intervals from a paired bootstrap over the pedestrians (one training seed)")
    title = (f"# Leak experiment: appearance advantage against {BASELINE}\n\n"
             f"Paired differences (negative: the appearance model is better): {seeds}; "
             "leak = how long before the true onset the trajectory the anchor shows a model "
             "has moved 0.05 m (seconds).\n\n")
    write_text_atomic(plan.out / MARKDOWN, title + markdown(header, body))
    write_text_atomic(plan.out / LATEX, latex(header, body))
    write_json_atomic(plan.out / JSON, [
        {"predictor": r.predictor, "set": r.subset, "anchor": r.variant.anchor,
         "smoothing_s": r.variant.smoothing_s, "dataset": r.variant.name, "leak": r.leak,
         "differences": {f"{m}/{h}": (None if c is None else c.as_json())
                         for (m, h), c in r.cells.items()}}
        for r in table_rows])
    answer_figure(table_rows, horizons, plan.out / FIGURE)
    return plan.out / MARKDOWN

"""Leaderboard rendering: one value matrix per dataset, two thin writers (Markdown, LaTeX).

The layout is the paper's Table I: metric groups as row blocks (RMS for unimodal predictors;
predRMS, minADE, minFDE, expRMS, NLL for multimodal ones, then the field's brier-minFDE and
MR), one row per predictor's run group (the mean over its training seeds) with its number of
modes K beside its name, so that rows of different K in one block read as such (minFDE and
MR fall as K grows), columns every evaluation set of the records (Full, Motion changes, then
any other by name) at each of the dataset's horizons. A value is in
bold only where it beats every other row of its block and column by a paired two-level
bootstrap verdict (DESIGN §6), Holm-adjusted over every such test of the table; a best value
that no verdict supports is not bold. A last block, ECE, gives the expected calibration
error of the mode weights of multimodal predictors, one value per evaluation set at the
last horizon. Every value is recomputed from the per-instance values (a record whose stored
number disagrees is refused when it is read), and the output is deterministic: groups are
sorted, and nothing time- or machine-dependent is printed.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from benchmark import bootstrap, compare
from benchmark.compare import RunGroup, group_value
from benchmark.data.eth_ucy.folds import DATASET_PREFIX as ETH_UCY_PREFIX
from benchmark.data.eth_ucy.folds import FUTURE_STEPS, HISTORY_STEPS, RATE_HZ
from benchmark.data.eth_ucy.folds import SCENES as ETH_UCY_SCENES
from benchmark.data.sets import FULL, ordered_sets, set_title
from benchmark.errors import ResultError
from benchmark.metrics import (
    CALIBRATION_BINS,
    ECE,
    METRICS,
    TABLE_METRICS,
    MetricInfo,
    mode_calibration,
    shown_number,
)
from benchmark.published import PUBLISHED_ETH_UCY, PublishedEthUcy

#: Row blocks: the metrics of the paper's Table I, then the calibration of the mode weights.
BLOCK_ORDER = (*TABLE_METRICS, ECE.name)


@dataclass(frozen=True)
class Row:
    predictor: str
    values: tuple[float | None, ...]  # one per column
    best: tuple[bool, ...]
    modes: int | None = None  # K of the predictor's forecasts; None: the record does not say


@dataclass(frozen=True)
class Block:
    metric: str
    rows: tuple[Row, ...]
    horizon: str | None = None  # only the columns of this horizon hold values (ECE)


@dataclass(frozen=True)
class DatasetTable:
    dataset: str
    fingerprint: str
    horizons: tuple[str, ...]  # horizon keys, e.g. ("1.0", "2.0", "3.0")
    counts: Mapping[str, int]  # evaluation set -> instances, in table order
    blocks: tuple[Block, ...]
    predictors: tuple[Mapping[str, Any], ...]  # provenance rows
    pedestrians: Mapping[str, int | None] = field(default_factory=dict)  # set -> persons

    @property
    def sets(self) -> tuple[str, ...]:
        return tuple(self.counts)

    @property
    def columns(self) -> tuple[tuple[str, str], ...]:
        return tuple((s, h) for s in self.sets for h in self.horizons)

    @property
    def has_calibration(self) -> bool:
        return any(b.metric == ECE.name for b in self.blocks)


def metric_info(metric: str) -> MetricInfo:
    """Metadata of a row block's metric (the ECE is not a per-instance metric)."""
    return ECE if metric == ECE.name else METRICS[metric]


def group_ece(group: RunGroup, subset: str) -> float | None:
    """Mean over the group's seeds of the ECE recomputed from the stored mode weights (the
    record's own ECE for a record upgraded from a schema that stored no weights)."""
    eces = []
    for record, values in zip(group.records, group.values(subset), strict=True):
        calibration = record.evaluations[subset].calibration
        if calibration is None or len(values.instance_ids) == 0:
            return None
        if values.weights is None:
            eces.append(np.nan if calibration.ece is None else calibration.ece)
            continue
        table = mode_calibration(np.asarray(values.weights, np.float64), values.closest)
        eces.append(table.ece)
    value = float(np.mean(eces))
    return value if np.isfinite(value) else None


def dataset_table(groups: Sequence[RunGroup]) -> DatasetTable:
    """The table of one dataset's run groups: every value is the mean over a group's seeds,
    recomputed from the per-instance values; bold marks what a verdict supports
    (:func:`_supported_best`)."""
    groups = sorted(groups, key=lambda g: g.name)
    first = groups[0].record
    horizons = first.full.horizons
    # Records of one build declare the same sets; a record that lacks one shows "—" there.
    sets = ordered_sets(s for g in groups for s in g.sets)
    columns = [(s, h) for s in sets for h in horizons]
    blocks = []
    for metric in BLOCK_ORDER[:-1]:
        members = [g for g in groups if metric in g.record.full.metrics]
        if members:
            values = [tuple(group_value(g, s, metric, h) if s in g.sets else None
                            for s, h in columns) for g in members]
            blocks.append((metric, members, values, None))
    members = [g for g in groups if g.record.calibrated]
    if members:
        values = [tuple(group_ece(g, s) if s in g.sets and h == horizons[-1] else None
                        for s, h in columns) for g in members]
        blocks.append((ECE.name, members, values, horizons[-1]))
    best = _supported_best(blocks, columns)
    table_blocks = tuple(
        Block(metric, tuple(Row(g.name, vals, tuple(best.get((metric, g.name, c), False)
                                                     for c in range(len(columns))),
                                g.record.predictor.modes)
                            for g, vals in zip(members, values, strict=True)), horizon)
        for metric, members, values, horizon in blocks)
    provenance = tuple(
        {"name": g.name, "distribution": g.record.predictor.distribution,
         "version": g.record.predictor.version, "modes": g.record.predictor.modes,
         "inputs": ", ".join(g.record.predictor.inputs or ()),
         "seeds": len(g.seeds) if g.trains else "—",
         "checkpoint": (g.record.predictor.checkpoint_sha256 or "")[:12] or "—"}
        for g in groups
    )
    counts = {s: next(g.record.evaluations[s].n for g in groups if s in g.sets) for s in sets}
    people = {s: next(g.record.evaluations[s].pedestrians for g in groups if s in g.sets)
              for s in sets}
    return DatasetTable(first.dataset.name, first.dataset.fingerprint, horizons,
                        counts, table_blocks, provenance, people)


def _supported_best(blocks: list, columns: Sequence[tuple[str, str]]
                    ) -> dict[tuple[str, str, int], bool]:
    """(metric, predictor, column) -> True where the column's best value beats every other
    row of its block by a paired two-level bootstrap verdict (DESIGN §6), the p-values
    Holm-adjusted over every such test of the table; a cell of fewer than
    :data:`benchmark.bootstrap.MIN_PEDESTRIANS` pedestrians is never bold."""
    tests: list[tuple[str, str, int, float, int]] = []  # metric, best, column, p, people
    for metric, members, values, _ in blocks:
        info = metric_info(metric)
        for c, (subset, horizon) in enumerate(columns):
            shown = [(v[c], g) for g, v in zip(members, values, strict=True) if v[c] is not None]
            if len(shown) < 2:
                continue
            shown.sort(key=lambda x: x[0] if info.lower_is_better else -x[0])
            (top, leader), others = shown[0], shown[1:]
            for value, other in others:
                if value == top:
                    tests.append((metric, leader.name, c, 1.0, 0))
                    continue
                found = _paired(leader, other, metric, subset, horizon)
                better = (found.difference < 0) == info.lower_is_better and found.clear
                tests.append((metric, leader.name, c, found.p if better else 1.0,
                              found.pedestrians))
    if not tests:
        return {}
    adjusted = bootstrap.holm(np.array([t[3] for t in tests]))
    verdict: dict[tuple[str, str, int], bool] = {}
    for (metric, name, c, _, people), p in zip(tests, adjusted, strict=True):
        key = (metric, name, c)
        passed = p < bootstrap.ALPHA and people >= bootstrap.MIN_PEDESTRIANS
        verdict[key] = verdict.get(key, True) and passed
    return verdict


@dataclass(frozen=True)
class _Pair:
    difference: float
    p: float
    pedestrians: int
    clear: bool = True  # the 95 % interval excludes 0 (a verdict needs it, as in compare)


def _paired(a: RunGroup, b: RunGroup, metric: str, subset: str, horizon: str) -> _Pair:
    if metric == ECE.name:
        va, vb = a.values(subset), b.values(subset)
        if any(v.weights is None for v in (*va, *vb)):  # upgraded records: no weights kept
            return _Pair(0.0, 1.0, 0)
        common, ra, rb = np.intersect1d(va[0].instance_ids, vb[0].instance_ids,
                                        assume_unique=True, return_indices=True)
        draws = bootstrap.draw(va[0].pedestrian_ids[ra], len(va), seed=compare.SEED)
        found = bootstrap.paired_ece(
            [np.asarray(v.weights[ra], np.float64) for v in va],
            np.stack([v.closest[ra] for v in va]),
            [np.asarray(v.weights[rb], np.float64) for v in vb],
            np.stack([v.closest[rb] for v in vb]), draws, draws.with_seeds(len(vb)))
        return _Pair(found.difference, found.p, draws.pedestrians,
                     not found.low <= 0.0 <= found.high)
    (found,) = compare.compare(a, b, subsets=[subset], metric_names=[metric],
                               horizons=[float(horizon)])
    return _Pair(found.difference, found.p, found.pedestrians,
                 not found.ci95[0] <= 0.0 <= found.ci95[1])


def _horizon_label(key: str) -> str:
    return f"{float(key):g} s"


def _ade_fde(ade: float | None, fde: float | None) -> str:
    """An ETH/UCY cell, "ADE / FDE" in metres, with the decimals of the ADE metric."""
    decimals = METRICS["ADE"].decimals
    return f"{shown_number(ade, decimals)} / {shown_number(fde, decimals)}"


def shown(value: float | None, metric: str) -> str:
    """``value`` of ``metric`` (a block's metric or ECE) as every table prints it."""
    return shown_number(value, metric_info(metric).decimals)


def horizon_label(key: str) -> str:
    """A horizon key as table headers print it ("3.0" -> "3 s")."""
    return _horizon_label(key)


# --- Markdown ---------------------------------------------------------------------------


#: The definition of the ECE block, printed below the tables that have one.
ECE_NOTE = (
    "ECE is the expected calibration error of the mode weights of multimodal predictors at "
    "the last horizon: every (instance, mode) pair is binned by its weight into "
    f"{CALIBRATION_BINS} equal-width bins over [0, 1], and ECE = Σ_b (n_b / N) "
    "|acc_b − conf_b|, where conf_b is the mean weight of the n_b pairs of bin b, acc_b the "
    "fraction of them whose mode is the closest one to the true position at the last "
    "horizon, and N the number of pairs; 0 means that a mode of weight w is the closest one "
    "a fraction w of the time. `pedbench leaderboard` draws the bins as "
    "`reliability-<dataset>.png`; see docs/metrics.md."
)


#: What the K column and the field's two metrics mean, printed above the tables.
FIELD_NOTE = (
    "K is a predictor's number of modes: the best-of-K metrics (minADE, minFDE, "
    "brier-minFDE, MR) favour a larger K, so rows of different K are not like for like. "
    "brier-minFDE and MR are Argoverse 2's: the closest mode's final error plus (1 − π)² of "
    "its weight π (metres plus a unitless penalty), and the fraction of instances whose "
    "closest mode ends more than 2 m from the truth; see docs/metrics.md."
)


def _modes(row: Row) -> str:
    return "—" if row.modes is None else str(row.modes)


def _cells(t: DatasetTable, block: Block, row: Row, bold: str) -> list[str]:
    """The row's cells; ``bold`` wraps a best value ("**{}**"); columns the block does not
    fill (ECE at horizons other than its own) are empty."""
    decimals = metric_info(block.metric).decimals
    cells = []
    for (_, h), value, best in zip(t.columns, row.values, row.best, strict=True):
        if block.horizon is not None and h != block.horizon:
            cells.append("")
        else:
            text = shown_number(value, decimals)
            cells.append(bold.format(text) if best else text)
    return cells


def markdown(tables: Sequence[DatasetTable], eth_ucy: EthUcyTable | None = None) -> str:
    lines = ["# pedbench leaderboard", "",
             "Generated by `pedbench leaderboard` from result records; do not edit by hand. "
             "Lower is better for every metric. Each value is the mean over a predictor's "
             "training seeds; a value is in bold only where it beats every other row of its "
             "block and column by a paired bootstrap over seeds and pedestrians, "
             "Holm-adjusted over the table's comparisons (`pedbench compare` gives each "
             "interval). Distances in metres, NLL in nats, MR a fraction of instances. "
             + FIELD_NOTE, ""]
    for table in tables:
        lines += _markdown_table(table)
    if eth_ucy is not None:
        lines += _markdown_eth_ucy(eth_ucy)
    return "\n".join(lines).rstrip() + "\n"


def _markdown_table(t: DatasetTable) -> list[str]:
    counts = ", ".join(f"{set_title(s)}: n = {n}" + (
        f" ({t.pedestrians[s]} pedestrians)" if t.pedestrians.get(s) is not None else "")
        for s, n in t.counts.items())
    header = ["Metric", "Predictor", "K"] + [f"{set_title(s)} {_horizon_label(h)}"
                                              for s, h in t.columns]
    lines = [f"## Dataset `{t.dataset}`", "", f"Fingerprint `{t.fingerprint}`. {counts}.", "",
             "| " + " | ".join(header) + " |",
             "|" + "|".join(["---", "---", "---:"] + ["---:"] * len(t.columns)) + "|"]
    for block in t.blocks:
        for i, row in enumerate(block.rows):
            cells = [block.metric if i == 0 else "", row.predictor, _modes(row)]
            cells += _cells(t, block, row, "**{}**")
            lines.append("| " + " | ".join(cells) + " |")
    if t.has_calibration:
        lines += ["", ECE_NOTE]
    lines += ["", "| Predictor | Distribution | Version | Modes | Inputs | Seeds | "
              "Checkpoint (seed 0) |", "|---|---|---|---:|---|---:|---|"]
    for p in t.predictors:
        lines.append(f"| {p['name']} | {p['distribution']} | {p['version']} | "
                     f"{p['modes'] if p['modes'] is not None else '—'} | {p['inputs']} | "
                     f"{p['seeds']} | {p['checkpoint']} |")
    return lines + [""]


# --- LaTeX ------------------------------------------------------------------------------


_TEX_SPECIAL = {"\\": r"\textbackslash{}", "_": r"\_", "&": r"\&", "%": r"\%", "#": r"\#",
                "$": r"\$", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
                "^": r"\textasciicircum{}"}


def _tex_escape(text: str) -> str:
    return "".join(_TEX_SPECIAL.get(char, char) for char in text)


#: :data:`FIELD_NOTE` for a LaTeX caption.
_TEX_FIELD_NOTE = (
    "K: number of modes (the best-of-K metrics minADE, minFDE, brier-minFDE and MR favour a "
    "larger K). brier-minFDE: the closest mode's final error plus $(1 - \\pi)^2$ of its weight "
    "$\\pi$; MR: fraction of instances whose closest mode ends more than 2~m from the truth "
    "(both as Argoverse~2 defines them)."
)


def latex(tables: Sequence[DatasetTable], eth_ucy: EthUcyTable | None = None) -> str:
    parts = ["% Generated by `pedbench leaderboard` from result records; do not edit by hand.",
             "% Needs \\usepackage{multirow}."]
    for t in tables:
        parts += _latex_table(t)
    if eth_ucy is not None:
        parts += _latex_eth_ucy(eth_ucy)
    return "\n".join(parts) + "\n"


def _latex_table(t: DatasetTable) -> list[str]:
    nh, last = len(t.horizons), len(t.sets) - 1
    spec = "c c c | " + " | ".join(" ".join(["c"] * nh) for _ in t.sets)
    sets = " & ".join(
        f"\\multicolumn{{{nh}}}{{c{'|' if i < last else ''}}}"
        f"{{{_tex_escape(set_title(s))} (n = {t.counts[s]})}}" for i, s in enumerate(t.sets)
    )
    horizons = " & ".join(_horizon_label(h) for _, h in t.columns)
    ece = (f" ECE: expected calibration error of the mode weights at "
           f"{_horizon_label(t.horizons[-1])} ({CALIBRATION_BINS} weight bins)."
           if t.has_calibration else "")
    lines = ["\\begin{table}[!t]",
             f"\\caption{{pedbench results on \\texttt{{{_tex_escape(t.dataset)}}} "
             f"(fingerprint \\texttt{{{t.fingerprint[:12]}}}).{ece} {_TEX_FIELD_NOTE}}}",
             f"\\label{{tab:pedbench-{_tex_escape(t.dataset)}}}",
             "\\begin{center}",
             f"\\begin{{tabular}}{{{spec}}}",
             "\\hline",
             f"\\multicolumn{{3}}{{c|}}{{Dataset}} & {sets} \\\\",
             "\\hline",
             f"\\multicolumn{{3}}{{c|}}{{Time horizon}} & {horizons} \\\\",
             "\\hline"]
    for block in t.blocks:
        for i, row in enumerate(block.rows):
            head = (f"\\multicolumn{{1}}{{c|}}{{\\multirow{{{len(block.rows)}}}{{*}}"
                    f"{{{block.metric}}}}}" if i == 0 else "\\multicolumn{1}{c|}{}")
            cells = [c.replace("—", "--") for c in _cells(t, block, row, "\\textbf{{{}}}")]
            lines.append(f"{head} & {_tex_escape(row.predictor)} & "
                         f"{_modes(row).replace('—', '--')} & " + " & ".join(cells) + " \\\\")
        lines.append("\\hline")
    lines += ["\\end{tabular}", "\\end{center}", "\\end{table}", ""]
    return lines


# --- ETH/UCY cross-fold table -------------------------------------------------------------


@dataclass(frozen=True)
class EthUcyRow:
    """One row: a predictor's ADE / FDE per scene and their average (None where missing).

    ``forecast`` says which prediction is scored: "single" (a unimodal predictor),
    "most probable" (the highest-weight mode: predADE / predFDE) or "best of K" (the closest
    of K modes: minADE / minFDE).
    """

    predictor: str
    forecast: str
    modes: int | None
    cells: tuple[tuple[float | None, float | None], ...]


@dataclass(frozen=True)
class EthUcyTable:
    """The field's usual table: ADE/FDE per scene at the final horizon and the average, for
    this benchmark's records and, below them, published results on the same protocol."""

    horizon: str
    scenes: tuple[str, ...]
    rows: tuple[EthUcyRow, ...]
    published: tuple[PublishedEthUcy, ...] = PUBLISHED_ETH_UCY


def _scored(group: RunGroup) -> list[tuple[str, str, str]]:
    """(forecast, ADE metric, FDE metric) rows that ``group`` gives."""
    if group.record.is_unimodal:
        return [("single", "ADE", "FDE")]
    modes = group.record.predictor.modes
    return [("most probable", "predADE", "predFDE"),
            (f"best of {modes if modes is not None else 'K'}", "minADE", "minFDE")]


def eth_ucy_table(groups: Mapping[str, Sequence[RunGroup]]) -> EthUcyTable | None:
    folds = {name.removeprefix(ETH_UCY_PREFIX): members for name, members in groups.items()
             if name.startswith(ETH_UCY_PREFIX)}
    if not folds:
        return None
    scenes = tuple(s for s in ETH_UCY_SCENES if s in folds) + tuple(
        sorted(s for s in folds if s not in ETH_UCY_SCENES))
    by_predictor: dict[str, dict[str, RunGroup]] = defaultdict(dict)
    horizons = set()
    for scene in scenes:
        for group in folds[scene]:
            by_predictor[group.name][scene] = group
            horizons.add(group.record.full.horizons[-1])
    if len(horizons) != 1:
        raise ResultError(f"ETH/UCY records disagree on the final horizon: {sorted(horizons)}")
    horizon = horizons.pop()
    rows = []
    for name in sorted(by_predictor):
        members = by_predictor[name]
        first = next(iter(members.values()))
        for forecast, ade, fde in _scored(first):
            cells = []
            for scene in scenes:
                group = members.get(scene)
                cells.append((None, None) if group is None else
                             (group_value(group, FULL, ade, horizon),
                              group_value(group, FULL, fde, horizon)))
            complete = [c for c in cells if c[0] is not None and c[1] is not None]
            average = ((sum(c[0] for c in complete) / len(complete),
                        sum(c[1] for c in complete) / len(complete))
                       if len(complete) == len(scenes) else (None, None))
            rows.append(EthUcyRow(name, forecast, first.record.predictor.modes,
                                  tuple(cells) + (average,)))
    return EthUcyTable(horizon, scenes, tuple(rows))


def _eth_header(t: EthUcyTable) -> list[str]:
    return [s.upper() for s in t.scenes] + ["AVG"]


def _published_cells(t: EthUcyTable, row: PublishedEthUcy) -> list[tuple[float | None, ...]]:
    return [row.values.get(scene, (None, None)) for scene in (*t.scenes, "avg")]


#: What the two kinds of rows score, printed under both tables.
ETH_UCY_NOTE = (
    "\"most probable\" scores the highest-weight mode (predADE / predFDE) and compares with "
    "published single or \"most likely\" predictions; \"best of K\" scores the closest of K "
    "modes (minADE / minFDE), which falls as K grows, so it compares only with published "
    "rows of the same K."
)


def _markdown_eth_ucy(t: EthUcyTable) -> list[str]:
    header = ["Predictor", "Forecast", "K"] + _eth_header(t)
    align = "|" + "|".join(["---", "---", "---:"] + ["---:"] * (len(header) - 3)) + "|"
    lines = ["## ETH/UCY leave-one-scene-out", "",
             f"ADE / FDE in metres at {_horizon_label(t.horizon)} ({HISTORY_STEPS} observed, "
             f"{FUTURE_STEPS} predicted steps at {RATE_HZ:g} Hz). AVG is the mean over the "
             "five scenes, shown only when a predictor has all of them. " + ETH_UCY_NOTE, "",
             "| " + " | ".join(header) + " |", align]
    for row in t.rows:
        shown = [_ade_fde(a, f) for a, f in row.cells]
        lines.append(f"| {row.predictor} | {row.forecast} | "
                     f"{row.modes if row.modes is not None else '—'} | " + " | ".join(shown) + " |")
    if t.published:
        lines += ["", "Published results on the same protocol (copied from the papers, not "
                  "produced by pedbench; the Source column says where each row was read):", "",
                  "| " + " | ".join(header + ["Source"]) + " |", align + "---|"]
        for row in t.published:
            shown = [_ade_fde(a, f) for a, f in _published_cells(t, row)]
            lines.append(f"| {row.model} | {row.forecast} | {row.modes} | " + " | ".join(shown)
                         + f" | {row.source}; {row.checked} |")
    return lines + [""]


def _latex_eth_ucy(t: EthUcyTable) -> list[str]:
    header = " & ".join(_eth_header(t))
    lines = ["\\begin{table}[!t]",
             f"\\caption{{ETH/UCY leave-one-scene-out: ADE / FDE (m) at "
             f"{_horizon_label(t.horizon)}. {_tex_escape(ETH_UCY_NOTE)} Published rows are "
             "copied from their papers.}",
             "\\label{tab:pedbench-eth-ucy}",
             "\\begin{center}",
             f"\\begin{{tabular}}{{l l c | {' '.join(['c'] * (len(t.scenes) + 1))}}}",
             "\\hline",
             f"Predictor & Forecast & K & {header} \\\\",
             "\\hline"]

    def add(name: str, forecast: str, modes: Any, cells: Sequence) -> None:
        shown = [_ade_fde(a, f).replace("—", "--") for a, f in cells]
        lines.append(f"{_tex_escape(name)} & {_tex_escape(forecast)} & "
                     f"{modes if modes is not None else '--'} & " + " & ".join(shown) + " \\\\")

    for row in t.rows:
        add(row.predictor, row.forecast, row.modes, row.cells)
    if t.published:
        lines.append("\\hline")
        for row in t.published:
            add(f"{row.model} {row.cite}", row.forecast, row.modes, _published_cells(t, row))
    lines += ["\\hline", "\\end{tabular}", "\\end{center}", "\\end{table}", ""]
    return lines


# --- entry point ---------------------------------------------------------------------------


def order_datasets(names: Sequence[str], first: str) -> list[str]:
    return sorted(names, key=lambda n: (n != first, n))


def render(groups: Mapping[str, Sequence[RunGroup]], *, first: str = "synthetic",
           datasets: Sequence[str] | None = None) -> tuple[str, str]:
    """(Markdown, LaTeX) of the run groups by dataset (:func:`benchmark.compare.load_groups`)."""
    groups = selected(groups, datasets)
    tables = [dataset_table(groups[name]) for name in order_datasets(list(groups), first)]
    eth = eth_ucy_table(groups)
    return markdown(tables, eth), latex(tables, eth)


def selected(groups: Mapping[str, Sequence[RunGroup]], datasets: Sequence[str] | None = None
             ) -> Mapping[str, Sequence[RunGroup]]:
    """The run groups of ``datasets`` (every dataset when None), each dataset's records
    checked to come from one build of it; raises ResultError when there are none."""
    if not groups:
        raise ResultError("no result records found; run 'pedbench run --predictor NAME' first")
    if datasets:
        unknown = [d for d in datasets if d not in groups]
        if unknown:
            raise ResultError(f"no records for dataset(s) {', '.join(unknown)}; have: "
                              f"{', '.join(sorted(groups))}")
        groups = {d: groups[d] for d in datasets}
    for name, members in groups.items():
        prints = sorted({g.record.dataset.fingerprint for g in members})
        if len(prints) > 1:
            stale = ", ".join(f"{g.name} ({g.record.dataset.fingerprint[:12]})"
                              for g in members)
            raise ResultError(
                f"records for dataset {name!r} come from different builds of it: {stale}; "
                "re-run the stale predictors or remove their records")
    return groups

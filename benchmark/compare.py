"""Paired comparison of two predictors' run groups from their stored per-instance values.

A *run group* is every record of one predictor on one dataset that differs only in the
training seed (``<name>.json`` for seed 0, ``<name>@seed-<s>.json`` for seed s); a
predictor that does not learn has one record, which stands for every seed. The difference
A − B of each metric, evaluation set and horizon, its 95 % interval and its p-value come
from the two-level paired bootstrap of :mod:`benchmark.bootstrap` over the instances both
groups share: seeds within each group (paired by seed index where one predictor requires
the other), then the set's pedestrians, the same ones for A and B. The verdicts over every
cell one comparison prints are Holm-adjusted; a cell of fewer than
:data:`benchmark.bootstrap.MIN_PEDESTRIANS` pedestrians is shown but gets no verdict.
``resample="instances"`` gives the older interval over independently drawn instances.

By default every multimodal metric is compared, the paper's and the field's (brier-minFDE,
MR): 9 metrics x 3 horizons x 3 sets = 81 cells between two multimodal predictors on the
default dataset. Unimodal predictors have no predRMS/expRMS/minADE/minFDE; as in the
paper's table, their RMS stands for predRMS and expRMS and their ADE/FDE for
minADE/minFDE, and their FDE for brier-minFDE (equal at K = 1). MR, which no unimodal
record holds, and NLL, which needs covariances on both sides, are left out against a
unimodal predictor (63 cells for dipa against cv).
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchmark import bootstrap, metrics
from benchmark.errors import ResultError
from benchmark.results import (
    SEED_SEPARATOR,
    InstanceTable,
    InstanceValues,
    Record,
    horizon_key,
    parse_record_name,
    read_record,
    read_table,
    record_path,
)

SEED = 0
#: How a comparison resamples: the two-level bootstrap, or instances independently.
RESAMPLING = ("pedestrians", "instances")


@dataclass(frozen=True)
class RunGroup:
    """The records of one predictor on one dataset that differ only in seed, by seed."""

    name: str
    seeds: tuple[int, ...]
    records: tuple[Record, ...]
    tables: tuple[InstanceTable, ...]
    paths: tuple[Path, ...]

    @property
    def record(self) -> Record:
        return self.records[0]

    @property
    def trains(self) -> bool:
        return self.record.predictor.checkpoint_sha256 is not None

    @property
    def sets(self) -> tuple[str, ...]:
        return self.record.sets

    def values(self, subset: str) -> list[InstanceValues]:
        return [table.of_set(subset) for table in self.tables]


def group_paths(results_dir: Path, dataset: str, predictor: str) -> list[tuple[int, Path]]:
    """(seed, path) of every record file of ``predictor``'s run group, by seed. A file named
    for a seed in another spelling than :func:`benchmark.results.record_path`'s
    (``dipa@seed-0.json``, ``dipa@seed-01.json``) is refused, naming the file that seed's
    record has, so that no two files count as one seed."""
    first = record_path(results_dir, dataset, predictor)
    found = [(0, first)] if first.exists() else []
    for path in sorted(first.parent.glob(f"{predictor}{SEED_SEPARATOR}*.json")):
        named = parse_record_name(path)
        if named is not None and named[0] == predictor:
            found.append((named[1], path))
            continue
        digits = path.name.removesuffix(".json").removeprefix(f"{predictor}{SEED_SEPARATOR}")
        if digits.isascii() and digits.isdigit():
            seed = int(digits)
            proper = record_path(results_dir, dataset, predictor, seed)
            if proper.exists():
                raise ResultError(f"{path} and {proper} both stand for seed {seed} of "
                                  f"{predictor!r}; remove {path.name}")
            raise ResultError(f"{path}: stands for seed {seed} of {predictor!r}, whose "
                              f"record is named {proper.name}; rename it")
    return sorted(found)


def load_group(results_dir: Path, dataset: str, predictor: str) -> RunGroup:
    """Every seed's record and per-instance values of ``predictor`` on ``dataset``, checked
    to form one run group (one fingerprint, one config, one predictor version)."""
    found = group_paths(results_dir, dataset, predictor)
    if not found:
        raise ResultError(
            f"no result record for predictor {predictor!r} on dataset {dataset!r} in "
            f"{Path(results_dir) / dataset}; run 'pedbench run --predictor {predictor}' first"
        )
    records, tables = [], []
    for seed, path in found:
        try:
            record = read_record(path)
            tables.append(read_table(path, record))
        except ResultError as exc:
            raise ResultError(f"seed {seed} of {predictor!r}: {exc}") from None
        records.append(record)
    first = records[0]
    for (seed, path), record, table in zip(found, records, tables, strict=True):
        _check_summary(path, record, table)
        for what, mine, theirs in (
                ("dataset fingerprint", record.dataset.fingerprint, first.dataset.fingerprint),
                ("config", record.predictor.config, first.predictor.config),
                ("version", record.predictor.version, first.predictor.version)):
            if mine != theirs:
                raise ResultError(
                    f"{path}: seed {seed} of {predictor!r} has another {what} than seed "
                    f"{found[0][0]}, so they are not one run group; re-run the seeds that "
                    "differ")
    return RunGroup(predictor, tuple(seed for seed, _ in found), tuple(records), tuple(tables),
                    tuple(path for _, path in found))


#: How far a record's stored number may be from its recomputation (float rounding only).
SUMMARY_TOLERANCE = 1e-9


def _check_summary(path: Path, record: Record, table: InstanceTable) -> None:
    """Refuse a record whose stored numbers are not what its per-instance values give."""
    for subset, evaluation in record.evaluations.items():
        values = table.of_set(subset)
        for metric, by_h in evaluation.metrics.items():
            for horizon, estimate in by_h.items():
                column = values.values.get(metric, {}).get(horizon)
                recomputed = None
                if column is not None and column.size:
                    found = metrics.aggregate(metric, np.asarray(column, dtype=np.float64))
                    recomputed = float(found) if np.isfinite(found) else None
                stored = estimate.value
                if (stored is None) != (recomputed is None) or stored is not None and \
                        abs(stored - recomputed) > SUMMARY_TOLERANCE * max(1.0, abs(stored)):
                    raise ResultError(
                        f"{path}: evaluations.{subset}.metrics.{metric}.{horizon} is {stored}, "
                        f"but its per-instance values give {recomputed}; the record was edited "
                        "or its per-instance file replaced; re-run the predictor")


@dataclass(frozen=True)
class Difference:
    """One cell of a comparison: A − B of one metric on one evaluation set at one horizon."""

    subset: str
    metric: str  # as asked, e.g. "predRMS"
    metric_a: str  # what A contributed (e.g. "predRMS")
    metric_b: str  # what B contributed (e.g. "RMS" for a unimodal B)
    horizon: str
    value_a: float
    value_b: float
    difference: float
    ci95: tuple[float, float]
    p: float  # two-sided, from the bootstrap standard error
    n: int
    pedestrians: int
    seeds: tuple[int, int]  # seeds of A and of B
    p_holm: float = float("nan")  # p Holm-adjusted over the comparison's cells

    def as_json(self) -> dict[str, Any]:
        return {"subset": self.subset, "metric": self.metric, "horizon": self.horizon,
                "difference": self.difference, "ci95": list(self.ci95), "p": self.p,
                "p_holm": self.p_holm, "n": self.n, "pedestrians": self.pedestrians,
                "seeds": list(self.seeds), "verdict": self.outcome}

    @property
    def outcome(self) -> str:
        """"a", "b" (which is better), "none" or "no verdict" (fewer than MIN_PEDESTRIANS
        pedestrians). A side is better only where the Holm-adjusted p is below ALPHA and
        the 95 % interval excludes 0: the p-value comes from the bootstrap's standard error
        and the interval from its percentiles, and a skewed bootstrap can pass one and not
        the other, so a verdict needs both."""
        if self.pedestrians < bootstrap.MIN_PEDESTRIANS:
            return "no verdict"
        if not self.p_holm < bootstrap.ALPHA or self.ci95[0] <= 0.0 <= self.ci95[1]:
            return "none"
        lower_is_better = metrics.METRICS[self.metric].lower_is_better
        return "a" if (self.difference < 0) == lower_is_better else "b"

    def verdict(self, a: str, b: str) -> str:
        outcome = self.outcome
        if outcome == "no verdict":
            return f"no verdict: {self.pedestrians} pedestrians < {bootstrap.MIN_PEDESTRIANS}"
        if outcome == "none":
            return "no clear difference"
        return f"{a if outcome == 'a' else b} better"


def stand_in(metric: str, names: frozenset[str]) -> str | None:
    """The metric of a side with ``names`` that stands for ``metric``: itself, or the
    metric of the other kind declared beside it
    (:attr:`benchmark.metrics.MetricInfo.stand_in`); None: not comparable."""
    for candidate in (metric, metrics.METRICS[metric].stand_in):
        if candidate in names:
            return candidate
    return None


def _check_subsets(group: RunGroup, dataset: str, subsets: Sequence[str]) -> None:
    for subset in subsets:
        if subset not in group.sets:
            close = difflib.get_close_matches(subset, group.sets, n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise ResultError(
                f"the record of {group.name!r} on dataset {dataset!r} has no evaluation set "
                f"{subset!r}; {hint}it has {', '.join(group.sets)}")


def compare(
    a: RunGroup, b: RunGroup, *, subsets: Sequence[str] | None = None,
    metric_names: Sequence[str] | None = None, horizons: Sequence[float] | None = None,
    resample: str = "pedestrians",
) -> list[Difference]:
    """Every cell (evaluation set × metric × horizon) of A − B, Holm-adjusted together."""
    if a.record.dataset.fingerprint != b.record.dataset.fingerprint:
        raise ResultError(
            f"{a.name} and {b.name} were evaluated on different builds of dataset "
            f"{a.record.dataset.name!r} (fingerprints {a.record.dataset.fingerprint[:12]} "
            f"and {b.record.dataset.fingerprint[:12]}); re-run one of them")
    if resample not in RESAMPLING:
        raise ResultError(f"resample must be one of {', '.join(RESAMPLING)}, got {resample!r}")
    dataset = a.record.dataset.name
    asked = bool(subsets)
    subsets = list(subsets) if subsets else [s for s in a.sets if s in b.sets]
    for group in (a, b):
        _check_subsets(group, dataset, subsets)
    empty = [s for s in subsets if not a.record.evaluations[s].n or not b.record.evaluations[s].n]
    if asked and empty:
        raise ResultError(f"evaluation set {empty[0]!r} of dataset {dataset!r} is empty "
                          "(n = 0), so there is nothing to compare on it")
    subsets = [s for s in subsets if s not in empty]
    out: list[Difference] = []
    for subset in subsets:
        out += _compare_set(a, b, subset, metric_names, horizons, resample)
    if not out:
        raise ResultError(f"{a.name} and {b.name} have no evaluation set with instances in "
                          "common to compare")
    adjusted = bootstrap.holm(np.array([d.p for d in out]))
    return [_with_holm(d, p) for d, p in zip(out, adjusted, strict=True)]


def _with_holm(d: Difference, p: float) -> Difference:
    from dataclasses import replace

    return replace(d, p_holm=float(p))


def _names(a: InstanceValues, b: InstanceValues, asked: Sequence[str] | None) -> list[str]:
    if asked:
        return list(asked)
    if a.metric_names & set(metrics.MULTIMODAL_METRICS) or \
            b.metric_names & set(metrics.MULTIMODAL_METRICS):
        return list(metrics.MULTIMODAL_METRICS)  # a unimodal side gets stand-ins
    return list(metrics.UNIMODAL_METRICS)


def _compare_set(a: RunGroup, b: RunGroup, subset: str, asked: Sequence[str] | None,
                 horizons: Sequence[float] | None, resample: str) -> list[Difference]:
    va, vb = a.values(subset), b.values(subset)
    common, rows_a, rows_b = np.intersect1d(va[0].instance_ids, vb[0].instance_ids,
                                            assume_unique=True, return_indices=True)
    if len(common) == 0:
        return []
    keys = list(va[0].horizons)
    if horizons is not None:
        wanted = [horizon_key(h) for h in horizons]
        missing = [h for h in wanted if h not in keys]
        if missing:
            raise ResultError(f"horizon {', '.join(missing)} s not evaluated; have "
                              f"{', '.join(keys)}")
        keys = wanted
    groups = va[0].pedestrian_ids[rows_a] if resample == "pedestrians" else \
        np.arange(len(common))
    draws_a = bootstrap.draw(groups, len(va), seed=SEED)
    paired = _paired_by_seed(a, b)
    draws_b = None if paired else draws_a.with_seeds(len(vb))
    cells, aggregates, side_a, side_b = [], [], [], []
    for metric in _names(va[0], vb[0], asked):
        if metric not in metrics.METRICS:
            raise ResultError(f"unknown metric {metric!r}; known: {', '.join(metrics.METRICS)}")
        ma, mb = stand_in(metric, va[0].metric_names), stand_in(metric, vb[0].metric_names)
        if ma is None or mb is None:
            if asked:
                lacking = a.name if ma is None else b.name
                raise ResultError(f"predictor {lacking!r} has no {metric} (nor a stand-in "
                                  "for it)")
            continue
        for key in keys:
            cells.append((metric, ma, mb, key))
            aggregates.append(metrics.METRICS[metric].aggregate)
            side_a.append(np.stack([np.asarray(v.of(ma, key), np.float64)[rows_a] for v in va]))
            side_b.append(np.stack([np.asarray(v.of(mb, key), np.float64)[rows_b] for v in vb]))
    found = bootstrap.paired_cells(aggregates, side_a, side_b, draws_a, draws_b)
    people = int(len(np.unique(va[0].pedestrian_ids[rows_a])))
    return [Difference(subset, metric, ma, mb, key, r.value_a, r.value_b, r.difference,
                       (r.low, r.high), r.p, int(len(common)), people, (len(va), len(vb)))
            for (metric, ma, mb, key), r in zip(cells, found, strict=True)]


def _paired_by_seed(a: RunGroup, b: RunGroup) -> bool:
    """Whether the groups' seeds are drawn together: one requires the other and both have
    the same seeds (seed k of the dependent was trained from seed k of what it requires)."""
    requires = set(a.record.predictor.requires or ()) | set(b.record.predictor.requires or ())
    return bool({a.name, b.name} & requires) and a.seeds == b.seeds


def stand_in_note(differences: Sequence[Difference], a: str, b: str) -> str | None:
    """One line saying which metric stood in for which, or None when none did."""
    notes = set()
    for d in differences:
        for name, used in ((a, d.metric_a), (b, d.metric_b)):
            if used != d.metric:
                notes.add(f"{name}'s {used} stands for {d.metric}")
    return "; ".join(sorted(notes)) or None


def seed_note(a: RunGroup, b: RunGroup) -> str | None:
    """The sentence saying that a side of one trained seed leaves out training variance."""
    single = [g.name for g in (a, b) if g.trains and len(g.seeds) == 1]
    if not single:
        return None
    who = " and ".join(single)
    return (f"{who} {'has' if len(single) == 1 else 'have'} one training seed, so the "
            "intervals leave out training variance; run more with --seeds N")


def load_groups(results_dir: Path, dataset: str | None = None) -> dict[str, list[RunGroup]]:
    """Every run group under ``results_dir`` (optionally of one dataset): dataset name ->
    its groups by predictor name. Each record is read with its per-instance values, so a
    missing, swapped or edited per-instance file stops here, naming it."""
    root = Path(results_dir)
    out: dict[str, list[RunGroup]] = {}
    for folder in sorted(p for p in root.glob(dataset or "*") if p.is_dir()):
        names = sorted({named[0] for path in folder.glob("*.json")
                        if (named := parse_record_name(path)) is not None})
        groups = [load_group(root, folder.name, name) for name in names]
        if groups:
            out[groups[0].record.dataset.name] = groups
    return out


def group_value(group: RunGroup, subset: str, metric: str, horizon: str) -> float | None:
    """The run group's value of one cell: the mean over its seeds of the metric recomputed
    from the per-instance values (None where a seed lacks it or the set is empty)."""
    seeds = []
    for values in group.values(subset):
        if metric not in values.values or horizon not in values.values[metric]:
            return None
        column = np.asarray(values.of(metric, horizon), dtype=np.float64)
        if column.size == 0:
            return None
        seeds.append(metrics.aggregate(metric, column))
    value = float(np.mean(seeds))
    return value if np.isfinite(value) else None

"""Hand-made result records for tests of the record, leaderboard and comparison code."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmark.compare import RunGroup
from benchmark.metrics import METRICS
from benchmark.results import SCHEMA_VERSION, VALUE_BITS, InstanceTable, Record, stored

#: Relative tolerance for a number computed from stored per-instance values (results.stored
#: rounds each to VALUE_BITS significant bits).
STORED_REL = 2.0 ** -VALUE_BITS


def make_record(
    predictor: str,
    metrics: dict[str, list[float | None]],
    *,
    motion: dict[str, list[float | None]] | None = None,
    dataset: str = "synthetic",
    fingerprint: str = "f" * 64,
    horizons: tuple[str, ...] = ("1.0", "2.0", "3.0"),
    distribution: str = "pedbench",
    modes: int | None = None,
    n: tuple[int, int] = (100, 20),
    extra_sets: dict[str, tuple[int, dict[str, list[float | None]]]] | None = None,
    calibration: dict[str, dict | None] | None = None,
) -> dict:
    """A valid record; ``metrics`` maps a metric to its values at ``horizons`` (Full); the
    motion-changes values default to twice the Full ones. ``extra_sets`` adds evaluation
    sets: name -> (n, metric values like ``metrics``); ``calibration`` gives evaluation sets
    their calibration block (see :func:`calibration_block`)."""
    motion = motion or {m: [None if v is None else 2 * v for v in vs] for m, vs in metrics.items()}

    def block(values: dict[str, list[float | None]], count: int) -> dict:
        return {
            "n": count,
            "metrics": {m: dict(zip(horizons, vs, strict=True)) for m, vs in values.items()},
            "ci95": {m: {h: [None if v is None else v - 0.01, None if v is None else v + 0.01]
                         for h, v in zip(horizons, vs, strict=True)} for m, vs in values.items()},
        }

    unimodal = "RMS" in metrics
    record = {
        "schema": SCHEMA_VERSION,
        "predictor": {"name": predictor, "distribution": distribution, "version": "0.1.0",
                      "config": {}, "checkpoint_sha256": None if unimodal else "c" * 64,
                      "inputs": ["positions"], "modes": modes or (1 if unimodal else 5)},
        "dataset": {"name": dataset, "fingerprint": fingerprint, "split": "test"},
        "evaluations": {"full": block(metrics, n[0]), "motion_changes": block(motion, n[1]),
                        **{name: block(values, count)
                           for name, (count, values) in (extra_sets or {}).items()}},
        "runtime": {"predict_s": 0.5, "instances_per_s": 200.0, "device": "cpu"},
        "pedbench_version": "0.1.0",
        "created": "2026-12-12T10:00:00Z",
    }
    for name, cal in (calibration or {}).items():
        record["evaluations"][name]["calibration"] = cal
    return record


def calibration_block(ece: float | None, count: list[int], confidence: list[float | None],
                      accuracy: list[float | None], horizon: str = "3.0") -> dict:
    """The ``calibration`` block of one evaluation set, as the runner writes it."""
    return {"horizon": horizon, "ece": ece,
            "bins": {"count": count, "confidence": confidence, "accuracy": accuracy}}


def typed(record: dict) -> Record:
    """The typed record of a hand-made JSON record."""
    return Record.from_json(record, source="test record")


def table_of(record: Record, *, pedestrian_every: int = 2) -> InstanceTable:
    """Per-instance values that give exactly ``record``'s numbers: every instance of a set
    contributes the set's value (its square for the RMS metrics), NaN where the value is
    null; full holds instances 0..n-1, and every
    ``pedestrian_every`` consecutive instances are one pedestrian. Every set but full gets
    instances of its own after full's, since its values differ from full's."""
    full_n = record.full.n
    extra = sum(e.n for s, e in record.evaluations.items() if s != "full")
    total = full_n + extra
    values: dict[str, dict[str, np.ndarray]] = {}
    sets: dict[str, np.ndarray | None] = {}
    start = full_n
    for subset, evaluation in record.evaluations.items():
        sets[subset] = np.arange(full_n) if subset == "full" else \
            np.arange(start, start + evaluation.n)
        start += 0 if subset == "full" else evaluation.n
    rows_of = sets
    for subset, evaluation in record.evaluations.items():
        for metric, by_h in evaluation.metrics.items():
            rms = METRICS[metric].aggregate == "rms"
            for horizon, estimate in by_h.items():
                column = values.setdefault(metric, {}).setdefault(horizon, np.full(total, np.nan))
                v = np.nan if estimate.value is None else estimate.value
                column[rows_of[subset]] = v * v if rms else v
    ids = np.arange(total, dtype=np.int64)
    stored_values = {m: {h: stored(v) for h, v in by_h.items()} for m, by_h in values.items()}
    return InstanceTable(ids, ids // pedestrian_every, stored_values, sets)


def groups_of(records: list) -> dict[str, list[RunGroup]]:
    """Run groups of one seed each, with :func:`table_of`'s values, by dataset."""
    out: dict[str, list[RunGroup]] = {}
    for path, record in records:
        out.setdefault(record.dataset.name, []).append(
            RunGroup(record.predictor.name, (0,), (record,), (table_of(record),), (Path(path),)))
    return out

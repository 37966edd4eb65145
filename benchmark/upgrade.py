"""Rewrite records of an older pedbench (record schemas 1 and 2) in the current format, from
their own per-instance values, without running any predictor again.

Schema-1 per-instance files hold every evaluation set as a copy of its instances' values,
in float64, and no pedestrian ids. The upgrade takes each instance's pedestrian and each
set's rows from the dataset the record names (the same build: its fingerprint must match).
Schema-2 files (npz) already hold each instance once with its pedestrian, the sets as rows
and the mode weights, so they need no dataset. Either way the values are rounded as the
current format stores them (:func:`benchmark.results.stored`), written as its Parquet file,
and every number and interval is recomputed with :func:`benchmark.estimates.evaluation`
(two-level, by pedestrian); the old per-instance file is removed once the new record is in
place. Schema-1 files hold no mode weights per instance, so an upgraded schema-1 record
keeps its stored calibration block and its ECE has no interval.
"""

from __future__ import annotations

import contextlib
import io
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmark import estimates
from benchmark.data.format import Dataset
from benchmark.data.sets import FULL
from benchmark.errors import ResultError
from benchmark.results import (
    SCHEMA_VERSION,
    InstanceTable,
    Record,
    stored,
    validate_record,
    write_record,
)

#: The record schemas this module reads, and the one of them that needs the dataset.
OLD_SCHEMAS = (1, 2)
NEEDS_DATASET = 1


def old_schema(path: Path) -> int | None:
    """The schema of the record file at ``path`` when it is one this module upgrades."""
    try:
        schema = json.loads(Path(path).read_text(encoding="utf-8")).get("schema")
    except (OSError, ValueError, AttributeError):
        return None
    return schema if schema in OLD_SCHEMAS else None


def upgrade_record(path: Path, dataset: Dataset | None = None) -> Record:
    """Rewrite the old record at ``path`` (and its per-instance file) in the current format;
    a schema-1 record needs ``dataset``, the build it was scored on."""
    path = Path(path)
    data = json.loads(path.read_text(encoding="utf-8"))
    schema = data.get("schema")
    old_file = path.with_name(str((data.get("per_instance") or {}).get("file")
                                  or path.name.removesuffix(".json") + ".instances.npz"))
    if schema == NEEDS_DATASET:
        if dataset is None:
            raise ResultError(f"{path}: a schema-1 record needs the dataset it was scored on; "
                              "pass --dataset")
        table, record = _from_schema_1(path, data, old_file, dataset)
    elif schema == 2:
        table, record = _from_schema_2(path, data, old_file)
    else:
        raise ResultError(f"{path}: schema {schema!r} is not one pedbench upgrades "
                          f"({', '.join(map(str, OLD_SCHEMAS))})")
    horizon = record.full.horizons[-1]
    evaluations = {}
    for name, kept in record.evaluations.items():
        fresh = estimates.evaluation(table.of_set(name), horizon)
        evaluations[name] = fresh if table.weights is not None else \
            replace(fresh, calibration=kept.calibration)
    written = write_record(path, replace(record, evaluations=evaluations), table)
    if old_file.name != written.per_instance.file:
        with contextlib.suppress(FileNotFoundError):
            old_file.unlink()
    return written


def _current(path: Path, data: dict) -> Record:
    """The record's own fields, read as the current schema (per-instance entry dropped)."""
    data = dict(data, schema=SCHEMA_VERSION)
    data.pop("per_instance", None)
    validate_record(data, source=str(path))
    return Record.from_json(data, source=str(path))


def _from_schema_1(path: Path, data: dict, npz: Path,
                   dataset: Dataset) -> tuple[InstanceTable, Record]:
    if data.get("dataset", {}).get("fingerprint") != dataset.fingerprint:
        raise ResultError(f"{path}: scored on a build of {data['dataset'].get('name')!r} with "
                          f"fingerprint {str(data['dataset'].get('fingerprint'))[:12]}, not "
                          f"{dataset.path} ({dataset.fingerprint[:12]}); upgrade it with that "
                          "build, or re-run the predictor")
    old = _read_old_values(npz)
    record = _current(path, data)
    split = dataset.split("test")
    ids = split.instance_ids
    full_ids, full_values = old[FULL]
    if not np.array_equal(full_ids, ids):
        raise ResultError(f"{path}: its instances are not the test split of {dataset.path}; "
                          "re-run the predictor")
    sets = {name: dataset.evaluation_rows(name) for name in record.evaluations}
    for name, rows in sets.items():
        if rows is not None and not np.array_equal(old[name][0], ids[rows]):
            raise ResultError(f"{path}: its {name!r} instances are not the dataset's; re-run "
                              "the predictor")
    values = {m: {h: stored(v) for h, v in by_h.items()} for m, by_h in full_values.items()}
    return InstanceTable(ids, split.pedestrian_ids, values, sets), record


def _from_schema_2(path: Path, data: dict, npz: Path) -> tuple[InstanceTable, Record]:
    arrays = _load_npz(npz)
    record = _current(path, data)
    try:
        ids, peds = arrays.pop("instance_id"), arrays.pop("pedestrian_id")
        arrays.pop("identity")
    except KeyError as exc:
        raise ResultError(f"{npz}: has no {exc} array; re-run the predictor") from None
    weights, closest = arrays.pop("weights", None), arrays.pop("closest", None)
    sets: dict[str, np.ndarray | None] = {FULL: None}
    values: dict[str, dict[str, np.ndarray]] = {}
    for key, array in arrays.items():
        kind, _, name = key.partition("/")
        if kind == "set":
            sets[name] = array.astype(np.int64)
        elif kind == "value":
            metric, _, horizon = name.partition("/")
            values.setdefault(metric, {})[horizon] = stored(array)
    try:
        ordered = {name: sets[name] for name in record.evaluations}
    except KeyError as exc:
        raise ResultError(f"{npz}: holds no rows of evaluation set {exc}; re-run the "
                          "predictor") from None
    return InstanceTable(ids.astype(np.int64), peds.astype(np.int64), values, ordered,
                         None if weights is None else stored(weights),
                         None if closest is None else closest.astype(np.int64)), record


def _load_npz(npz: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(io.BytesIO(npz.read_bytes()), allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except (OSError, ValueError) as exc:
        raise ResultError(f"{npz}: unreadable per-instance values ({exc}); re-run the "
                          "predictor") from None


def _read_old_values(npz: Path) -> dict[str, tuple[np.ndarray, dict]]:
    """Set -> (instance ids, metric -> horizon -> values) of a schema-1 per-instance file."""
    arrays = _load_npz(npz)
    out: dict[str, tuple[np.ndarray, dict]] = {}
    for key, array in arrays.items():
        subset, _, name = key.partition("/")
        _, values = out.setdefault(subset, (np.empty(0, np.int64), {}))
        if name == "instance_id":
            out[subset] = (array, values)
        else:
            metric, _, horizon = name.partition("/")
            values.setdefault(metric, {})[horizon] = array
    return out

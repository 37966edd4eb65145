"""Rewrite records of an older pedbench (record schema 1) in the current format, from their
own per-instance values, without running any predictor again.

Schema-1 per-instance files hold every evaluation set as a copy of its instances' values,
in float64, and no pedestrian ids. The upgrade takes each instance's pedestrian and each
set's rows from the dataset the record names (the same build: its fingerprint must match),
stores every instance once in float32, and recomputes every number and interval with
:func:`benchmark.estimates.evaluation` (two-level, by pedestrian). Schema-1 files hold no
mode weights per instance, so an upgraded record keeps its stored calibration block and its
ECE has no interval.
"""

from __future__ import annotations

import io
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmark import estimates
from benchmark.data.format import Dataset
from benchmark.errors import ResultError
from benchmark.results import (
    SCHEMA_VERSION,
    InstanceTable,
    Record,
    instances_path,
    validate_record,
    write_record,
)

#: The record schema this module reads.
OLD_SCHEMA = 1


def old_schema(path: Path) -> bool:
    """Whether the record file at ``path`` is of schema 1."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8")).get("schema") == OLD_SCHEMA
    except (OSError, ValueError, AttributeError):
        return False


def upgrade_record(path: Path, dataset: Dataset) -> Record:
    """Rewrite the schema-1 record at ``path`` (and its per-instance file) in the current
    format; ``dataset`` must be the build the record was scored on."""
    data = json.loads(Path(path).read_text(encoding="utf-8"))
    if data.get("dataset", {}).get("fingerprint") != dataset.fingerprint:
        raise ResultError(f"{path}: scored on a build of {data['dataset'].get('name')!r} with "
                          f"fingerprint {str(data['dataset'].get('fingerprint'))[:12]}, not "
                          f"{dataset.path} ({dataset.fingerprint[:12]}); upgrade it with that "
                          "build, or re-run the predictor")
    old = _read_old_values(instances_path(Path(path)))
    data["schema"] = SCHEMA_VERSION
    data.pop("per_instance", None)
    validate_record(data, source=str(path))
    record = Record.from_json(data, source=str(path))
    split = dataset.split("test")
    ids = split.instance_ids
    full_ids, full_values = old["full"]
    if not np.array_equal(full_ids, ids):
        raise ResultError(f"{path}: its instances are not the test split of {dataset.path}; "
                          "re-run the predictor")
    sets = {name: dataset.evaluation_rows(name) for name in record.evaluations}
    for name, rows in sets.items():
        if rows is not None and not np.array_equal(old[name][0], ids[rows]):
            raise ResultError(f"{path}: its {name!r} instances are not the dataset's; re-run "
                              "the predictor")
    table = InstanceTable(ids, split.pedestrian_ids,
                          {m: {h: v.astype(np.float32) for h, v in by_h.items()}
                           for m, by_h in full_values.items()}, sets)
    horizon = record.full.horizons[-1]
    evaluations = {}
    for name, kept in record.evaluations.items():
        fresh = estimates.evaluation(table.of_set(name), horizon)
        evaluations[name] = replace(fresh, calibration=kept.calibration)
    return write_record(Path(path), replace(record, evaluations=evaluations), table)


def _read_old_values(npz: Path) -> dict[str, tuple[np.ndarray, dict]]:
    """Set -> (instance ids, metric -> horizon -> values) of a schema-1 per-instance file."""
    try:
        with np.load(io.BytesIO(npz.read_bytes()), allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except (OSError, ValueError) as exc:
        raise ResultError(f"{npz}: unreadable per-instance values ({exc}); re-run the "
                          "predictor") from None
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

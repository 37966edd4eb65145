"""Records of schema 1 are rewritten in the current format from their own per-instance
values: each instance once, its pedestrian from the dataset, numbers and intervals
recomputed; a record of another build is refused."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from benchmark import metrics
from benchmark.data.format import open_dataset
from benchmark.errors import ResultError
from benchmark.results import SCHEMA_VERSION, read_record, read_table, record_path
from benchmark.upgrade import old_schema, upgrade_record
from tests.helpers import write_tiny_dataset
from tests.records import make_record


def _old_record(dataset, results: Path, fingerprint: str | None = None) -> Path:
    """A schema-1 record of ``cv`` on ``dataset``: every set a copy of its instances' values
    in float64, no pedestrian ids, as pedbench wrote them before."""
    ids = dataset.split("test").instance_ids
    rows = {"full": np.arange(len(ids)),
            "motion_changes": dataset.evaluation_rows("motion_changes")}
    rng = np.random.default_rng(0)
    values = {m: {h: rng.random(len(ids)) for h in ("1.0", "2.0", "3.0")}
              for m in ("RMS", "ADE", "FDE")}
    arrays = {}
    for subset, r in rows.items():
        arrays[f"{subset}/instance_id"] = ids[r]
        for m, by_h in values.items():
            for h, v in by_h.items():
                arrays[f"{subset}/{m}/{h}"] = v[r]
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    record = make_record("cv", {m: [0.1, 0.2, 0.3] for m in values}, dataset=dataset.name,
                         fingerprint=fingerprint or dataset.fingerprint,
                         n=(len(ids), len(rows["motion_changes"])))
    record["schema"] = 1
    path = record_path(results, dataset.name, "cv")
    path.parent.mkdir(parents=True)
    path.with_name("cv.instances.npz").write_bytes(buffer.getvalue())
    import hashlib

    record["per_instance"] = {"file": "cv.instances.npz",
                              "sha256": hashlib.sha256(buffer.getvalue()).hexdigest()}
    path.write_text(json.dumps(record))
    return path


def test_an_old_record_is_rewritten_from_its_own_values(tmp_path):
    dataset = open_dataset(write_tiny_dataset(
        tmp_path / "ds", crop_size=None, counts={"train": 8, "val": 4, "test": 40}))
    path = _old_record(dataset, tmp_path / "results")
    assert old_schema(path)
    with pytest.raises(ResultError, match="schema 1"):
        read_record(path)
    upgrade_record(path, dataset)
    record = read_record(path)
    table = read_table(path, record)
    assert record.schema == SCHEMA_VERSION and not old_schema(path)
    np.testing.assert_array_equal(table.pedestrian_ids, dataset.split("test").pedestrian_ids)
    rms = table.of_set("motion_changes").of("RMS", "3.0")
    assert record.evaluations["motion_changes"].value("RMS", "3.0") == pytest.approx(
        metrics.aggregate("RMS", np.asarray(rms, np.float64)))
    changes = dataset.evaluation_rows("motion_changes")
    assert record.evaluations["motion_changes"].pedestrians == len(
        set(dataset.split("test").pedestrian_ids[changes].tolist())) > 0


def test_a_record_of_another_build_is_refused(tmp_path):
    dataset = open_dataset(write_tiny_dataset(tmp_path / "ds", crop_size=None))
    path = _old_record(dataset, tmp_path / "results", fingerprint="0" * 64)
    with pytest.raises(ResultError, match="fingerprint 000000000000"):
        upgrade_record(path, dataset)

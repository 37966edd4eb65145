"""Records of schemas 1 and 2 are rewritten in the current format from their own per-instance
values: each instance once with its pedestrian (from the dataset for schema 1), numbers and
intervals recomputed; a schema-1 record of another build is refused."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from benchmark import metrics
from benchmark.data.format import open_dataset
from benchmark.errors import ResultError
from benchmark.results import SCHEMA_VERSION, read_record, read_table, record_path, stored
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


def _schema_2_record(results: Path) -> tuple[Path, np.ndarray]:
    """A schema-2 record of a two-mode predictor: its npz holds each instance once with its
    pedestrian, the sets as rows, float32 values, the mode weights and closest modes."""
    n = 30
    rng = np.random.default_rng(1)
    values = {m: {h: rng.random(n).astype(np.float32) for h in ("1.0", "2.0", "3.0")}
              for m in ("predRMS", "minADE", "minFDE", "expRMS")}
    weights = np.tile(np.float32([0.3, 0.7]), (n, 1))
    identity = {"predictor": "mm", "seed": 0, "fingerprint": "f" * 64,
                "sets": {"full": n, "motion_changes": 10}}
    arrays = {"identity": np.array(json.dumps(identity)), "instance_id": np.arange(n),
              "pedestrian_id": np.arange(n) // 3,
              "set/motion_changes": np.arange(10, dtype=np.int32),
              "weights": weights, "closest": np.int16(np.arange(n) % 2)}
    arrays.update({f"value/{m}/{h}": v for m, by_h in values.items() for h, v in by_h.items()})
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    record = make_record("mm", {m: [0.5, 0.5, 0.5] for m in values}, fingerprint="f" * 64,
                         n=(n, 10))
    record["schema"] = 2
    path = record_path(results, record["dataset"]["name"], "mm")
    path.parent.mkdir(parents=True)
    path.with_name("mm.instances.npz").write_bytes(buffer.getvalue())
    import hashlib

    record["per_instance"] = {"file": "mm.instances.npz",
                              "sha256": hashlib.sha256(buffer.getvalue()).hexdigest()}
    path.write_text(json.dumps(record))
    return path, values["minADE"]["3.0"]


def test_a_schema_2_record_is_rewritten_without_its_dataset(tmp_path):
    path, min_ade = _schema_2_record(tmp_path / "results")
    assert old_schema(path) == 2
    with pytest.raises(ResultError, match="upgrade-records"):
        read_record(path)
    upgrade_record(path)
    record = read_record(path)
    table = read_table(path, record)
    assert record.schema == SCHEMA_VERSION and not old_schema(path)
    assert sorted(p.name for p in path.parent.iterdir()) == ["mm.instances.parquet", "mm.json"]
    np.testing.assert_array_equal(table.values["minADE"]["3.0"], stored(min_ade))
    assert record.evaluations["motion_changes"].value("minADE", "3.0") == pytest.approx(
        float(np.mean(stored(min_ade)[:10], dtype=np.float64)))
    assert record.full.pedestrians == 10
    assert record.full.calibration is not None and record.full.calibration.ece_ci95 is not None

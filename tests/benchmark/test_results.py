"""Result records: layout validation, atomic storage, per-instance arrays, fingerprints."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmark.errors import ResultError
from benchmark.results import (
    check_dataset,
    instances_path,
    load_records,
    read_instances,
    read_record,
    record_path,
    validate_record,
    write_record,
)
from tests.records import calibration_block, make_record


def _instances(n: int = 4) -> dict:
    ids = np.arange(n, dtype=np.int64)
    return {"full": {"instance_id": ids, "RMS/1.0": np.linspace(0, 1, n)},
            "motion_changes": {"instance_id": ids[:2], "RMS/1.0": np.ones(2)}}


def test_round_trip(tmp_path):
    record = make_record("cv", {"RMS": [0.2, 0.5, 0.8]})
    path = record_path(tmp_path, "synthetic", "cv")
    write_record(path, record, _instances())
    back = read_record(path)
    assert back["evaluations"] == record["evaluations"]
    arrays = read_instances(path, back)
    np.testing.assert_array_equal(arrays["full"]["RMS/1.0"], np.linspace(0, 1, 4))
    assert [p.name for p, _ in load_records(tmp_path)] == ["cv.json"]
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        pytest.param(lambda r: r.pop("schema"), "'schema' is missing", id="no-schema"),
        pytest.param(lambda r: r.update(schema=99), "schema 99", id="future-schema"),
        pytest.param(lambda r: r["predictor"].pop("version"), "predictor.'version'",
                     id="no-version"),
        pytest.param(lambda r: r["evaluations"].pop("motion_changes"), "motion_changes",
                     id="no-motion-changes"),
        pytest.param(lambda r: r["evaluations"]["full"]["metrics"]["RMS"].update({"3": 1.0}),
                     "horizon key '3'", id="bad-horizon-key"),
        pytest.param(lambda r: r["evaluations"]["full"]["metrics"]["RMS"].update({"1.0": "x"}),
                     "not a number", id="non-numeric"),
        pytest.param(lambda r: r["evaluations"]["full"]["ci95"]["RMS"].update({"1.0": [1]}),
                     "not [lo, hi]", id="bad-interval"),
        pytest.param(lambda r: r["evaluations"]["full"]["ci95"].pop("RMS"), "ci95.'RMS'",
                     id="no-interval"),
    ],
)
def test_invalid_records_are_refused_naming_the_field(mutate, message):
    record = make_record("cv", {"RMS": [0.2, 0.5, 0.8]})
    mutate(record)
    with pytest.raises(ResultError, match="rec.json") as info:
        validate_record(record, source="rec.json")
    assert message in str(info.value)


def test_corrupt_files_are_refused(tmp_path):
    path = record_path(tmp_path, "synthetic", "cv")
    write_record(path, make_record("cv", {"RMS": [0.2, 0.5, 0.8]}), _instances())
    npz = instances_path(path)
    data = bytearray(npz.read_bytes())
    data[len(data) // 2] ^= 0xFF
    npz.write_bytes(bytes(data))
    with pytest.raises(ResultError, match="does not match the SHA-256"):
        read_instances(path, read_record(path))
    path.write_text("{not json")
    with pytest.raises(ResultError, match="not valid JSON"):
        read_record(path)


def test_fingerprint_mismatch_is_refused():
    record = make_record("cv", {"RMS": [0.2, 0.5, 0.8]}, fingerprint="a" * 64)
    check_dataset(record, "synthetic", "a" * 64, "rec.json")
    with pytest.raises(ResultError, match="rebuilt or changed"):
        check_dataset(record, "synthetic", "b" * 64, "rec.json")


def test_non_finite_values_are_stored_as_null(tmp_path):
    record = make_record("dipa", {"NLL": [None, 1.0, 2.0]})
    path = record_path(tmp_path, "synthetic", "dipa")
    write_record(path, record, _instances())
    assert json.loads(path.read_text())["evaluations"]["full"]["metrics"]["NLL"]["1.0"] is None


def test_names_that_are_not_file_names_are_refused(tmp_path):
    with pytest.raises(ResultError, match="file name"):
        record_path(tmp_path, "../etc", "cv")


def _three_sets() -> dict:
    def cal() -> dict:
        return calibration_block(0.1, [5, 0, 0, 0, 0, 0, 0, 0, 0, 5],
                                 [0.05] + [None] * 8 + [0.95], [0.0] + [None] * 8 + [1.0])

    return make_record("dipa", {"predRMS": [0.2, 0.5, 0.8]},
                       extra_sets={"initiation": (7, {"predRMS": [0.3, 0.6, 0.9]}),
                                   "late_start": (0, {"predRMS": [None, None, None]})},
                       calibration={"full": cal(), "initiation": cal(), "late_start": None})


def test_further_evaluation_sets_and_calibration_are_valid():
    validate_record(_three_sets(), source="rec.json")
    validate_record(make_record("dipa", {"predRMS": [0.2, 0.5, 0.8]}), source="old.json")


def _bins(r: dict) -> dict:
    return r["evaluations"]["full"]["calibration"]["bins"]


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        pytest.param(lambda r: r["evaluations"]["initiation"].pop("n"),
                     "evaluations.initiation.'n' is missing", id="extra-set-no-n"),
        pytest.param(lambda r: r["evaluations"]["initiation"]["metrics"]["predRMS"].update(
                     {"1": 0.1}), "horizon key '1'", id="extra-set-bad-horizon"),
        pytest.param(lambda r: r["evaluations"]["late_start"].update(n=-1), "negative",
                     id="negative-n"),
        pytest.param(lambda r: r["evaluations"]["full"].update(calibration=[]), "null or an object",
                     id="calibration-not-object"),
        pytest.param(lambda r: r["evaluations"]["full"]["calibration"].update(horizon=3.0),
                     "horizon is 3.0", id="calibration-horizon"),
        pytest.param(lambda r: r["evaluations"]["full"]["calibration"].update(ece=1.5),
                     "ece is 1.5", id="ece-out-of-range"),
        pytest.param(lambda r: _bins(r)["accuracy"].pop(), "one length", id="ragged-bins"),
        pytest.param(lambda r: _bins(r)["count"].__setitem__(0, 0.5), "counts",
                     id="fractional-count"),
        pytest.param(lambda r: _bins(r)["confidence"].__setitem__(0, "x"), "fractions or null",
                     id="non-numeric-confidence"),
    ],
)
def test_bad_further_sets_and_calibration_are_refused(mutate, message):
    record = _three_sets()
    mutate(record)
    with pytest.raises(ResultError, match="rec.json") as info:
        validate_record(record, source="rec.json")
    assert message in str(info.value)

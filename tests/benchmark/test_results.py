"""Result records: the typed record and its JSON, layout validation, atomic storage,
per-instance arrays, fingerprints."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from benchmark.errors import ResultError
from benchmark.fileio import dumps_json
from benchmark.results import (
    InstanceValues,
    check_dataset,
    instances_path,
    load_records,
    read_instances,
    read_record,
    record_path,
    validate_record,
    write_record,
)
from tests.records import calibration_block, make_record, typed

COMMITTED = sorted((Path(__file__).resolve().parents[2] / "leaderboard" / "records").glob(
    "*/*.json"))


def _instances(n: int = 4) -> dict[str, InstanceValues]:
    ids = np.arange(n, dtype=np.int64)
    return {"full": InstanceValues(ids, {"RMS": {"1.0": np.linspace(0, 1, n)}}),
            "motion_changes": InstanceValues(ids[:2], {"RMS": {"1.0": np.ones(2)}})}


def test_round_trip(tmp_path):
    record = typed(make_record("cv", {"RMS": [0.2, 0.5, 0.8]}))
    path = record_path(tmp_path, "synthetic", "cv")
    written = write_record(path, record, _instances())
    back = read_record(path)
    assert back == written and back.evaluations == record.evaluations
    assert back.per_instance.file == "cv.instances.npz"
    arrays = read_instances(path, back)
    assert list(arrays) == ["full", "motion_changes"]
    np.testing.assert_array_equal(arrays["full"].of("RMS", "1.0"), np.linspace(0, 1, 4))
    np.testing.assert_array_equal(arrays["motion_changes"].instance_ids, [0, 1])
    assert arrays["full"].metric_names == {"RMS"} and arrays["full"].horizons == ("1.0",)
    assert [p.name for p, _ in load_records(tmp_path)] == ["cv.json"]
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_committed_records_read_and_write_back_byte_for_byte(path: Path, tmp_path: Path):
    text = path.read_text(encoding="utf-8")
    record = read_record(path)
    assert dumps_json(record.to_json()) == text
    if not instances_path(path).is_file():  # the ETH/UCY folds are committed without them
        return
    # and through storage: the same values and the same JSON but for the npz file's hash
    instances = read_instances(path, record)
    copy = write_record(tmp_path / path.name, record, instances)
    again = read_instances(tmp_path / path.name, read_record(tmp_path / path.name))
    for subset, values in instances.items():
        np.testing.assert_array_equal(again[subset].instance_ids, values.instance_ids)
        assert again[subset].values.keys() == values.values.keys()
        for metric, by_h in values.values.items():
            for horizon, column in by_h.items():
                np.testing.assert_array_equal(again[subset].of(metric, horizon), column)
    assert replace(copy, per_instance=record.per_instance) == record


def test_fields_an_older_record_lacks_stay_absent_and_null_stays_null():
    old = make_record("dipa", {"predRMS": [0.2, 0.5, 0.8]})  # no seed, train_s, calibration
    old["evaluations"]["motion_changes"]["calibration"] = None
    record = typed(old)
    assert record.seed is None and record.runtime.train_s is None
    assert record.full.calibration is None and not record.calibrated
    assert record.to_json() == old
    assert "seed" in replace(record, seed=3).to_json()  # a given value is written


def test_values_and_horizons_are_read_by_name():
    record = typed(make_record("cv", {"RMS": [0.2, None, 0.8]},
                               extra_sets={"initiation": (7, {"RMS": [0.3, 0.6, 0.9]})}))
    assert record.sets == ("full", "motion_changes", "initiation")
    assert record.full.horizons == ("1.0", "2.0", "3.0") and record.is_unimodal
    assert record.value("initiation", "RMS", "3.0") == 0.9
    assert record.value("full", "RMS", "2.0") is None
    assert record.value("full", "predRMS", "1.0") is None
    assert record.value("late_start", "RMS", "1.0") is None
    assert record.full.metrics["RMS"]["1.0"].ci95 == pytest.approx((0.19, 0.21))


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
        pytest.param(lambda r: r["evaluations"]["full"]["ci95"]["RMS"].pop("3.0"),
                     "ci95.RMS has horizons", id="interval-horizons"),
        pytest.param(lambda r: r["evaluations"]["full"]["ci95"]["RMS"].update({"1.0": [0, "x"]}),
                     "not [lo, hi]", id="non-numeric-interval"),
        pytest.param(lambda r: r.update(seed="0"), "'seed' has the wrong type", id="seed-type"),
        pytest.param(lambda r: r["predictor"].update(inputs="positions"),
                     "predictor.'inputs' has the wrong type", id="inputs-type"),
        pytest.param(lambda r: r["runtime"].update(train_s="1 s"),
                     "runtime.'train_s' has the wrong type", id="train-s-type"),
        pytest.param(lambda r: r.update(per_instance={"file": "cv.instances.npz"}),
                     "per_instance.'sha256' is missing", id="per-instance-no-hash"),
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
    write_record(path, typed(make_record("cv", {"RMS": [0.2, 0.5, 0.8]})), _instances())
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
    record = typed(make_record("cv", {"RMS": [0.2, 0.5, 0.8]}, fingerprint="a" * 64))
    check_dataset(record, "synthetic", "a" * 64, "rec.json")
    with pytest.raises(ResultError, match="rebuilt or changed"):
        check_dataset(record, "synthetic", "b" * 64, "rec.json")


def test_non_finite_values_are_stored_as_null(tmp_path):
    record = typed(make_record("dipa", {"NLL": [None, 1.0, 2.0]}))
    path = record_path(tmp_path, "synthetic", "dipa")
    write_record(path, record, _instances())
    assert json.loads(path.read_text())["evaluations"]["full"]["metrics"]["NLL"]["1.0"] is None


@pytest.mark.parametrize("dataset, predictor", [
    ("../etc", "cv"), ("..", "cv"), ("synthetic", ".."), ("synthetic", ".hidden"),
    ("my set", "cv"), ("synthetic", "prédicteur"), ("", "cv"),
])
def test_names_that_are_not_file_names_are_refused(tmp_path, dataset, predictor):
    with pytest.raises(ResultError, match="cannot be used as a file name: it "):
        record_path(tmp_path, dataset, predictor)


def test_a_record_path_that_a_link_leads_out_of_the_results_folder_is_refused(tmp_path):
    results, elsewhere = tmp_path / "results", tmp_path / "elsewhere"
    elsewhere.mkdir()
    results.mkdir()
    (results / "synthetic").symlink_to(elsewhere)
    with pytest.raises(ResultError, match=r"result record .* lies outside .*results"):
        record_path(results, "synthetic", "cv")


def test_a_symlinked_results_folder_keeps_working(tmp_path):
    disk = tmp_path / "disk"
    disk.mkdir()
    (tmp_path / "results").symlink_to(disk)
    path = record_path(tmp_path / "results", "synthetic", "cv")
    write_record(path, typed(make_record("cv", {"RMS": [0.2, 0.5, 0.8]})), _instances())
    assert (disk / "synthetic" / "cv.json").is_file()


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

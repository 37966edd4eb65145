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
    VALUE_BITS,
    InstanceTable,
    check_dataset,
    instances_path,
    load_records,
    read_instances,
    read_record,
    read_table,
    record_path,
    stored,
    validate_record,
    write_record,
)
from tests.records import calibration_block, make_record, typed

COMMITTED = sorted((Path(__file__).resolve().parents[2] / "leaderboard" / "records").glob(
    "*/*.json"))


def _instances(n: int = 4) -> InstanceTable:
    ids = np.arange(n, dtype=np.int64)
    return InstanceTable(ids, ids // 2, {"RMS": {"1.0": stored(np.linspace(0, 1, n))}},
                         {"full": None, "motion_changes": np.array([0, 1])})


def test_stored_values_keep_value_bits_and_are_rounded_once():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.lognormal(0, 4, 10_000), -rng.lognormal(0, 4, 10_000)])
    kept = stored(x)
    assert kept.dtype == np.float32
    assert np.max(np.abs(kept / x.astype(np.float32) - 1)) <= 2.0 ** -VALUE_BITS
    np.testing.assert_array_equal(stored(kept), kept)
    assert abs(np.mean(kept / x - 1)) < 1e-6  # to nearest: no drift of a mean
    special = stored(np.array([0.0, np.inf, -np.inf, np.nan, 1.0]))
    np.testing.assert_array_equal(special, [0.0, np.inf, -np.inf, np.nan, 1.0])


def test_values_not_rounded_as_stored_are_refused(tmp_path):
    record = typed(make_record("cv", {"RMS": [0.2, 0.5, 0.8]}, n=(4, 2)))
    ids = np.arange(4, dtype=np.int64)
    raw = InstanceTable(ids, ids, {"RMS": {"1.0": np.float32([0.1, 0.2, 0.3, 1 / 3])}},
                        {"full": None, "motion_changes": np.array([0, 1])})
    with pytest.raises(ResultError, match=r"column 'value/RMS/1.0' is not rounded"):
        write_record(record_path(tmp_path, "synthetic", "cv"), record, raw)
    assert not list(tmp_path.rglob("*.*"))


def test_round_trip(tmp_path):
    record = typed(make_record("cv", {"RMS": [0.2, 0.5, 0.8]}, n=(4, 2)))
    path = record_path(tmp_path, "synthetic", "cv")
    written = write_record(path, record, _instances())
    back = read_record(path)
    assert back == written and back.evaluations == record.evaluations
    assert back.per_instance.file == "cv.instances.parquet"
    arrays = read_instances(path, back)
    assert list(arrays) == ["full", "motion_changes"]
    np.testing.assert_array_equal(arrays["full"].of("RMS", "1.0"),
                                  stored(np.linspace(0, 1, 4)))
    assert arrays["full"].of("RMS", "1.0").dtype == np.float32
    np.testing.assert_array_equal(arrays["motion_changes"].instance_ids, [0, 1])
    np.testing.assert_array_equal(arrays["motion_changes"].pedestrian_ids, [0, 0])
    np.testing.assert_array_equal(arrays["motion_changes"].of("RMS", "1.0"),
                                  stored(np.float32([0, 1 / 3])))
    assert arrays["full"].metric_names == {"RMS"} and arrays["full"].horizons == ("1.0",)
    assert [p.name for p, _ in load_records(tmp_path)] == ["cv.json"]
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".")]


def test_a_seed_has_its_own_file_and_the_name_must_match_the_record(tmp_path):
    """Seed s > 0 goes to <name>@seed-<s>.json; a file whose name stands for another
    predictor or seed than the record it holds is refused, naming both."""
    record = typed(make_record("dipa", {"predRMS": [0.2, 0.5, 0.8]}, n=(4, 2)))
    path = record_path(tmp_path, "synthetic", "dipa", 2)
    assert path.name == "dipa@seed-2.json"
    write_record(path, replace(record, seed=2), _instances())
    assert read_record(path).seed == 2
    (tmp_path / "synthetic" / "dipa.json").write_bytes(path.read_bytes())
    with pytest.raises(ResultError, match="stands for 'dipa' seed 0 but it holds the record "
                                          "of 'dipa' seed 2"):
        read_record(tmp_path / "synthetic" / "dipa.json")
    (tmp_path / "synthetic" / "app_net.json").mkdir()
    with pytest.raises(ResultError, match="is a folder"):
        read_record(tmp_path / "synthetic" / "app_net.json")


def test_per_instance_files_swapped_with_their_digests_are_refused(tmp_path):
    """The file carries its record's identity: swapping two predictors' per-instance files,
    and the hashes that name them, is refused naming what differs."""
    paths = {}
    for name in ("a", "b"):
        record = typed(make_record(name, {"RMS": [0.2, 0.5, 0.8]}, n=(4, 2)))
        paths[name] = record_path(tmp_path, "synthetic", name)
        write_record(paths[name], record, _instances())
    data = {n: json.loads(p.read_text()) for n, p in paths.items()}
    data["a"]["per_instance"], data["b"]["per_instance"] = (data["b"]["per_instance"],
                                                            data["a"]["per_instance"])
    paths["a"].write_text(json.dumps(data["a"]))
    with pytest.raises(ResultError, match="belongs to another record \\(predictor 'b'"):
        read_instances(paths["a"], read_record(paths["a"]))


def test_object_arrays_in_a_per_instance_file_are_refused(tmp_path):
    import hashlib
    import io

    path = record_path(tmp_path, "synthetic", "cv")
    record = write_record(path, typed(make_record("cv", {"RMS": [0.2, 0.5, 0.8]}, n=(4, 2))),
                          _instances())
    buffer = io.BytesIO()
    np.savez(buffer, identity=np.array([{"x": 1}], dtype=object))
    instances_path(path).write_bytes(buffer.getvalue())
    data = json.loads(path.read_text())
    data["per_instance"]["sha256"] = hashlib.sha256(buffer.getvalue()).hexdigest()
    path.write_text(json.dumps(data))
    with pytest.raises(ResultError, match="not a readable per-instance file"):
        read_instances(path, read_record(path))
    assert record.per_instance is not None


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: f"{p.parent.name}/{p.stem}")
def test_committed_records_read_and_write_back_byte_for_byte(path: Path, tmp_path: Path):
    text = path.read_text(encoding="utf-8")
    record = read_record(path)
    assert dumps_json(record.to_json()) == text
    # and through storage: the same values and the same bytes
    table = read_table(path, record)
    (tmp_path / "copy").mkdir()
    copy = write_record(tmp_path / "copy" / path.name, record, table)
    assert copy == record
    assert instances_path(tmp_path / "copy" / path.name).read_bytes() == \
        instances_path(path).read_bytes()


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
    write_record(path, typed(make_record("cv", {"RMS": [0.2, 0.5, 0.8]}, n=(4, 2))),
                 _instances())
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
    record = typed(make_record("dipa", {"NLL": [None, 1.0, 2.0]}, n=(4, 2)))
    path = record_path(tmp_path, "synthetic", "dipa")
    table = _instances()
    write_record(path, record, replace(table, values={"NLL": table.values["RMS"]}))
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

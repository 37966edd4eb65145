"""The reader trusts nothing it has not checked: manifest fields, hashes before reading,
dtypes and shapes against the manifest, finite positions and rows in range."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest

from benchmark import runner
from benchmark.cli import main
from benchmark.data import format as format_module
from benchmark.data import verified
from benchmark.data.content import file_hashes
from benchmark.data.format import DatasetWriter, SplitArrays, open_dataset
from benchmark.errors import DatasetError
from tests.helpers import write_tiny_dataset


def content_hash(path: Path) -> str:
    """The content hash of a file, or its bytes' hash where it no longer has content."""
    try:
        return file_hashes(path)[1]
    except DatasetError:
        return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture()
def ds(tmp_path) -> Path:
    return write_tiny_dataset(tmp_path / "ds", subsets={"initiation": [1, 4, 9]})


def reseal(path: Path, **fields) -> None:
    """Make the manifest agree with the files as they are now (and set ``fields``), as a
    careless tool would: only the checks beyond the hashes can then catch a problem."""
    manifest = json.loads((path / "manifest.json").read_text())
    for rel in manifest["files"]:
        data = (path / rel).read_bytes()
        manifest["files"][rel] = {"sha256": hashlib.sha256(data).hexdigest(),
                                  "content_sha256": content_hash(path / rel), "bytes": len(data)}
    manifest.update(fields)
    (path / "manifest.json").write_text(json.dumps(manifest))


def flip(path: Path, position: int, bit: int = 0x01) -> None:
    data = bytearray(path.read_bytes())
    data[position] ^= bit
    path.write_bytes(bytes(data))


def age(path: Path, seconds: float = 60.0) -> None:
    """Date every file of a dataset back, as if it had been written a while ago."""
    for file in path.rglob("*"):
        stat = file.stat()
        then = stat.st_mtime_ns - int(seconds * 1e9)
        os.utime(file, ns=(then, then))


# --- bytes that differ from the manifest are never scored ----------------------------------


def test_a_flipped_last_byte_stops_the_run_and_writes_no_record(ds, tmp_path, capsys):
    flip(ds / "splits/test/history.npy", -1)
    dataset = open_dataset(ds)  # same size: opening still works
    with pytest.raises(DatasetError, match=r"splits/test/history\.npy: contents differ from "
                                           r"the SHA-256 in the manifest"):
        _ = dataset.split("test").history
    results = tmp_path / "results"
    code = main(["--no-progress", "run", "--predictor", "cv", "--dataset", str(ds),
                 "--results", str(results)])
    err = capsys.readouterr().err
    assert code == 1 and "history.npy: contents differ" in err and len(err.splitlines()) == 1
    assert not list(results.rglob("*.json"))


@pytest.mark.parametrize("rel", ["splits/test/future.npy", "splits/test/motion_changes.npy",
                                 "splits/test/initiation.npy", "crops.npy", "keypoints.npy",
                                 "views.npy", "splits/train/crop_index.npy", "tracks.parquet"])
def test_every_file_is_hash_checked_before_it_is_read(ds, rel):
    flip(ds / rel, -1)
    dataset = open_dataset(ds)
    read = {
        "splits/test/future.npy": lambda: dataset.split("test").future,
        "splits/test/motion_changes.npy": lambda: dataset.evaluation_rows("motion_changes"),
        "splits/test/initiation.npy": lambda: dataset.evaluation_rows("initiation"),
        "crops.npy": lambda: dataset.crops,
        "keypoints.npy": lambda: dataset.keypoints,
        "views.npy": lambda: dataset.views,
        "splits/train/crop_index.npy": lambda: dataset.split("train").crop_index,
        "tracks.parquet": lambda: dataset.table("tracks"),
    }[rel]
    with pytest.raises(DatasetError, match=f"{rel}: contents differ from the SHA-256"):
        read()


def test_a_passed_check_is_remembered_until_the_file_changes(ds, monkeypatch):
    age(ds)
    open_dataset(ds).check_readable("test", frozenset({"crops"}))
    hashed: list[str] = []
    real = format_module.sha256_file
    monkeypatch.setattr(format_module, "sha256_file",
                        lambda path: hashed.append(Path(path).name) or real(path))
    again = open_dataset(ds)
    again.check_readable("test", frozenset({"crops"}))
    assert hashed == []  # a rerun hashes nothing, not even the crops
    flip(ds / "crops.npy", -1)  # same size, new modification time
    with pytest.raises(DatasetError, match="crops.npy: contents differ"):
        _ = open_dataset(ds).crops
    assert hashed == ["crops.npy"]


def test_a_just_written_file_is_not_remembered(ds):
    """A write in the same clock tick as the check would keep the modification time."""
    _ = open_dataset(ds).split("test").history
    store = verified._store(ds)
    files = json.loads(store.read_text())["files"] if store.exists() else {}
    assert "splits/test/history.npy" not in files


def test_a_built_dataset_starts_with_its_settled_files_remembered(tmp_path, monkeypatch):
    monkeypatch.setattr(verified, "SETTLE_NS", 0)
    path = write_tiny_dataset(tmp_path / "ds")
    store = json.loads(verified._store(path).read_text())
    assert set(store["files"]) == set(open_dataset(path).manifest["files"])
    assert verified.passed(path, "crops.npy", open_dataset(path).manifest["files"]["crops.npy"]
                           ["sha256"])


def test_the_store_is_outside_the_dataset_and_verify_ignores_it(ds):
    age(ds)
    dataset = open_dataset(ds)
    assert dataset.verify() == []
    assert verified._store(ds).is_file() and not str(verified._store(ds)).startswith(str(ds))
    assert dataset.verify() == []


def test_a_damaged_store_is_ignored(ds):
    age(ds)
    _ = open_dataset(ds).split("test").history
    verified._store(ds).write_text("{not json")
    assert open_dataset(ds).split("test").history.shape == (48, 10, 2)


# --- shapes, dtypes and manifest fields -----------------------------------------------------


def test_a_resealed_array_of_another_shape_is_refused(ds):
    np.save(ds / "splits/test/history.npy", np.zeros((48, 5, 2)))
    reseal(ds)
    with pytest.raises(DatasetError, match=r"history\.npy: float64 array of shape \(48, 5, 2\), "
                                           r"but the manifest implies float64 \(48, 10, 2\) = "
                                           r"\(counts\['test'\], history_steps, 2\)"):
        _ = open_dataset(ds).split("test").history
    problems = open_dataset(ds).verify()
    assert len(problems) == 1 and "splits/test/history.npy" in problems[0]


def test_a_resealed_array_of_another_dtype_is_refused(ds):
    np.save(ds / "splits/val/instance_id.npy", np.arange(16, dtype=np.int32))
    reseal(ds)
    with pytest.raises(DatasetError, match=r"int32 array of shape \(16,\), but the manifest "
                                           r"implies int64"):
        _ = open_dataset(ds).split("val").instance_ids


def test_a_manifest_history_steps_that_disagrees_with_the_arrays(ds):
    reseal(ds, history_steps=8)
    dataset = open_dataset(ds)
    with pytest.raises(DatasetError, match=r"shape \(64, 10, 2\), but the manifest implies "
                                           r"float64 \(64, 8, 2\) = \(counts\['train'\], "
                                           r"history_steps, 2\)"):
        _ = dataset.split("train").history
    assert any("history_steps" in p for p in dataset.verify())


def test_a_count_that_disagrees_with_the_arrays(ds):
    manifest = json.loads((ds / "manifest.json").read_text())
    reseal(ds, counts={**manifest["counts"], "test": 47})
    with pytest.raises(DatasetError, match=r"counts\['test'\]"):
        open_dataset(ds).check_readable("test")


@pytest.mark.parametrize(("field", "value", "message"), [
    ("rate_hz", "fast", "field 'rate_hz' must be a positive number of samples per second, "
                        "got 'fast'"),
    ("rate_hz", 0, "field 'rate_hz' must be a positive number"),
    ("horizons_s", None, "field 'horizons_s' must be a non-empty list of positive seconds, "
                         "got None"),
    ("horizons_s", [1.05], "field 'horizons_s': horizon 1.05 s is not one of the 30 future"),
    ("future_steps", "30", "field 'future_steps' must be a whole number >= 1, got '30'"),
    ("history_steps", -1, "field 'history_steps' must be a whole number >= 1, got -1"),
    ("history_steps", True, "field 'history_steps' must be a whole number >= 1, got True"),
    ("crop_size", 16.0, "field 'crop_size' must be null or a whole number of pixels"),
    ("name", "", "field 'name' must be a non-empty string"),
    ("counts", {"train": 64, "val": 16}, "field 'counts' must be an object with whole numbers "
                                         ">= 0 for train, val, test and each evaluation set"),
    ("counts", {"train": 64, "val": -16, "test": 48}, "field 'counts'"),
    ("subsets", {"../../x": {}}, "field 'subsets' must be an object of evaluation-set name"),
    ("files", {"../crops.npy": {"sha256": "0" * 64, "bytes": 1}}, "field 'files' must be"),
    ("files", {"crops.npy": {"sha256": "nothex", "bytes": 1}}, "field 'files' must be"),
    ("files", {}, "field 'files' lists no 'splits/train/history.npy'"),
])
def test_manifest_fields_of_the_wrong_type_or_range_are_one_sentence(ds, field, value,
                                                                     message):
    manifest = json.loads((ds / "manifest.json").read_text())
    manifest[field] = value
    (ds / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError) as error:
        open_dataset(ds)
    assert message in str(error.value) and str(error.value).startswith(str(ds / "manifest.json"))
    assert str(error.value).endswith("rebuild the dataset")


def test_info_and_run_say_which_manifest_field_is_wrong(ds, capsys):
    manifest = json.loads((ds / "manifest.json").read_text())
    (ds / "manifest.json").write_text(json.dumps({**manifest, "rate_hz": "fast"}))
    for verb in (["info", str(ds)], ["run", "--predictor", "cv", "--dataset", str(ds)]):
        assert main(["--no-progress", *verb]) == 1
        err = capsys.readouterr().err
        assert "field 'rate_hz' must be a positive number" in err and "Traceback" not in err


def test_every_flipped_npy_header_byte_is_a_dataset_error(ds):
    """Even with a manifest resealed over the damage (so the hash passes), a damaged header is
    one sentence: numpy raises ValueError, SyntaxError or tokenize.TokenError for them."""
    target = ds / "splits/test/future.npy"
    clean = target.read_bytes()
    outcomes = set()
    for position in range(128):
        for bit in (0x01, 0x10, 0x80):
            data = bytearray(clean)
            data[position] ^= bit
            target.write_bytes(bytes(data))
            reseal(ds)
            try:
                future = open_dataset(ds).split("test").future
            except DatasetError as exc:
                outcomes.add("refused")
                assert "future.npy" in str(exc)
            else:  # a flip in the header's padding changes nothing
                outcomes.add("read")
                np.testing.assert_array_equal(future, np.load(ds / "splits/test/future.npy"))
    assert outcomes == {"refused", "read"}


# --- values ----------------------------------------------------------------------------------


@pytest.mark.parametrize(("split", "field", "value"), [
    ("test", "future", np.nan), ("test", "history", np.inf), ("train", "future", -np.inf)])
def test_a_non_finite_position_is_refused_naming_file_and_instance(ds, split, field, value):
    rel = f"splits/{split}/{field}.npy"
    array = np.load(ds / rel)
    array[3, 5, 1] = value
    np.save(ds / rel, array)
    reseal(ds)
    instance = int(np.load(ds / f"splits/{split}/instance_id.npy")[3])
    with pytest.raises(DatasetError, match=rf"{rel}: instance {instance} \(row 3\) has a "
                                           rf"non-finite position \({value} at step 5\)"):
        open_dataset(ds).check_readable(split)


def test_the_writer_refuses_non_finite_positions(tmp_path):
    future = np.zeros((2, 30, 2))
    future[1, 29, 0] = np.nan
    arrays = SplitArrays(np.zeros((2, 10, 2)), future, np.full((2, 10), -1, np.int64),
                         np.array([7, 8]), np.array([0, 1]))
    with DatasetWriter(tmp_path / "ds", name="x") as writer:
        with pytest.raises(DatasetError, match=r"split 'test': future of instance 8 \(row 1\) "
                                               "is not finite"):
            writer.write_split("test", arrays)
    assert not (tmp_path / "ds").exists()


@pytest.mark.parametrize(("rel", "rows", "message"), [
    ("splits/test/motion_changes.npy", [0, 3, 48],
     r"row index 48 at position 2 is outside 0\.\.47, the rows of the test split"),
    ("splits/test/initiation.npy", [-1, 2], r"row index -1 at position 0 is outside 0\.\.47"),
    ("splits/test/initiation.npy", [4, 2, 9], "rows must be sorted and distinct, but row 2 "
                                              "follows 4"),
])
def test_evaluation_set_rows_out_of_range_are_refused(ds, rel, rows, message, capsys):
    np.save(ds / rel, np.asarray(rows, dtype=np.int64))
    manifest = json.loads((ds / "manifest.json").read_text())
    name = Path(rel).stem
    reseal(ds, counts={**manifest["counts"], name: len(rows)})
    with pytest.raises(DatasetError, match=message):
        open_dataset(ds).evaluation_rows(name)
    assert main(["--no-progress", "run", "--predictor", "cv", "--dataset", str(ds),
                 "--results", str(ds.parent / "results")]) == 1
    err = capsys.readouterr().err
    assert "outside" in err or "sorted" in err
    assert "IndexError" not in err and len(err.splitlines()) == 1


def test_crop_rows_out_of_range_are_refused(ds):
    index = np.load(ds / "splits/val/crop_index.npy")
    index[2, 1] = 10**6
    np.save(ds / "splits/val/crop_index.npy", index)
    reseal(ds)
    with pytest.raises(DatasetError, match=r"crop_index\.npy: row index 1000000 at position 21 "
                                           r"is outside 0\.\.1279, the rows of crops\.npy"):
        _ = open_dataset(ds).split("val").crop_index


@pytest.mark.parametrize("rel", ["views.npy", "keypoints.npy"])
def test_non_finite_views_and_keypoints_are_refused(ds, rel):
    array = np.load(ds / rel)
    array[7, 1] = np.nan
    np.save(ds / rel, array)
    reseal(ds)
    dataset = open_dataset(ds)
    with pytest.raises(DatasetError, match=rf"{rel}: crop row 7 has non-finite|{rel}: crop row "
                                           r"7 has a non-finite"):
        _ = dataset.keypoints if rel == "keypoints.npy" else dataset.views


def test_a_run_checks_the_test_split_before_training(ds, monkeypatch):
    """A damaged test file is found before any training time is spent."""
    flip(ds / "splits/test/future.npy", -1)
    trained = []
    monkeypatch.setattr(runner, "checkpoint_for", lambda *args: trained.append(1))
    with pytest.raises(DatasetError, match="future.npy: contents differ"):
        runner.run(runner.RunConfig(predictor="cv", dataset=ds, results_dir=ds.parent / "r",
                                    progress=False))
    assert trained == []

"""``pedbench export``: exactly what History holds, and for the test split nothing that
gives the future away: no future, no evaluation-set membership, no pedestrian or track id,
no track order."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from benchmark.data.format import open_dataset
from benchmark.exchange import export
from benchmark.exchange.export import ExportError, export_split, opaque_ids
from tests.helpers import write_tiny_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """Crops, keypoints, views, and an extra evaluation set."""
    path = tmp_path_factory.mktemp("export") / "tiny"
    return open_dataset(write_tiny_dataset(path, subsets={"initiation": [1, 5, 9]}))


@pytest.fixture(scope="module")
def exported(dataset, tmp_path_factory) -> Path:
    return export_split(dataset, tmp_path_factory.mktemp("out") / "export", progress=False)


def _rows(dataset, folder: Path) -> np.ndarray:
    """The dataset's test row of each exported row, by pedbench's own map of the ids."""
    ids = pd.read_parquet(folder / "index.parquet")["instance_id"].to_numpy()
    known = opaque_ids(dataset.fingerprint, dataset.split("test").instance_ids)
    at = {int(i): row for row, i in enumerate(known)}
    return np.array([at[int(i)] for i in ids])


def test_the_export_holds_what_history_holds_row_for_row(dataset, exported):
    test = dataset.split("test")
    rows = _rows(dataset, exported)
    history = test.history_batch(rows, frozenset({"positions", "crops", "keypoints", "views"}))
    index = np.load(exported / "crop_index.npy")
    crops, keypoints, views = (np.load(exported / f"{n}.npy")
                               for n in ("crops", "keypoints", "views"))
    np.testing.assert_array_equal(np.load(exported / "positions.npy"), history.positions)
    np.testing.assert_array_equal(np.load(exported / "timestamps.npy"), history.timestamps)
    np.testing.assert_array_equal(np.load(exported / "future_timestamps.npy"),
                                  history.future_timestamps)
    np.testing.assert_array_equal(crops[index], history.crops)
    np.testing.assert_array_equal(keypoints[index], history.keypoints)
    np.testing.assert_array_equal(views[index], history.views)
    assert len(crops) == len(np.unique(test.crop_index))  # each used crop once
    manifest = json.loads((exported / "export.json").read_text())
    assert manifest["dataset"] == {"name": "tiny", "fingerprint": dataset.fingerprint}
    assert (manifest["split"], manifest["instances"], manifest["crops"]) == ("test", 48, 480)
    assert manifest["inputs"] == ["crops", "keypoints", "positions", "views"]


def test_the_test_export_has_no_future_set_membership_or_pedestrian(dataset, exported):
    test = dataset.split("test")
    names = sorted(p.name for p in exported.iterdir())
    assert names == ["crop_index.npy", "crops.npy", "export.json", "future_timestamps.npy",
                     "index.parquet", "keypoints.npy", "positions.npy", "timestamps.npy",
                     "views.npy"]
    index = pd.read_parquet(exported / "index.parquet")
    assert list(index.columns) == ["instance_id"]
    ids = index["instance_id"].to_numpy()
    assert not np.isin(ids, np.concatenate([test.instance_ids, test.track_ids,
                                            test.pedestrian_ids])).any()
    future = test.future.reshape(-1)
    future = future[~np.isin(future, test.history)]  # a standing walker's future is its past
    for name in names:
        if name.endswith(".npy") and name != "crops.npy":
            values = np.load(exported / name).reshape(-1)
            assert not np.isin(future, values).any(), name  # no coordinate of a future
    text = (exported / "export.json").read_text()
    for word in ("motion_changes", "initiation", "future.npy", "pedestrian", "track"):
        assert word not in text


def test_instances_are_in_a_deterministic_order_that_is_not_the_tracks(dataset, exported,
                                                                       tmp_path):
    rows = _rows(dataset, exported)
    assert sorted(rows) == list(range(48))
    assert np.mean(np.diff(rows) == 1) < 0.1  # neighbours in the export are not in the data
    again = export_split(dataset, tmp_path / "again", progress=False)
    for path in exported.iterdir():
        assert (again / path.name).read_bytes() == path.read_bytes(), path.name


def test_train_and_val_exports_carry_the_future_and_pedestrians_for_training(dataset, tmp_path):
    out = export_split(dataset, tmp_path / "train", split="train", inputs=["positions"],
                       progress=False)
    assert sorted(p.name for p in out.iterdir()) == [
        "export.json", "future.npy", "future_timestamps.npy", "index.parquet",
        "positions.npy", "timestamps.npy"]
    train = dataset.split("train")
    ids = pd.read_parquet(out / "index.parquet")
    rows = np.searchsorted(np.sort(opaque_ids(dataset.fingerprint, train.instance_ids)),
                           ids["instance_id"])
    order = np.argsort(opaque_ids(dataset.fingerprint, train.instance_ids))[rows]
    np.testing.assert_array_equal(np.load(out / "future.npy"), train.future[order])
    np.testing.assert_array_equal(ids["pedestrian_id"], train.pedestrian_ids[order])


def test_a_dataset_without_crops_exports_positions_only(tmp_path):
    plain = open_dataset(write_tiny_dataset(tmp_path / "plain", crop_size=None))
    out = export_split(plain, tmp_path / "out", progress=False)
    assert "crops.npy" not in {p.name for p in out.iterdir()}
    assert "crop_index.npy" not in {p.name for p in out.iterdir()}
    with pytest.raises(ExportError, match=r"dataset 'tiny' has no crops; it has positions"):
        export_split(plain, tmp_path / "out2", inputs=["crops"], progress=False)


def test_opaque_ids_are_distinct_keyed_by_the_fingerprint_and_stable():
    ids = np.arange(200_000, dtype=np.int64)
    one = opaque_ids("a" * 64, ids)
    assert len(np.unique(one)) == len(ids) and one.min() >= 0
    np.testing.assert_array_equal(one, opaque_ids("a" * 64, ids))
    assert not np.isin(opaque_ids("b" * 64, ids), one).any()
    assert not np.all(np.diff(one) > 0)


def test_out_must_be_empty_new_or_an_earlier_export(dataset, exported, tmp_path):
    other = tmp_path / "notes"
    other.mkdir()
    (other / "mine.txt").write_text("keep me")
    with pytest.raises(ExportError, match=r"neither empty nor a pedbench export.*choose "
                                          "another --out or empty it"):
        export_split(dataset, other, progress=False)
    assert (other / "mine.txt").read_text() == "keep me"
    file = tmp_path / "file"
    file.write_text("x")
    with pytest.raises(ExportError, match="is a file"):
        export_split(dataset, file, progress=False)
    previous = export_split(dataset, tmp_path / "previous", inputs=["positions"],
                            progress=False)
    (previous / "mine.txt").write_text("keep me")
    with pytest.raises(ExportError, match=r"holds 1 file\(s\) pedbench did not write there "
                                          r"\(mine.txt\)"):
        export_split(dataset, previous, progress=False)
    (previous / "mine.txt").unlink()
    export_split(dataset, previous, progress=False)  # an earlier export is replaced
    assert (previous / "crops.npy").is_file()


def test_a_failed_export_leaves_nothing_behind(dataset, tmp_path, monkeypatch):
    def broken(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(export, "_write_crop_table", broken)
    with pytest.raises(OSError):
        export_split(dataset, tmp_path / "out", progress=False)
    assert list(tmp_path.iterdir()) == []

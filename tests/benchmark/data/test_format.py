"""The on-disk dataset format: round trip, integrity checks, atomic writes, subsets."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmark.data.format import (
    DatasetWriter,
    SplitArrays,
    dataset_name,
    open_dataset,
    step_times,
)
from benchmark.data.subsets import constant_velocity_ade, motion_changes
from benchmark.errors import DatasetError
from tests.helpers import write_tiny_dataset


def test_round_trip_and_lazy_inputs(tiny_dataset):
    ds = open_dataset(tiny_dataset)
    assert ds.horizon_steps == [10, 20, 30]
    np.testing.assert_allclose(ds.timestamps, np.arange(-9, 1) / 10)
    np.testing.assert_allclose(ds.future_timestamps, np.arange(1, 31) / 10)
    test = ds.split("test")
    positions_only, _ = next(test.batches(5))
    assert positions_only.crops is None and positions_only.keypoints is None
    full, future = next(test.batches(5, inputs=frozenset({"positions", "crops", "keypoints"})))
    assert full.crops.shape == (5, 10, 16, 16, 3) and full.crops.dtype == np.uint8
    assert full.keypoints.shape == (5, 10, 17, 3)
    np.testing.assert_array_equal(full.crops[2, 4], ds.crops[test.crop_index[2, 4]])
    assert future.shape == (5, 30, 2)
    assert isinstance(ds.crops, np.memmap)


def test_same_inputs_same_fingerprint_and_different_inputs_differ(tmp_path):
    a = open_dataset(write_tiny_dataset(tmp_path / "a", seed=3))
    b = open_dataset(write_tiny_dataset(tmp_path / "b", seed=3))
    c = open_dataset(write_tiny_dataset(tmp_path / "c", seed=4))
    assert a.fingerprint == b.fingerprint != c.fingerprint


@pytest.mark.parametrize("victim", ["crops.npy", "splits/train/history.npy", "tracks.parquet",
                                    "keypoints.npy", "splits/test/motion_changes.npy"])
def test_verify_names_a_flipped_byte_in_any_file(tmp_path, victim):
    path = write_tiny_dataset(tmp_path / "ds")
    target = path / victim
    data = bytearray(target.read_bytes())
    data[len(data) // 2] ^= 0x10
    target.write_bytes(bytes(data))
    problems = open_dataset(path).verify()
    assert len(problems) == 1 and victim in problems[0] and "SHA-256" in problems[0]


def test_truncated_missing_and_foreign_files(tmp_path):
    path = write_tiny_dataset(tmp_path / "ds")
    (path / "stray.txt").write_text("hello")
    assert any("foreign" in p for p in open_dataset(path).verify())
    crops = path / "crops.npy"
    crops.write_bytes(crops.read_bytes()[:-100])
    with pytest.raises(DatasetError, match=r"crops\.npy.*truncated"):
        open_dataset(path)
    crops.unlink()
    with pytest.raises(DatasetError, match=r"crops\.npy.*missing"):
        open_dataset(path)


def test_foreign_or_old_manifest_is_refused(tmp_path):
    path = write_tiny_dataset(tmp_path / "ds")
    manifest = json.loads((path / "manifest.json").read_text())
    (path / "manifest.json").write_text(json.dumps({**manifest, "format_version": 99}))
    with pytest.raises(DatasetError, match="format version 99"):
        open_dataset(path)
    (path / "manifest.json").write_text("[1, 2]")
    with pytest.raises(DatasetError, match="not a pedbench-dataset manifest"):
        open_dataset(path)
    with pytest.raises(DatasetError, match="manifest.json is missing"):
        open_dataset(tmp_path)


def test_failed_write_leaves_nothing_and_keeps_the_old_dataset(tmp_path):
    path = write_tiny_dataset(tmp_path / "ds", seed=1)
    before = open_dataset(path).fingerprint
    with pytest.raises(RuntimeError), DatasetWriter(path, name="tiny", crop_size=8) as writer:
        writer.append_crops(np.zeros((2, 8, 8, 3), np.uint8))
        raise RuntimeError("builder crashed")
    assert open_dataset(path).fingerprint == before
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]


def test_a_folder_that_is_not_a_dataset_is_never_replaced(tmp_path):
    sources = tmp_path / "sources"
    sources.mkdir()
    (sources / "precious.txt").write_text("data")
    with pytest.raises(DatasetError, match="not a pedbench dataset"):
        DatasetWriter(sources, name="x")
    assert (sources / "precious.txt").exists()


@pytest.mark.parametrize("folder, name", [
    ("tiny", "tiny"), ("my set", "my-set"), ("données", "donnees"), ("数据", "dataset"),
    (".hidden", "hidden"),
])
def test_a_dataset_is_named_after_its_folder_made_valid(tmp_path, folder, name):
    assert dataset_name(tmp_path / folder) == name
    assert dataset_name(tmp_path / folder, "given") == "given"


@pytest.mark.parametrize("bad", ["../../../victim", "/tmp/x", "", "my set", "données", ".."])
def test_a_given_name_that_cannot_be_a_file_name_is_refused(tmp_path, bad):
    with pytest.raises(DatasetError, match=f"dataset name {bad!r} cannot be used as a file "):
        dataset_name(tmp_path / "ds", bad)
    with pytest.raises(DatasetError, match="cannot be used as a file name"):
        DatasetWriter(tmp_path / "ds", name=bad)
    assert list(tmp_path.iterdir()) == []  # refused before the writer made any folder


def test_writer_checks_shapes_and_crop_indices(tmp_path):
    with DatasetWriter(tmp_path / "ds", name="x", crop_size=4) as writer:
        writer.append_crops(np.zeros((3, 4, 4, 3), np.uint8))
        bad = SplitArrays(history=np.zeros((1, 10, 2)), future=np.zeros((1, 30, 2)),
                          crop_index=np.full((1, 10), 5, np.int64),
                          instance_id=np.zeros(1, np.int64), track_id=np.zeros(1, np.int64))
        for split in ("train", "val", "test"):
            writer.write_split(split, bad)
        import pandas as pd

        writer.write_table("tracks", pd.DataFrame({"track_id": [0]}))
        writer.write_table("frames", pd.DataFrame({"track_id": [0]}))
        with pytest.raises(DatasetError, match="crop_index outside"):
            writer.finish(source={}, builder={}, rate_hz=10, history_steps=10, future_steps=30,
                          horizons_s=[1.0, 2.0, 3.0])


def test_horizons_must_fall_on_future_steps(tmp_path):
    with pytest.raises(DatasetError, match="horizon 1.25 s"):
        write_tiny_dataset(tmp_path / "ds", horizons_s=(1.25,))


def test_motion_changes_definition():
    times, future_times = step_times(10.0, 10, 30)
    n = 40
    history = np.zeros((n, 10, 2))
    history[:, :, 0] = times * 1.0  # walking along x at 1 m/s
    future = history[:, -1:, :] + np.stack([future_times, np.zeros(30)], -1) * 1.0
    stops = np.arange(5)  # five pedestrians stop dead at t0: CV ADE = mean(t) = 1.55 m
    future[stops] = history[stops, -1:, :]
    ade = constant_velocity_ade(history, future, times, future_times)
    np.testing.assert_allclose(ade[stops], future_times.mean())
    np.testing.assert_allclose(ade[5:], 0.0, atol=1e-12)
    rows, changes = motion_changes(history, future, times, future_times)
    assert changes == 5 and len(rows) == 10
    assert set(stops) <= set(rows.tolist())
    again, _ = motion_changes(history, future, times, future_times)
    np.testing.assert_array_equal(rows, again)
    assert list(rows) == sorted(rows)
    # fewer remaining instances than changes: all of them are drawn
    rows, changes = motion_changes(history[:7], future[:7], times, future_times)
    assert changes == 5 and len(rows) == 7



def finish_as_copy_of(writer: DatasetWriter, a):
    """Write ``a``'s splits and tables into ``writer`` and finish it like ``a``."""
    for split in ("train", "val", "test"):
        view = a.split(split)
        writer.write_split(split, SplitArrays(view.history, view.future, view.crop_index,
                                              view.instance_ids, view.track_ids))
    for name in ("tracks", "frames"):
        writer.write_table(name, a.table(name))
    return writer.finish(source=a.manifest["source"], builder={}, rate_hz=10, history_steps=10,
                         future_steps=30, horizons_s=[1.0, 2.0, 3.0],
                         views=a.views if a.has_views else None)


def test_sealed_crops_are_hashed_in_the_background_to_the_same_manifest(tmp_path):
    a = open_dataset(write_tiny_dataset(tmp_path / "a", seed=5, with_keypoints=False))
    with DatasetWriter(tmp_path / "b", name="tiny", crop_size=16) as writer:
        writer.append_crops(np.asarray(a.crops[:7]))
        writer.append_crops(np.asarray(a.crops[7:]))
        writer.seal_crops()
        with pytest.raises(ValueError):
            writer.append_crops(np.asarray(a.crops[:1]))
        b = finish_as_copy_of(writer, a)
    assert b.manifest["files"]["crops.npy"] == a.manifest["files"]["crops.npy"]
    assert b.verify() == []


def npy_with_header(path, crops, header_text: str) -> None:
    """A .npy file of ``crops`` whose 128-byte header holds ``header_text`` (any valid order)."""
    body = header_text.ljust(128 - 10 - 1).encode("latin1") + b"\n"
    path.write_bytes(b"\x93NUMPY\x01\x00" + len(body).to_bytes(2, "little") + body
                     + np.ascontiguousarray(crops).tobytes())


def adopted_copy(a, out, crops_file, rows):
    with DatasetWriter(out, name="tiny", crop_size=16) as writer:
        writer.adopt_crops(crops_file, rows)
        return finish_as_copy_of(writer, a)


@pytest.mark.parametrize("header", ["numpy", "reordered"])
def test_adopted_crops_file_gives_the_same_dataset_as_appending(tmp_path, header):
    a = open_dataset(write_tiny_dataset(tmp_path / "a", seed=5, with_keypoints=False))
    crops = np.asarray(a.crops)
    source = tmp_path / "work" / "crops.npy"
    source.parent.mkdir()
    if header == "numpy":
        np.save(source, crops)
    else:  # a valid header in other words: the writer's own replaces it
        npy_with_header(source, crops, f"{{'shape': {crops.shape}, 'fortran_order': False, "
                                       "'descr': '|u1'}")
    b = adopted_copy(a, tmp_path / "b", source, len(crops))
    assert not source.exists()  # moved, not copied
    assert b.manifest["files"] == a.manifest["files"]
    assert (b.path / "crops.npy").read_bytes() == (a.path / "crops.npy").read_bytes()
    assert b.manifest["counts"]["crops"] == len(crops) and b.verify() == []


def test_adopting_a_wrong_crops_file_is_refused_and_leaves_it(tmp_path):
    crops = np.arange(3 * 16 * 16 * 3, dtype=np.uint8).reshape(3, 16, 16, 3)
    path = tmp_path / "crops.npy"
    cases = [
        (lambda: np.save(path, crops), 4, r"shape \(4, 16, 16, 3\)"),
        (lambda: np.save(path, crops.astype(np.int16)), 3, "found int16"),
        (lambda: np.save(path, crops[:, :8, :8]), 3, r"found uint8 \(3, 8, 8, 3\)"),
        (lambda: path.write_bytes(path.read_bytes()[:-5]), 3, "in 2427 bytes"),
        (lambda: path.write_bytes(b"not a numpy file at all"), 3, "not a readable .npy"),
    ]
    for write, rows, message in cases:
        np.save(path, crops)
        write()
        before = path.read_bytes()
        with DatasetWriter(tmp_path / "ds", name="x", crop_size=16) as writer:
            with pytest.raises(DatasetError, match=message):
                writer.adopt_crops(path, rows)
        assert path.read_bytes() == before
    np.save(path, crops)
    with DatasetWriter(tmp_path / "ds", name="x", crop_size=16) as writer:
        writer.append_crops(crops[:1])
        with pytest.raises(DatasetError, match="before any append"):
            writer.adopt_crops(path, 3)
    with DatasetWriter(tmp_path / "ds", name="x", crop_size=16, with_keypoints=True) as writer:
        with pytest.raises(DatasetError, match="without keypoints"):
            writer.adopt_crops(path, 3)

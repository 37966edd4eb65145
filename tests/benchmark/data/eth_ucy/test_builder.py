"""ETH/UCY import (:mod:`benchmark.data.eth_ucy.builder`): the dataset it writes, its folds,
and bad input (the windowing itself is ``test_windows.py``).

The tests against the real data use ``../shared/data/eth_ucy`` next to the repository (or
``$PEDBENCH_ETH_UCY``) and are skipped when it is absent; everything else runs on small
files written in ``tmp_path``.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np
import pytest

from benchmark.data.eth_ucy import SCENES, WindowOptions, build, build_all
from benchmark.errors import DatasetError
from benchmark.fileio import sha256_file
from tests.benchmark.data.eth_ucy.test_windows import two_walkers, walker, write_rows

SHARED = Path(__file__).resolve().parents[4].parent / "shared" / "data" / "eth_ucy"


def _real_root() -> Path:
    root = Path(os.environ.get("PEDBENCH_ETH_UCY", SHARED))
    if not (root / "eth" / "test").is_dir():
        pytest.skip(f"ETH/UCY data not found at {root} (set PEDBENCH_ETH_UCY to its folder)")
    return root


# --- small layouts ---------------------------------------------------------------------------


def make_layout(root: Path, scenes=SCENES, frames: int = 25) -> Path:
    """A Social-GAN folder with two pedestrians per file for every scene and split."""
    for scene in scenes:
        for split in ("train", "val", "test"):
            write_rows(root / scene / split / f"rec_{split}.txt", two_walkers(frames))
    return root


# --- bad input -------------------------------------------------------------------------------


def _good_lines() -> list[str]:
    return [f"{f}\t{p}.0\t{f / 10:.2f}\t{p:.2f}" for f in range(0, 200, 10) for p in (1, 2)]


def _replace(index: int, line: str):
    def edit(lines):
        lines[index] = line
        return lines
    return edit


def _delete_ped_frame(ped: int, frame: int):
    return lambda lines: [x for x in lines if not x.startswith(f"{frame}\t{ped}.0\t")]


BAD_FILES = {
    "three_columns": (_replace(4, "20\t1.0\t2.00"), r"line 5: 3 fields, expected 4"),
    "five_columns": (_replace(4, "20\t1.0\t2.00\t1.00\t7"), r"line 5: 5 fields, expected 4"),
    "non_numeric": (_replace(6, "30\t2.0\tabc\t2.00"), r"line 7: x 'abc' is not a number"),
    "not_finite": (_replace(6, "30\t2.0\tnan\t2.00"), r"line 7: x is nan, expected a finite"),
    "infinite_y": (_replace(6, "30\t2.0\t3.00\t-inf"), r"line 7: y is -inf, expected a finite"),
    "huge_x": (_replace(6, "30\t2.0\t1e300\t2.00"),
               r"line 7: x is 1e\+300 m, beyond the 1e\+06 m any scene could span"),
    "huge_y": (_replace(6, "30\t2.0\t3.00\t-2e6"), r"line 7: y is -2000000.0 m, beyond"),
    "fractional_frame": (_replace(6, "30.5\t2.0\t3.00\t2.00"), r"line 7: frame_id 30.5 is not"),
    "frames_backwards": (_replace(6, "10\t3.0\t1.00\t5.00"),
                         r"line 7: frame id 10 comes after 20 \(line 6\)"),
    "gap_in_track": (_delete_ped_frame(2, 50),
                     r"line 13: pedestrian 2 jumps from frame 40 \(line 10\) to frame 60"),
    "duplicate_row": (_replace(3, "10\t1.0\t1.00\t1.00"),
                      r"line 4: pedestrian 1 appears twice in frame 10 \(lines 3 and 4\)"),
    "empty_file": (lambda lines: [], r"no observations"),
}


@pytest.mark.parametrize("case", list(BAD_FILES), ids=list(BAD_FILES))
def test_bad_line_is_one_error_naming_file_and_line(tmp_path, case):
    edit, message = BAD_FILES[case]
    root = make_layout(tmp_path / "data", scenes=("eth",))
    bad = root / "eth" / "train" / "bad_train.txt"
    lines = edit(_good_lines())
    bad.write_text("".join(line + "\n" for line in lines))
    with pytest.raises(DatasetError, match=r"eth/train/bad_train\.txt.*" + message):
        build(root, "eth", tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_the_good_lines_of_the_bad_input_table_build(tmp_path):
    root = make_layout(tmp_path / "data", scenes=("eth",))
    good = root / "eth" / "train" / "good_train.txt"
    good.write_text("".join(line + "\n" for line in _good_lines()))
    dataset = build(root, "eth", tmp_path / "out", progress=False)
    assert len(dataset.split("train")) == 6 * 2 + 2  # rec_train: 6 windows x 2; good: 1 x 2


@pytest.mark.parametrize("missing", ["train", "val", "test"])
def test_missing_split_folder_is_named(tmp_path, missing):
    root = make_layout(tmp_path / "data", scenes=("hotel",))
    for file in (root / "hotel" / missing).iterdir():
        file.unlink()
    (root / "hotel" / missing).rmdir()
    with pytest.raises(DatasetError, match=rf"hotel/{missing}: missing or holds no \.txt"):
        build(root, "hotel", tmp_path / "out", progress=False)


def test_unknown_scene_suggests_the_closest(tmp_path):
    with pytest.raises(DatasetError, match=r"unknown ETH/UCY scene 'zara3'; did you mean"):
        build(make_layout(tmp_path / "data"), "zara3", tmp_path / "out", progress=False)


def test_missing_scene_folder_says_what_path_must_hold(tmp_path):
    with pytest.raises(DatasetError, match=r"univ: no such folder; --path must be"):
        build(make_layout(tmp_path / "data", scenes=("eth",)), "univ", tmp_path / "out",
              progress=False)


def test_out_folder_that_is_not_a_dataset_is_never_replaced(tmp_path):
    root = make_layout(tmp_path / "data")
    with pytest.raises(DatasetError, match=r"data/eth exists and is a folder that is not a "
                                           r"pedbench dataset"):
        build_all(root, root, progress=False)  # --out pointing at the source folder
    (tmp_path / "file").write_text("x")
    with pytest.raises(DatasetError, match=r"file exists and is a file; choose another --out"):
        build(root, "eth", tmp_path / "file", progress=False)
    assert (root / "eth" / "test" / "rec_test.txt").is_file()
    (tmp_path / "empty").mkdir()
    assert len(build(root, "eth", tmp_path / "empty", progress=False).split("test")) == 12


def test_a_second_build_into_the_same_out_is_refused_and_the_first_is_kept(tmp_path):
    from benchmark.data.format import build_lock, open_dataset

    root = make_layout(tmp_path / "data", scenes=("eth",))
    first = build(root, "eth", tmp_path / "out", progress=False)
    with build_lock(tmp_path / "out"):  # another build holds the lock
        with pytest.raises(DatasetError, match=r"another 'pedbench build' into .*out is "
                                               r"running \(process \d+\)"):
            build(root, "eth", tmp_path / "out", progress=False)
    assert open_dataset(tmp_path / "out").fingerprint == first.fingerprint
    assert not (tmp_path / ".out.lock").exists()  # released with the holder


def test_test_split_without_a_window_is_refused(tmp_path):
    root = make_layout(tmp_path / "data", scenes=("eth",))
    write_rows(root / "eth" / "test" / "rec_test.txt", two_walkers(19))
    with pytest.raises(DatasetError, match=r"test recordings hold no complete 20-frame"):
        build(root, "eth", tmp_path / "out", progress=False)


# --- datasets from small layouts -------------------------------------------------------------


def test_fingerprint_follows_the_input_data_and_options(tmp_path):
    root = make_layout(tmp_path / "data", scenes=("zara1",))
    first = build(root, "zara1", tmp_path / "a", progress=False)
    again = build(root, "zara1", tmp_path / "b", progress=False)
    assert first.fingerprint == again.fingerprint
    other_options = build(root, "zara1", tmp_path / "c", progress=False,
                          options=WindowOptions(min_pedestrians=1))
    assert other_options.fingerprint != first.fingerprint
    rows = walker(1, 0, 25) + walker(2, 0, 25, y=1.5)  # one position differs
    write_rows(root / "zara1" / "val" / "rec_val.txt", rows)
    other_data = build(root, "zara1", tmp_path / "d", progress=False)
    assert other_data.fingerprint != first.fingerprint
    assert other_data.manifest["source"]["files"]["zara1/val/rec_val.txt"] == sha256_file(
        root / "zara1" / "val" / "rec_val.txt")


def test_build_all_writes_every_fold_and_resumes(tmp_path):
    root = make_layout(tmp_path / "data")
    built = build_all(root, tmp_path / "folds", progress=False)
    assert sorted(built) == sorted(SCENES)
    assert {d.name for d in built.values()} == {f"eth-ucy-{s}" for s in SCENES}
    stamps = {s: (tmp_path / "folds" / s / "manifest.json").stat().st_mtime_ns for s in SCENES}
    write_rows(root / "univ" / "test" / "rec_test.txt", walker(1, 0, 30) + walker(2, 0, 30))
    again = build_all(root, tmp_path / "folds", progress=False)
    for scene in SCENES:
        mtime = (tmp_path / "folds" / scene / "manifest.json").stat().st_mtime_ns
        assert (mtime == stamps[scene]) == (scene != "univ"), scene
    assert len(again["univ"].split("test")) == 2 * 11


def test_split_arrays_hold_the_windows_positions(tmp_path):
    root = make_layout(tmp_path / "data", scenes=("eth",))
    dataset = build(root, "eth", tmp_path / "out", progress=False)
    test = dataset.split("test")
    # First instance: ped 1 from frame 0, x = 0.25 + i, y = 0.
    np.testing.assert_allclose(test.history[0, :, 0], 0.25 + np.arange(8))
    np.testing.assert_allclose(test.future[0, :, 0], 0.25 + np.arange(8, 20))
    np.testing.assert_array_equal(test.crop_index, -1)
    ids = np.concatenate([dataset.split(s).instance_ids for s in ("train", "val", "test")])
    np.testing.assert_array_equal(ids, np.arange(len(ids)))


# --- the real data ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def eth_fold(tmp_path_factory):
    root = _real_root()
    return root, build(root, "eth", tmp_path_factory.mktemp("eth-ucy") / "eth", progress=False)


def _plain_social_gan_windows(path: Path, min_ped: int = 2) -> list[tuple[int, int]]:
    """(start frame, ped id) of every Social-GAN instance of one file, by a plain loop over
    windows of 20 consecutive distinct frame ids, independent of the product code."""
    by_frame: dict[int, set[int]] = {}
    for line in path.read_text().splitlines():
        frame, ped = (int(float(v)) for v in line.split()[:2])
        by_frame.setdefault(frame, set()).add(ped)
    frames = sorted(by_frame)
    found = []
    for start in range(len(frames) - 19):
        window = frames[start:start + 20]
        complete = functools.reduce(set.intersection, (by_frame[f] for f in window))
        if len(complete) >= min_ped:
            found.extend((window[0], ped) for ped in sorted(complete))
    return found


def test_instance_counts_match_an_independent_count(eth_fold):
    root, dataset = eth_fold
    for split in ("train", "val", "test"):
        files = sorted((root / "eth" / split).glob("*.txt"))
        expected = sum(len(_plain_social_gan_windows(f)) for f in files)
        complete = sum(len(_plain_social_gan_windows(f, min_ped=1)) for f in files)
        assert len(dataset.split(split)) == expected, split
        assert dataset.manifest["counts"][split] == expected
        assert dataset.manifest["counts"]["dropped_sparse_windows"][split] == complete - expected
    # Social-GAN's min_ped rule keeps 181 of the 364 complete windows of biwi_eth.
    assert len(dataset.split("test")) == 181


def test_test_instances_are_the_same_windows_as_the_plain_loop(eth_fold):
    root, dataset = eth_fold
    instances = dataset.table("instances")
    test = instances[instances["split"] == "test"]
    tracks = dataset.table("tracks").set_index("track_id")
    starts = test["t0_frame"].to_numpy() - 70
    peds = tracks.loc[test["track_id"], "ped_id"].to_numpy()
    expected = _plain_social_gan_windows(root / "eth" / "test" / "biwi_eth.txt")
    assert list(zip(starts.tolist(), peds.tolist(), strict=True)) == expected


def test_windows_are_consecutive_frames_of_one_pedestrian(eth_fold):
    _, dataset = eth_fold
    frames = dataset.table("frames")
    key = frames["track_id"].to_numpy() * 10**7 + frames["frame_id"].to_numpy()
    order = np.argsort(key)
    key, xy = key[order], frames[["x", "y"]].to_numpy()[order]
    instances = dataset.table("instances")
    for split in ("train", "val", "test"):
        part = dataset.split(split)
        rows = instances[instances["split"] == split]
        np.testing.assert_array_equal(rows["track_id"].to_numpy(), part.track_ids)
        np.testing.assert_array_equal(rows["instance_id"].to_numpy(), part.instance_ids)
        # Frames t0 - 7 steps ... t0 + 12 steps of the instance's own track, 10 ids apart.
        wanted = (rows["track_id"].to_numpy()[:, None] * 10**7
                  + rows["t0_frame"].to_numpy()[:, None] + 10 * np.arange(-7, 13))
        found = np.minimum(np.searchsorted(key, wanted), len(key) - 1)
        assert (key[found] == wanted).all(), split
        np.testing.assert_array_equal(xy[found[:, :8]], part.history)
        np.testing.assert_array_equal(xy[found[:, 8:]], part.future)


def test_manifest_declares_the_eth_ucy_protocol(eth_fold):
    root, dataset = eth_fold
    m = dataset.manifest
    assert m["name"] == "eth-ucy-eth"
    assert (m["rate_hz"], m["history_steps"], m["future_steps"]) == (2.5, 8, 12)
    assert m["horizons_s"] == [1.6, 3.2, 4.8] and dataset.horizon_steps == [4, 8, 12]
    assert m["crop_size"] is None and dataset.available_inputs() == frozenset({"positions"})
    np.testing.assert_allclose(dataset.timestamps, np.arange(-7, 1) * 0.4)
    np.testing.assert_allclose(dataset.future_timestamps, np.arange(1, 13) * 0.4)
    assert m["builder"] == {"builder_version": 1, "windowing": "social-gan", "stride": 1,
                            "min_pedestrians": 2, "frame_step": 10, "history_steps": 8,
                            "future_steps": 12}
    files = sorted(p for s in ("train", "val", "test") for p in (root / "eth" / s).glob("*.txt"))
    assert m["source"]["kind"] == "eth-ucy" and m["source"]["scene"] == "eth"
    assert m["source"]["files"] == {p.relative_to(root).as_posix(): sha256_file(p)
                                    for p in files}
    # Leave one scene out: eth's own recording is only in the test split.
    assert [k for k in m["source"]["files"] if "biwi_eth" in k] == ["eth/test/biwi_eth.txt"]
    assert dataset.verify() == []


def test_real_fold_fingerprint_is_deterministic(eth_fold, tmp_path):
    root, dataset = eth_fold
    assert build(root, "eth", tmp_path / "again", progress=False).fingerprint == \
        dataset.fingerprint

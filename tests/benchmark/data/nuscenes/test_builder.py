"""The NuScenes-Appearance builder end to end, on the hand-written dataroot."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from benchmark import scaleout
from benchmark.data.format import open_dataset
from benchmark.data.nuscenes import build
from benchmark.data.nuscenes import builder as build_module
from benchmark.data.nuscenes import crops as crops_module
from benchmark.data.nuscenes import scene as scene_module
from benchmark.data.nuscenes.crops import cut_crop
from benchmark.data.nuscenes.splits import divide_instances, validation_count
from benchmark.data.subsets import constant_velocity_ade
from benchmark.errors import DatasetError
from tests.benchmark.data.nuscenes.test_tables_dataroot import VERSION, write_dataroot


@pytest.fixture(scope="module")
def dataroot(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataroot(tmp_path_factory.mktemp("build-dataroot"))


@pytest.fixture(scope="module")
def built(dataroot: Path, tmp_path_factory: pytest.TempPathFactory):
    return build(dataroot, VERSION, tmp_path_factory.mktemp("built") / "ds", progress=False)


@pytest.fixture(scope="module")
def causal(dataroot: Path, tmp_path_factory: pytest.TempPathFactory):
    return build(dataroot, VERSION, tmp_path_factory.mktemp("causal") / "ds", anchor="keyframe",
                 progress=False)


def copy_dataroot(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def instance_table(dataset, split: str) -> pd.DataFrame:
    """One row per instance of a split: its t0 frame (via the last history crop)."""
    frames = dataset.table("frames").set_index("crop_index")
    s = dataset.split(split)
    t0 = frames.loc[s.crop_index[:, -1]]
    return pd.DataFrame({"instance_token": t0["instance_token"].to_numpy(),
                         "channel": t0["channel"].to_numpy(),
                         "t0_us": t0["grid_timestamp_us"].to_numpy(),
                         "row": np.arange(len(s))})


# --- what the dataset holds ------------------------------------------------------------------


def test_harness_evaluates_the_dataset(built) -> None:
    from benchmark.runner import score
    from predictors.cv import ConstantVelocity

    scores = score(built, ConstantVelocity(), "cv", progress=False)
    assert len(scores.values["ADE"][30]) == len(built.split("test"))
    assert not built.verify()
    assert built.manifest["counts"]["test"] > 0 and built.manifest["counts"]["train"] > 0


def test_history_positions_and_crops_match_the_frames(built, dataroot: Path) -> None:
    frames = built.table("frames").set_index("crop_index")
    sample_data = {r["token"]: r for r in json.loads((dataroot / VERSION /
                                                       "sample_data.json").read_text())}
    for split in ("train", "val", "test"):
        s = built.split(split)
        for i in range(0, len(s), 7):
            rows = frames.loc[s.crop_index[i]]
            np.testing.assert_array_equal(rows[["x", "y"]].to_numpy(), s.history[i])
            assert rows["track_id"].nunique() == 1 and rows["track_id"].iloc[0] == s.track_ids[i]
            assert np.all(np.diff(rows["grid_timestamp_us"].to_numpy()) == 100_000)
            last = rows.iloc[-1]
            image = cv2.imread(str(dataroot / sample_data[last["sample_data_token"]]["filename"]))
            box = last[["box_x0", "box_y0", "box_x1", "box_y1"]].to_numpy(float)
            np.testing.assert_array_equal(built.crops[s.crop_index[i, -1]],
                                          cut_crop(image, box, 96))


def test_future_continues_the_grid(built) -> None:
    # Walkers move linearly between keyframes, so the 10 Hz future is piecewise linear and
    # its first step continues the last history step at walking speed (< 2 m/s).
    s = built.split("train")
    step = np.linalg.norm(s.future[:, 0] - s.history[:, -1], axis=1)
    assert np.all(step < 0.2) and np.all(np.linalg.norm(np.diff(s.future, axis=1), axis=2) < 0.2)


def test_ids_are_unique_dataset_wide(built) -> None:
    ids = np.concatenate([built.split(s).instance_ids for s in ("train", "val", "test")])
    assert len(np.unique(ids)) == len(ids) and ids.min() == 0 and ids.max() == len(ids) - 1
    tracks = built.table("tracks")
    assert tracks["track_id"].is_unique


def test_manifest_records_source_options_and_counts(built) -> None:
    m = built.manifest
    assert m["source"]["format"] == "nuscenes" and m["source"]["version"] == VERSION
    assert set(m["source"]["tables_sha256"]) >= {"sample_data", "sample_annotation"}
    assert m["builder"]["anchor"] == "all" and m["builder"]["stride"] == 1
    assert m["builder"]["thresholds"]["min_inside_fraction"] == 0.5
    assert m["crop_size"] == 96 and m["rate_hz"] == 10.0
    assert m["history_steps"] == 10 and m["future_steps"] == 30
    assert m["horizons_s"] == [1.0, 2.0, 3.0]
    counts = m["counts"]
    assert counts["scenes"] == 2 and counts["images_missing"] == 0
    assert counts["crops"] == len(built.crops)
    frames = built.table("frames")
    decoded = frames.loc[frames["crop_index"] >= 0, "sample_data_token"].nunique()
    assert counts["images_decoded"] == decoded


# --- splits and subsets ----------------------------------------------------------------------


def test_split_rule(built) -> None:
    tracks = built.table("tracks")
    assert set(tracks.loc[tracks["scene_name"] == "scene-0003", "split"]) == {"test"}
    assert set(tracks.loc[tracks["scene_name"] == "scene-0001", "split"]) <= {"train", "val"}
    per_instance = tracks.groupby("instance_token")["split"].nunique()
    assert (per_instance == 1).all()  # all views of an instance in one split
    trainval = tracks.loc[tracks["split"] != "test"]
    expected = divide_instances(trainval["instance_token"], seed=0)
    assert dict(zip(trainval["instance_token"], trainval["split"], strict=True)) == {
        t: expected[t] for t in trainval["instance_token"]}


@pytest.mark.parametrize("n", [0, 1, 2, 7, 8, 9, 12, 800, 803])
def test_train_val_division_is_exact_and_seeded(n: int) -> None:
    tokens = [f"{i:032x}" for i in range(n)]
    division = divide_instances(tokens, seed=3)
    val = sorted(t for t, s in division.items() if s == "val")
    assert len(val) == validation_count(n)
    assert validation_count(n) == (0 if n < 2 else max(1, round(n / 8 + 1e-9)))
    assert divide_instances(reversed(tokens), seed=3) == division  # order-free
    if n >= 16:
        other = divide_instances(tokens, seed=4)
        assert other != division and sum(s == "val" for s in other.values()) == len(val)


def test_motion_changes_subset_definition(built) -> None:
    test = built.split("test")
    ade = constant_velocity_ade(test.history, test.future, test.timestamps,
                                test.future_timestamps)
    subset = built.evaluation_set("motion_changes")
    rows = np.sort(np.searchsorted(test.instance_ids, subset.instance_ids))
    changes = np.flatnonzero(ade >= 0.5)
    assert len(changes) > 0  # the walker starting from standstill
    assert set(changes) <= set(rows)
    assert len(rows) == len(changes) + min(len(changes), len(test) - len(changes))


def test_scene_in_no_official_list_is_skipped_and_counted(dataroot: Path, tmp_path: Path) -> None:
    root = copy_dataroot(dataroot, tmp_path / "root")
    path = root / VERSION / "scene.json"
    scenes = json.loads(path.read_text())
    scenes[1]["name"] = "scene-9999"
    path.write_text(json.dumps(scenes))
    with pytest.warns(UserWarning) as warned:
        dataset = build(root, VERSION, tmp_path / "ds", progress=False)
    messages = [str(w.message) for w in warned]
    assert any("scene-9999" in m for m in messages)
    assert any("no scene is an official nuScenes val scene, so the test split will be empty"
               in m for m in messages)
    assert dataset.manifest["counts"]["scenes_without_split"] == 1
    assert dataset.manifest["counts"]["test"] == 0
    from benchmark.errors import PedbenchError
    from benchmark.runner import check_test_split

    with pytest.raises(PedbenchError, match="has no test instances, so there is nothing to "
                                            "evaluate: its test split is made of the official "
                                            "nuScenes val scenes"):
        check_test_split(dataset, frozenset({"positions"}))
    scenes[0]["name"] = "scene-9998"
    path.write_text(json.dumps(scenes))
    with pytest.warns(UserWarning), pytest.raises(DatasetError, match="no scene is an official"):
        build(root, VERSION, tmp_path / "ds2", progress=False)


# --- options ---------------------------------------------------------------------------------


def test_stride_keeps_every_nth_grid_step(built, dataroot: Path, tmp_path: Path) -> None:
    strided = build(dataroot, VERSION, tmp_path / "ds", stride=5, progress=False)
    assert strided.manifest["builder"]["stride"] == 5
    full, part = instance_table(built, "train"), instance_table(strided, "train")
    starts = built.table("tracks").set_index("instance_token")["grid_start_us"]
    offset = (part["t0_us"].to_numpy() - starts.groupby(level=0).first()[
        part["instance_token"]].to_numpy()) // 100_000
    assert np.all((offset - 9) % 5 == 0)
    keys = set(map(tuple, full[["instance_token", "channel", "t0_us"]].to_numpy()))
    assert set(map(tuple, part[["instance_token", "channel", "t0_us"]].to_numpy())) <= keys
    assert len(part) < len(full) / 3


@pytest.mark.parametrize(("options", "message"), [
    ({"anchor": "sometimes"}, "unknown anchor 'sometimes'"),
    ({"stride": 0}, "stride must be an integer >= 1"),
    ({"crop_size": 2}, "crop size must be an integer from 8 to 512 pixels, got 2"),
    ({"crop_size": 100000}, "crop size must be an integer from 8 to 512 pixels, got 100000"),
    ({"workers": 0}, "workers must be an integer >= 1"),
    ({"pose_backend": "nope"}, "unknown pose backend 'nope'; available: oracle, blazepose"),
    ({"min_height": 4}, "unknown view threshold 'min_height'"),
    ({"name": "my set"}, "dataset name 'my set' cannot be used as a file name: it contains ' '"),
    ({"name": "../../x"}, r"dataset name '\.\./\.\./x' cannot be used as a file name"),
    ({"name": ""}, "dataset name '' cannot be used as a file name: it is empty"),
])
def test_bad_options_are_refused(dataroot: Path, tmp_path: Path, options, message) -> None:
    with pytest.raises(DatasetError, match=message):
        build(dataroot, VERSION, tmp_path / "ds", progress=False, **options)
    assert list(tmp_path.iterdir()) == []  # refused before any work: no work folder, no lock


def test_thresholds_change_the_views(built, dataroot: Path, tmp_path: Path) -> None:
    strict = build(dataroot, VERSION, tmp_path / "ds", min_box_height_px=120.0, progress=False)
    assert strict.manifest["builder"]["thresholds"]["min_box_height_px"] == 120.0
    frames = strict.table("frames")
    assert ((frames["box_y1"] - frames["box_y0"]) >= 120.0 * 180 / 900).all()
    assert len(frames) < len(built.table("frames"))


# --- the causal variant ----------------------------------------------------------------------


def annotation_times(dataroot: Path) -> dict[str, np.ndarray]:
    tables = dataroot / VERSION
    sample_t = {s["token"]: s["timestamp"] for s in json.loads((tables / "sample.json")
                                                                .read_text())}
    out: dict[str, list[int]] = {}
    for a in json.loads((tables / "sample_annotation.json").read_text()):
        out.setdefault(a["instance_token"], []).append(sample_t[a["sample_token"]])
    return {k: np.sort(v) for k, v in out.items()}


def test_causal_t0_is_always_a_keyframe(causal, dataroot: Path) -> None:
    times = annotation_times(dataroot)
    for split in ("train", "val", "test"):
        for row in instance_table(causal, split).itertuples():
            assert row.t0_us in times[row.instance_token]
    assert causal.manifest["builder"]["anchor"] == "keyframe"
    assert causal.manifest["counts"]["test"] > 0


def camera_images(dataroot: Path) -> dict[str, dict]:
    """sample_data token -> record, of the camera images (not the lidar sweeps)."""
    records = json.loads((dataroot / VERSION / "sample_data.json").read_text())
    return {r["token"]: r for r in records if r["filename"].endswith(".jpg")}


def history_frames(dataset) -> pd.DataFrame:
    """The frame of every history crop of every instance, all splits."""
    frames = dataset.table("frames").set_index("crop_index")
    rows = np.concatenate([dataset.split(s).crop_index.ravel() for s in ("train", "val", "test")])
    return frames.loc[rows]


def neighbour_times(images: dict[str, dict], tokens, side: str) -> np.ndarray:
    """Timestamp of the image before (``side="prev"``) or after (``"next"``) each image in
    its camera's chain; -inf or +inf at the chain's ends."""
    end = -np.inf if side == "prev" else np.inf
    return np.array([images[images[t][side]]["timestamp"] if images[t][side] else end
                     for t in tokens])


def test_causal_crops_come_from_the_latest_image_at_or_before_their_grid_time(
    causal, dataroot: Path
) -> None:
    """DESIGN §5.2 step 6: in the causal variant no history crop shows a moment after its
    grid time (so none after t0): its image is at or before the grid time and the camera's
    next image is after it, within one camera period (12 Hz here)."""
    images = camera_images(dataroot)
    rows = history_frames(causal)
    grid, image = rows["grid_timestamp_us"].to_numpy(), rows["image_timestamp_us"].to_numpy()
    assert len(rows) > 0
    assert np.all(image <= grid)
    assert np.all(neighbour_times(images, rows["sample_data_token"], "next") > grid)
    assert np.all(grid - image <= 1e6 / 12 * 1.2)


def test_default_crops_come_from_the_nearest_image(built, dataroot: Path) -> None:
    """The default anchor keeps DESIGN §5.2 step 2's nearest image (the earlier on a tie),
    which is often the later one: exactly what the causal variant must not take."""
    images = camera_images(dataroot)
    rows = history_frames(built)
    grid, image = rows["grid_timestamp_us"].to_numpy(), rows["image_timestamp_us"].to_numpy()
    tokens = rows["sample_data_token"]
    offset = np.abs(image - grid)
    assert np.all(np.abs(neighbour_times(images, tokens, "prev") - grid) > offset)
    assert np.all(np.abs(neighbour_times(images, tokens, "next") - grid) >= offset)
    assert np.mean(image > grid) > 0.2


def move_annotations_after(root: Path, cut_us: int, shift_m: float) -> None:
    tables = root / VERSION
    sample_t = {s["token"]: s["timestamp"] for s in json.loads((tables / "sample.json")
                                                                .read_text())}
    path = tables / "sample_annotation.json"
    anns = json.loads(path.read_text())
    for a in anns:
        if sample_t[a["sample_token"]] > cut_us:
            a["translation"][0] += shift_m
            a["translation"][1] -= shift_m
    path.write_text(json.dumps(anns))


def invert_images_after(root: Path, cut_us: int) -> np.ndarray:
    """Invert every camera image taken after ``cut_us``; their timestamps."""
    changed = []
    for record in camera_images(root).values():
        if record["timestamp"] > cut_us:
            path = root / record["filename"]
            cv2.imwrite(str(path), 255 - cv2.imread(str(path)))
            changed.append(record["timestamp"])
    return np.array(changed)


@pytest.mark.parametrize("anchor", ["keyframe", "all"])
def test_later_annotations_and_images_never_reach_a_causal_history(anchor, dataroot: Path,
                                                                   tmp_path: Path) -> None:
    """Nothing in a causal History depends on a moment after t0: moving every annotation
    after a cut and inverting every image after the keyframe before it changes no history
    position and no crop of an instance with t0 at or before that keyframe. The default
    anchor interpolates towards later annotations, so some of its histories do change."""
    before = build(dataroot, VERSION, tmp_path / "before", anchor=anchor, progress=False)
    root = copy_dataroot(dataroot, tmp_path / "root")
    samples = sorted(s["timestamp"] for s in json.loads((root / VERSION / "sample.json")
                                                         .read_text()))
    # Between two keyframes of scene-0001: every t0 <= cut is before the moved annotations,
    # and a causal t0 <= cut is at or before samples[5], before every inverted image.
    cut = (samples[5] + samples[6]) // 2
    move_annotations_after(root, cut, shift_m=0.3)
    inverted = invert_images_after(root, samples[5])
    after = build(root, VERSION, tmp_path / "after", anchor=anchor, progress=False)
    same = changed = 0
    t0s = []
    for split in ("train", "val", "test"):
        a, b = instance_table(before, split), instance_table(after, split)
        merged = a.merge(b, on=["instance_token", "channel", "t0_us"], suffixes=("_a", "_b"))
        merged = merged[merged["t0_us"] <= cut]
        ha = before.split(split).history[merged["row_a"].to_numpy()]
        hb = after.split(split).history[merged["row_b"].to_numpy()]
        identical = np.all(ha == hb, axis=(1, 2))
        same += int(identical.sum())
        changed += int((~identical).sum())
        t0s.append(merged["t0_us"].to_numpy())
        if anchor == "keyframe":
            ca = before.crops_for(before.split(split).crop_index[merged["row_a"].to_numpy()])
            cb = after.crops_for(after.split(split).crop_index[merged["row_b"].to_numpy()])
            assert np.array_equal(ca, cb)
    if anchor == "keyframe":
        assert changed == 0 and same > 0
        # The check has teeth: the nearest image (within half a period, 42 ms at 12 Hz) of
        # some kept t0 is an inverted one.
        lead = inverted[None, :] - np.concatenate(t0s)[:, None]
        assert np.any((lead > 0) & (lead <= 1e6 / 12 / 2))
    else:  # the default grid's t0 between keyframes interpolates towards the moved one
        assert changed > 0 and same > 0


# --- images ----------------------------------------------------------------------------------


def test_bad_images_are_skipped_and_counted(built, dataroot: Path, tmp_path: Path) -> None:
    root = copy_dataroot(dataroot, tmp_path / "root")
    sample_data = {r["token"]: r for r in json.loads((root / VERSION / "sample_data.json")
                                                      .read_text())}
    frames = built.table("frames")
    used = frames.loc[frames["crop_index"] >= 0, "sample_data_token"].drop_duplicates()
    missing, truncated, garbage = (sample_data[t]["filename"] for t in used.iloc[[3, 20, 40]])
    (root / missing).unlink()
    data = (root / truncated).read_bytes()
    (root / truncated).write_bytes(data[: len(data) // 2])
    (root / garbage).write_bytes(b"\xff\xd8 this is no jpeg \xff\xd9")
    damaged = build(root, VERSION, tmp_path / "ds", progress=False)
    counts = damaged.manifest["counts"]
    assert (counts["images_missing"], counts["images_truncated"],
            counts["images_unreadable"]) == (1, 1, 1)
    bad_tokens = set(used.iloc[[3, 20, 40]])
    assert not bad_tokens & set(damaged.table("frames")["sample_data_token"])
    assert counts["images_decoded"] == built.manifest["counts"]["images_decoded"] - 3
    assert 0 < counts["train"] + counts["val"] + counts["test"] < sum(
        built.manifest["counts"][s] for s in ("train", "val", "test"))
    assert not damaged.verify()
    # The crop rows were fixed by the plan: the bad images' rows stay, zero and unreferenced,
    # as do the crops only the dropped instances used; every other crop is as before.
    assert counts["crops"] == len(damaged.crops) == built.manifest["counts"]["crops"]
    referenced = np.unique(damaged.table("frames")["crop_index"])
    referenced = referenced[referenced >= 0]
    assert counts["crops_unreferenced"] == len(damaged.crops) - len(referenced) >= 3
    zero = np.flatnonzero(~np.asarray(damaged.crops).any(axis=(1, 2, 3)))
    assert len(zero) >= 3 and not set(zero) & set(referenced)
    assert "crops_unreferenced" not in built.manifest["counts"]
    keys = ["instance_token", "sample_data_token"]
    pairs = damaged.table("frames").merge(built.table("frames"), on=keys, suffixes=("", "_b"))
    pairs = pairs[pairs["crop_index"] >= 0]
    assert len(pairs) == len(referenced)
    np.testing.assert_array_equal(damaged.crops[pairs["crop_index"].to_numpy()],
                                  built.crops[pairs["crop_index_b"].to_numpy()])
    in_workers = build(root, VERSION, tmp_path / "ds2", workers=2, name="ds", progress=False)
    assert in_workers.fingerprint == damaged.fingerprint


def test_planning_reads_no_image_and_fixes_every_crop_row(built, dataroot: Path,
                                                          monkeypatch) -> None:
    from benchmark.data.nuscenes.inputs import scene_inputs
    from benchmark.data.nuscenes.tables import NuScenesTables

    def no_reading(*args):
        raise AssertionError("planning read an image")

    monkeypatch.setattr(scene_module, "read_image", no_reading)
    tables = NuScenesTables.load(dataroot, VERSION)
    settings = build_module._settings("all", 1, 96, 1, {})
    tokens = list(build_module._scenes_with_a_split(tables)[0])
    rows = [scene_module.plan_scene(s, settings).crop_rows for s in scene_inputs(tables, tokens)]
    assert all(rows) and sum(rows) == built.manifest["counts"]["crops"] == len(built.crops)


@pytest.mark.parametrize("anchor", ["all", "keyframe"])
def test_each_image_is_decoded_at_most_once(anchor, dataroot: Path, tmp_path: Path,
                                             monkeypatch) -> None:
    calls: dict[Path, int] = {}
    original = scene_module.read_image

    def counting(path, width, height):
        calls[path] = calls.get(path, 0) + 1
        return original(path, width, height)

    monkeypatch.setattr(scene_module, "read_image", counting)
    dataset = build(dataroot, VERSION, tmp_path / "ds", anchor=anchor, progress=False)
    assert max(calls.values()) == 1
    assert len(calls) == dataset.manifest["counts"]["images_decoded"]


# --- resume, determinism, workers ------------------------------------------------------------


class Interrupt(Exception):
    pass


def interrupt_second_scene(monkeypatch, after_images: int | None = None) -> list[str]:
    """Make the builder fail on its second scene: before it starts cutting, or after
    ``after_images`` of its images were decoded and their crops written. Returns the names of
    the scenes whose cutting started."""
    original_cut, original_read = scene_module.cut_scene, scene_module.read_image
    started: list[str] = []
    decoded = [0]

    def failing_second(scene, *args):
        if started and after_images is None:
            raise Interrupt
        started.append(scene.name)
        return original_cut(scene, *args)

    def failing_read(path, width, height):
        if len(started) == 2:
            if decoded[0] == after_images:
                raise Interrupt
            decoded[0] += 1
        return original_read(path, width, height)

    monkeypatch.setattr(build_module, "cut_scene", failing_second)
    monkeypatch.setattr(scene_module, "read_image", failing_read)
    return started


def record_scenes(monkeypatch) -> list[str]:
    """Let the builder run; return the names of the scenes it cuts."""
    original = scene_module.cut_scene
    processed: list[str] = []

    def recording(scene, *args):
        processed.append(scene.name)
        return original(scene, *args)

    monkeypatch.setattr(build_module, "cut_scene", recording)
    monkeypatch.setattr(scene_module, "read_image", crops_module.read_image)
    return processed


def assert_same_dataset(dataset, built) -> None:
    assert dataset.fingerprint == built.fingerprint
    for rel in built.manifest["files"]:
        assert (dataset.path / rel).read_bytes() == (built.path / rel).read_bytes()


def test_interrupted_build_resumes_and_gives_the_same_dataset(built, dataroot: Path,
                                                               tmp_path: Path,
                                                               monkeypatch) -> None:
    out = tmp_path / built.path.name
    processed = interrupt_second_scene(monkeypatch)
    with pytest.raises(Interrupt):
        build(dataroot, VERSION, out, progress=False)
    assert not out.exists() and (tmp_path / f".{out.name}.work").is_dir()
    resumed = record_scenes(monkeypatch)
    dataset = build(dataroot, VERSION, out, progress=False)
    assert processed == ["scene-0001"] and resumed == ["scene-0003"]
    assert_same_dataset(dataset, built)
    assert not (tmp_path / f".{out.name}.work").exists()


def test_build_interrupted_while_cutting_rewrites_only_that_scene(built, dataroot: Path,
                                                                 tmp_path: Path,
                                                                 monkeypatch) -> None:
    out = tmp_path / built.path.name
    started = interrupt_second_scene(monkeypatch, after_images=5)
    with pytest.raises(Interrupt):
        build(dataroot, VERSION, out, progress=False)
    assert started == ["scene-0001", "scene-0003"]
    work = tmp_path / f".{out.name}.work"
    summaries = sorted(work.glob("scenes/*/summary.json"))
    assert len(summaries) == 1  # the first scene is done, the second is not marked
    first = json.loads(summaries[0].read_text())
    end = 128 + first["crop_rows"]["count"] * 96 * 96 * 3
    crops = work / "crops.npy"
    data = crops.read_bytes()
    assert data[end:].strip(b"\x00")  # some of the second scene's rows were written
    # Whatever the interrupted scene left behind is overwritten when it is redone.
    crops.write_bytes(data[:end] + b"\xab" * (len(data) - end))
    resumed = record_scenes(monkeypatch)
    assert_same_dataset(build(dataroot, VERSION, out, progress=False), built)
    assert resumed == ["scene-0003"]


def test_failed_assembly_keeps_the_cut_scenes(built, dataroot: Path, tmp_path: Path,
                                              monkeypatch) -> None:
    from benchmark.data.nuscenes import assemble as assemble_module

    out = tmp_path / built.path.name

    def failing(*args, **kwargs):
        raise Interrupt

    with monkeypatch.context() as patch:
        patch.setattr(assemble_module, "instance_splits", failing)
        with pytest.raises(Interrupt):
            build(dataroot, VERSION, out, progress=False)
    assert (tmp_path / f".{out.name}.work" / "crops.npy").is_file()
    assert [p.name for p in tmp_path.iterdir()] == [f".{out.name}.work"]
    resumed = record_scenes(monkeypatch)
    assert_same_dataset(build(dataroot, VERSION, out, progress=False), built)
    assert resumed == []


def test_a_lost_crops_file_redoes_every_scene(built, dataroot: Path, tmp_path: Path,
                                              monkeypatch) -> None:
    out = tmp_path / built.path.name
    interrupt_second_scene(monkeypatch)
    with pytest.raises(Interrupt):
        build(dataroot, VERSION, out, progress=False)
    (tmp_path / f".{out.name}.work" / "crops.npy").unlink()
    resumed = record_scenes(monkeypatch)
    assert_same_dataset(build(dataroot, VERSION, out, progress=False), built)
    assert resumed == ["scene-0001", "scene-0003"]


def test_other_options_start_over(dataroot: Path, tmp_path: Path, monkeypatch) -> None:
    interrupt_second_scene(monkeypatch)
    with pytest.raises(Interrupt):
        build(dataroot, VERSION, tmp_path / "ds", progress=False)
    again = record_scenes(monkeypatch)
    build(dataroot, VERSION, tmp_path / "ds", stride=2, progress=False)
    assert again == ["scene-0001", "scene-0003"]


def test_workers_use_processes_and_change_nothing(built, dataroot: Path, tmp_path: Path,
                                                  monkeypatch) -> None:
    started: list[int] = []

    class Recording(scaleout._ProcessPool):
        def __init__(self, max_workers, **kwargs):
            started.append(max_workers)
            super().__init__(max_workers, **kwargs)

    monkeypatch.setattr(scaleout, "_ProcessPool", Recording)
    monkeypatch.setattr(scaleout, "_cores", lambda: 8)
    dataset = build(dataroot, VERSION, tmp_path / built.path.name, workers=2, progress=False)
    assert started == [2]
    assert dataset.fingerprint == built.fingerprint


def test_a_folder_name_that_is_no_file_name_gives_a_derived_dataset_name(
        dataroot: Path, tmp_path: Path) -> None:
    """Built into 'my set', the dataset is 'my-set' (what records and checkpoints use), and
    it is the dataset built into 'my-set' byte for byte."""
    from benchmark import checkpoints
    from benchmark.results import record_path

    spaced = build(dataroot, VERSION, tmp_path / "my set", progress=False)
    assert spaced.name == spaced.manifest["name"] == "my-set"
    assert spaced.path == tmp_path / "my set"
    assert record_path(tmp_path / "results", spaced.name, "dipa").parent.name == "my-set"
    assert checkpoints.checkpoint_dir(spaced, "dipa").parent.name.startswith("my-set-")
    named = build(dataroot, VERSION, tmp_path / "my-set", progress=False)
    assert named.fingerprint == spaced.fingerprint


def test_rebuilding_gives_the_same_fingerprint(built, dataroot: Path, tmp_path: Path) -> None:
    again = build(dataroot, VERSION, tmp_path / built.path.name, progress=False)
    assert again.fingerprint == built.fingerprint


# --- verification ----------------------------------------------------------------------------


def test_verify_detects_a_flipped_byte_in_any_file(built, tmp_path: Path) -> None:
    files = sorted(built.manifest["files"])
    assert {"crops.npy", "frames.parquet", "tracks.parquet",
            "splits/test/motion_changes.npy"} <= set(files)
    for rel in files:
        copy = tmp_path / rel.replace("/", "_")
        shutil.copytree(built.path, copy)
        path = copy / rel
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0x01
        path.write_bytes(bytes(data))
        problems = open_dataset(copy).verify()
        assert len(problems) == 1 and rel in problems[0] and "SHA-256" in problems[0]
        shutil.rmtree(copy)
    copy = tmp_path / "manifest"
    shutil.copytree(built.path, copy)
    manifest = bytearray((copy / "manifest.json").read_bytes())
    manifest[manifest.index(b'"crop_size": 96') + 14] ^= 0x01  # 96 -> 97
    (copy / "manifest.json").write_bytes(bytes(manifest))
    assert open_dataset(copy).fingerprint != built.fingerprint

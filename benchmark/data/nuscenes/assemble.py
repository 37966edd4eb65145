"""Assembling the finished scenes of a build into one dataset through ``DatasetWriter``.

Scenes are taken in order of scene name; inside a scene, tracks and instances keep the
scene's order (instance token, camera channel, time). Track ids and dataset-wide instance
ids count up in that order across all splits, so ids depend only on the data and options.
Crops are not copied: the build's crops file (see :mod:`cropfile`), already in this
order, is moved into the dataset, and a scene's crop rows are offset by its first row there.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from benchmark.data.format import CROPS, SPLITS, Dataset, DatasetWriter, SplitArrays
from benchmark.data.nuscenes.cropfile import CropFile
from benchmark.data.nuscenes.scene import SUMMARY, VIEWS
from benchmark.data.nuscenes.splits import divide_instances
from benchmark.data.sets import INITIATION

#: Manifest definition of the ``initiation`` evaluation set (DESIGN §2).
INITIATION_DEFINITION = {
    "definition": "test instances whose t0 lies in [cue, onset) of a motion initiation "
                  "(pedbench_behaviour.json of the synthetic dataroot)",
    "source": "pedbench_behaviour.json",
}

#: instance token -> (n, 2) true (cue, onset) timestamps of its motion initiations, us.
Initiations = Mapping[str, np.ndarray]


@dataclass(frozen=True)
class FinishedScene:
    """A processed scene: its folder and its role (``"test"`` or ``"trainval"``)."""

    name: str
    folder: Path
    role: str

    @cached_property
    def summary(self) -> dict[str, Any]:
        return json.loads((self.folder / SUMMARY).read_text("utf-8"))


def instance_splits(scenes: Sequence[FinishedScene], seed: int) -> dict[str, str]:
    """Instance token -> split for every instance with at least one prediction instance."""
    trainval, test = [], []
    for scene in scenes:
        tokens = scene.summary["instances_per_token"]
        (test if scene.role == "test" else trainval).extend(tokens)
    splits = divide_instances(trainval, seed)
    splits.update({token: "test" for token in test})
    return splits


class _SplitFiller:
    """The split arrays, allocated once at their final size and filled scene by scene (a
    concatenation at the end would hold every instance twice)."""

    def __init__(self, sizes: Mapping[str, int], history_steps: int, future_steps: int) -> None:
        self.arrays = {
            split: SplitArrays(
                history=np.empty((n, history_steps, 2)),
                future=np.empty((n, future_steps, 2)),
                crop_index=np.empty((n, history_steps), dtype=np.int64),
                instance_id=np.empty(n, dtype=np.int64),
                track_id=np.empty(n, dtype=np.int64),
            )
            for split, n in sizes.items()
        }
        self.filled = dict.fromkeys(sizes, 0)

    def add(self, split: str, **values: np.ndarray) -> None:
        start = self.filled[split]
        stop = start + len(values["instance_id"])
        for field, value in values.items():
            getattr(self.arrays[split], field)[start:stop] = value
        self.filled[split] = stop

    def result(self, split: str) -> SplitArrays:
        if self.filled[split] != len(self.arrays[split].instance_id):
            raise AssertionError(f"split {split}: instance count differs from the summaries")
        return self.arrays[split]


def _split_sizes(scenes: Sequence[FinishedScene], split_of: Mapping[str, str]) -> dict[str, int]:
    sizes = dict.fromkeys(SPLITS, 0)
    for scene in scenes:
        for token, count in scene.summary["instances_per_token"].items():
            sizes[split_of[token]] += int(count)
    return sizes


def assemble(scenes: Sequence[FinishedScene], crops: CropFile, out: Path, *, name: str,
             seed: int, history_steps: int, future_steps: int, horizons_s: Sequence[float],
             rate_hz: float, source: Mapping[str, Any], builder: Mapping[str, Any],
             counts: Mapping[str, Any], initiations: Initiations | None = None) -> Dataset:
    """Write the dataset at ``out`` from the finished scenes (any order; sorted here) and the
    finished crops file, which is moved into the dataset; a failure leaves no partial
    dataset. With ``initiations`` (behaviour truth, synthetic dataroots only) the dataset
    gets the ``initiation`` evaluation set. The images the scenes skipped are listed in
    ``skipped_images.csv``, in scene order."""
    scenes = sorted(scenes, key=lambda s: (s.name, s.folder.name))
    first_rows = _first_crop_rows(scenes)
    with DatasetWriter(out, name=name, crop_size=crops.crop_size,
                       leftovers=(crops.path.parent,)) as writer:
        # Hashed in the background while the tables and splits are written.
        writer.adopt_crops(crops.path, int(first_rows[-1]))
        try:
            in_window = _write_scenes(writer, scenes, first_rows[:-1], seed, history_steps,
                                      future_steps, initiations)
            subsets = None if initiations is None else {
                INITIATION: (in_window, INITIATION_DEFINITION)}
            views = np.concatenate([np.load(s.folder / VIEWS) for s in scenes]) if scenes \
                else np.zeros((0, 3))
            writer.write_skipped_images([(file, reason) for s in scenes
                                         for file, reason in s.summary["skipped_images"]])
            return writer.finish(source=source, builder=builder, rate_hz=rate_hz,
                                 history_steps=history_steps, future_steps=future_steps,
                                 horizons_s=horizons_s, counts=counts, subsets=subsets,
                                 views=views)
        except BaseException:
            # Give the crops back to the work folder, so a resumed build redoes no scene.
            if (writer.tmp_dir / CROPS).is_file():
                os.replace(writer.tmp_dir / CROPS, crops.path)
            raise


def _write_scenes(writer: DatasetWriter, scenes: Sequence[FinishedScene],
                  first_rows: np.ndarray, seed: int, history_steps: int,
                  future_steps: int, initiations: Initiations | None) -> np.ndarray:
    """The tables and split arrays of all scenes, with dataset-wide ids; returns the test
    rows whose t0 lies in an initiation's cue window (empty without ``initiations``)."""
    split_of = instance_splits(scenes, seed)
    filler = _SplitFiller(_split_sizes(scenes, split_of), history_steps, future_steps)
    tracks_all, frames_all, in_window = [], [], []
    next_track = next_instance = 0
    for scene, first_row in zip(scenes, first_rows, strict=True):
        first_test = filler.filled["test"]
        tracks, frames, n, cue_rows = _add_scene(scene, int(first_row), split_of, filler,
                                                 next_track, next_instance, initiations or {})
        in_window.append(first_test + cue_rows)
        tracks_all.append(tracks)
        frames_all.append(frames)
        next_track += len(tracks)
        next_instance += n
    writer.write_table("tracks", pd.concat(tracks_all, ignore_index=True))
    writer.write_table("frames", pd.concat(frames_all, ignore_index=True))
    for split in SPLITS:
        writer.write_split(split, filler.result(split))
    return np.concatenate(in_window).astype(np.int64) if in_window else np.zeros(0, np.int64)


def in_cue_window(tokens: np.ndarray, t0_us: np.ndarray, initiations: Initiations) -> np.ndarray:
    """(N,) whether each instance's t0 lies in [cue, onset) of one of its pedestrian's
    motion initiations.

    Args:
        tokens: (N,) instance token of each prediction instance.
        t0_us: (N,) its t0, microseconds.
        initiations: instance token -> (n, 2) (cue, onset) timestamps, microseconds.
    """
    inside = np.zeros(len(tokens), dtype=bool)
    for i, (token, t0) in enumerate(zip(tokens, t0_us, strict=True)):
        windows = initiations.get(token)
        if windows is not None and len(windows):
            inside[i] = bool(((windows[:, 0] <= t0) & (t0 < windows[:, 1])).any())
    return inside


def _first_crop_rows(scenes: Sequence[FinishedScene]) -> np.ndarray:
    """(len(scenes) + 1,) first crop row of each scene and the total; scenes must tile the
    crops file in their order."""
    first = [scene.summary["crop_rows"]["first"] for scene in scenes]
    count = [scene.summary["crop_rows"]["count"] for scene in scenes]
    bounds = np.concatenate([[0], np.cumsum(count, dtype=np.int64)])
    if not np.array_equal(first, bounds[:-1]):
        raise AssertionError("the scenes' crop rows do not follow the scene order")
    return bounds


def _add_scene(scene: FinishedScene, first_row: int, split_of: Mapping[str, str],
               filler: _SplitFiller, next_track: int, next_instance: int,
               initiations: Initiations) -> tuple[pd.DataFrame, pd.DataFrame, int, np.ndarray]:
    """One scene's tracks and frames with dataset-wide ids, its instances added to
    ``filler``; returns the two tables, the scene's instance count and which of its test
    instances (rows counted from its first one) are in a cue window."""
    tracks = pd.read_parquet(scene.folder / "tracks.parquet")
    frames = pd.read_parquet(scene.folder / "frames.parquet")
    with np.load(scene.folder / "instances.npz") as npz:
        inst = {k: npz[k] for k in npz.files}
    track_split = tracks["instance_token"].map(split_of).to_numpy(object)
    track_id = next_track + tracks["track"].to_numpy(np.int64)
    instance_id = next_instance + np.arange(len(inst["track"]), dtype=np.int64)
    split = track_split[inst["track"]] if len(inst["track"]) else np.zeros(0, object)
    test = np.flatnonzero(split == "test")
    tokens = tracks["instance_token"].to_numpy(object)[inst["track"][test]]
    cue_rows = np.flatnonzero(in_cue_window(tokens, inst["t0_timestamp_us"][test], initiations))
    for name in SPLITS:
        rows = np.flatnonzero(split == name)
        if len(rows):
            filler.add(name, history=inst["history"][rows], future=inst["future"][rows],
                       crop_index=first_row + inst["crop"][rows],
                       instance_id=instance_id[rows], track_id=track_id[inst["track"][rows]])
    return (_tracks(tracks, track_id, scene.name, track_split),
            _frames(frames, next_track, first_row), len(instance_id), cue_rows)


def _tracks(tracks: pd.DataFrame, track_id: np.ndarray, scene_name: str,
            split: np.ndarray) -> pd.DataFrame:
    out = tracks.drop(columns="track")
    out.insert(0, "track_id", track_id)
    out.insert(2, "scene_name", scene_name)
    out["split"] = pd.array(split, dtype="str") if len(split) else pd.array([], dtype="str")
    return out


def _frames(frames: pd.DataFrame, first_track: int, first_row: int) -> pd.DataFrame:
    out = frames.drop(columns=["track", "crop"])
    out.insert(0, "track_id", first_track + frames["track"].to_numpy(np.int64))
    crop = frames["crop"].to_numpy(np.int64)
    out["crop_index"] = np.where(crop >= 0, first_row + crop, -1)
    return out

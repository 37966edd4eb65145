"""Leave-one-scene-out ETH/UCY datasets in the pedbench format.

The input is the Social-GAN folder layout, one fold per scene::

    <path>/<scene>/train/*.txt    the other scenes' recordings, earlier ~80 % of each
    <path>/<scene>/val/*.txt      the rest of those recordings
    <path>/<scene>/test/*.txt     the scene's own complete recording(s)

and each split folder becomes the dataset split of the same name. Positions only (no
crops), sampled and scored as :mod:`benchmark.data.eth_ucy.folds` declares.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

from benchmark.data.eth_ucy.folds import HORIZONS_S, RATE_HZ, SCENES, dataset_name
from benchmark.data.eth_ucy.reader import Recording, read_recording
from benchmark.data.eth_ucy.windows import WindowOptions, cut_windows
from benchmark.data.format import (
    SPLITS,
    Dataset,
    DatasetWriter,
    SplitArrays,
    build_lock,
    check_replaceable,
    open_dataset,
)
from benchmark.errors import DatasetError
from benchmark.fileio import sha256_file

#: Bumped whenever the same inputs and options would give different instances.
BUILDER_VERSION = 1
SOURCE_KIND = "eth-ucy"


def scene_files(path: Path, scene: str) -> dict[str, list[Path]]:
    """The text files of each split of one fold, sorted by name."""
    if scene not in SCENES:
        close = difflib.get_close_matches(scene, SCENES, n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        raise DatasetError(f"unknown ETH/UCY scene {scene!r}; {hint}expected one of "
                           f"{', '.join(SCENES)} or all")
    if not (Path(path) / scene).is_dir():
        raise DatasetError(
            f"{Path(path) / scene}: no such folder; --path must be the folder holding "
            f"{', '.join(SCENES)} (the Social-GAN 'datasets' folder)"
        )
    files = {}
    for split in SPLITS:
        folder = Path(path) / scene / split
        found = sorted(folder.glob("*.txt")) if folder.is_dir() else []
        if not found:
            raise DatasetError(
                f"{folder}: missing or holds no .txt files; every scene folder needs "
                "train/, val/ and test/ in the Social-GAN layout"
            )
        files[split] = found
    return files


@dataclass
class _Collected:
    """Instances, tracks and frames gathered file by file."""

    splits: dict[str, SplitArrays] = field(default_factory=dict)
    tracks: list[pd.DataFrame] = field(default_factory=list)
    frames: list[pd.DataFrame] = field(default_factory=list)
    instances: list[pd.DataFrame] = field(default_factory=list)
    dropped: dict[str, int] = field(default_factory=dict)
    next_track: int = 0
    next_instance: int = 0


def build(
    path: Path,
    scene: str,
    out: Path,
    *,
    progress: bool = True,
    options: WindowOptions | None = None,
) -> Dataset:
    """Build the fold of ``scene`` from the Social-GAN folder ``path`` into ``out``.

    Args:
        path: the folder holding ``<scene>/train|val|test`` (e.g. Social-GAN's ``datasets``).
        scene: one of :data:`SCENES`; its own recordings form the test split.
        out: the dataset folder to write (replaced atomically when complete).
        progress: show a progress bar over the input files.
        options: windowing; the default is the Social-GAN protocol.
    """
    options = options or WindowOptions()
    root = Path(path)
    files = scene_files(root, scene)
    check_replaceable(Path(out))
    with build_lock(Path(out)):
        return _build(root, scene, Path(out), files, progress, options)


def _build(root: Path, scene: str, out: Path, files: dict[str, list[Path]], progress: bool,
           options: WindowOptions) -> Dataset:
    collected = _Collected()
    total = sum(len(found) for found in files.values())
    with tqdm(total=total, desc=f"eth-ucy {scene}", unit="file", disable=not progress) as bar:
        for split in SPLITS:
            parts = []
            for file in files[split]:
                rec = read_recording(file, file.relative_to(root).as_posix())
                parts.append(_add_recording(collected, rec, split, options))
                bar.update(1)
            collected.splits[split] = _concat_split(parts, options.history_steps)
            collected.dropped[split] = sum(p["dropped"] for p in parts)
    return _write(collected, out, scene, _source(root, scene, files), options)


def _source(root: Path, scene: str, files: dict[str, list[Path]]) -> dict[str, Any]:
    """The manifest's source: every input file with its SHA-256, relative to ``root``."""
    hashes = {f.relative_to(root).as_posix(): sha256_file(f)
              for split in SPLITS for f in files[split]}
    return {"kind": SOURCE_KIND, "scene": scene, "files": hashes}


def _builder_options(options: WindowOptions) -> dict[str, Any]:
    return {"builder_version": BUILDER_VERSION, **options.as_manifest()}


def _add_recording(
    collected: _Collected, rec: Recording, split: str, options: WindowOptions
) -> dict[str, Any]:
    """Window one recording; append its tracks, frames and instance rows to ``collected``."""
    windows = cut_windows(rec, options)
    peds, track_of_row = np.unique(rec.ped_id, return_inverse=True)
    track_of_row = track_of_row.astype(np.int64) + collected.next_track
    track_ids = np.arange(collected.next_track, collected.next_track + len(peds))
    collected.next_track += len(peds)
    collected.tracks.append(_tracks_table(rec, split, peds, track_ids, track_of_row))
    order = np.lexsort((rec.frame_id, track_of_row))
    collected.frames.append(pd.DataFrame({
        "track_id": track_of_row[order],
        "frame_id": rec.frame_id[order],
        "x": rec.xy[order, 0],
        "y": rec.xy[order, 1],
    }))
    n = len(windows.rows)
    instance_id = np.arange(collected.next_instance, collected.next_instance + n, dtype=np.int64)
    collected.next_instance += n
    t0 = windows.rows[:, options.history_steps - 1]
    collected.instances.append(pd.DataFrame({
        "instance_id": instance_id,
        "split": split,
        "track_id": track_of_row[t0],
        "t0_frame": rec.frame_id[t0],
    }))
    return {
        "xy": rec.xy[windows.rows],
        "instance_id": instance_id,
        "track_id": track_of_row[t0],
        "dropped": windows.dropped_sparse,
    }


def _tracks_table(
    rec: Recording, split: str, peds: np.ndarray, track_ids: np.ndarray, track_of_row: np.ndarray
) -> pd.DataFrame:
    local = track_of_row - track_ids[0]
    return pd.DataFrame({
        "track_id": track_ids,
        "split": split,
        "file": rec.name,
        "ped_id": peds,
        "first_frame": _per_track(np.minimum, rec.frame_id, local, len(peds)),
        "last_frame": _per_track(np.maximum, rec.frame_id, local, len(peds)),
        "num_frames": np.bincount(local, minlength=len(peds)),
    })


def _per_track(reduce: np.ufunc, values: np.ndarray, local: np.ndarray, n: int) -> np.ndarray:
    out = np.full(n, values[0], dtype=values.dtype)
    reduce.at(out, local, values)
    return out


def _concat_split(parts: list[dict[str, Any]], history_steps: int) -> SplitArrays:
    xy = np.concatenate([p["xy"] for p in parts])
    n = len(xy)
    return SplitArrays(
        history=np.ascontiguousarray(xy[:, :history_steps]),
        future=np.ascontiguousarray(xy[:, history_steps:]),
        crop_index=np.full((n, history_steps), -1, dtype=np.int64),
        instance_id=np.concatenate([p["instance_id"] for p in parts]),
        track_id=np.concatenate([p["track_id"] for p in parts]),
    )


def _write(
    collected: _Collected, out: Path, scene: str, source: dict[str, Any], options: WindowOptions
) -> Dataset:
    if not len(collected.splits["test"].instance_id):
        raise DatasetError(
            f"ETH/UCY scene {scene!r}: the test recordings hold no complete {options.length}-"
            f"frame window with {options.min_pedestrians} or more pedestrians"
        )
    with DatasetWriter(out, name=dataset_name(scene), crop_size=None) as writer:
        for split, arrays in collected.splits.items():
            writer.write_split(split, arrays)
        writer.write_table("tracks", pd.concat(collected.tracks, ignore_index=True))
        writer.write_table("frames", pd.concat(collected.frames, ignore_index=True))
        writer.write_table("instances", pd.concat(collected.instances, ignore_index=True))
        return writer.finish(
            source=source,
            builder=_builder_options(options),
            rate_hz=RATE_HZ,
            history_steps=options.history_steps,
            future_steps=options.future_steps,
            horizons_s=list(HORIZONS_S),
            counts={
                "tracks": collected.next_track,
                "dropped_sparse_windows": dict(collected.dropped),
            },
        )


def build_all(
    path: Path,
    out_dir: Path,
    *,
    progress: bool = True,
    options: WindowOptions | None = None,
    scenes: Iterable[str] = SCENES,
) -> dict[str, Dataset]:
    """Build every fold into ``out_dir/<scene>``; folds already built from the same files
    with the same options are kept, so an interrupted run resumes where it stopped."""
    options = options or WindowOptions()
    built = {}
    for scene in scenes:
        out = Path(out_dir) / scene
        current = _up_to_date(Path(path), scene, out, options)
        built[scene] = current or build(path, scene, out, progress=progress, options=options)
    return built


def _up_to_date(path: Path, scene: str, out: Path, options: WindowOptions) -> Dataset | None:
    """The dataset at ``out`` if it was built from exactly these files and options."""
    if not (out / "manifest.json").is_file():
        return None
    try:
        dataset = open_dataset(out)
    except DatasetError:
        return None
    manifest = dataset.manifest
    same = (manifest["source"] == _source(path, scene, scene_files(path, scene))
            and manifest["builder"] == _builder_options(options))
    return dataset if same else None

"""Processing one scene in two passes: plan (views, tracks, instances and the crop rows they
need; no image is read), then cut (each needed image decoded once, its crops written at
their rows of the build's crops file, and the scene's tables written to a folder).

The folder (written under a temporary name and renamed when complete, after every crop
row is written) holds ``frames.parquet``, ``tracks.parquet``, ``instances.npz``,
``views.npy`` (the camera behind each crop row) and ``summary.json``; the builder assembles
the dataset from these. Crop rows are local to the
scene (row ``r`` is row ``first + r`` of the crops file, ``first`` in the summary). The row
count comes from the plan; when an image turns out unusable its rows are left zero and the
instances that needed it are dropped, so those rows, and the crops of other views only those
instances used, stay in the file unreferenced (counted as ``crops_unreferenced``); the
summary names each such image and why it was skipped (``skipped_images``).
"""

from __future__ import annotations

import os
import shutil
import uuid
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from benchmark.data.nuscenes.cropfile import CropFile
from benchmark.data.nuscenes.crops import (
    DEFAULT_CROP_SIZE,
    IMAGE_PROBLEMS,
    crop_windows,
    cut_square,
    read_image,
)
from benchmark.data.nuscenes.inputs import SceneInput
from benchmark.data.nuscenes.interpolate import anchored_grid, full_grid, keyframe_anchors
from benchmark.data.nuscenes.plan import Plan, plan_tracks
from benchmark.data.nuscenes.views import ViewThresholds, camera_views, crop_views
from benchmark.fileio import write_json_atomic

ANCHORS = ("all", "keyframe")
#: Grid steps of an instance's history (t0 included) and of its future, 10 Hz.
HISTORY_STEPS = 10
FUTURE_STEPS = 30
SUMMARY = "summary.json"
VIEWS = "views.npy"


@dataclass(frozen=True)
class SceneSettings:
    """The options that shape a scene's output."""

    anchor: str = "all"
    stride: int = 1
    crop_size: int = DEFAULT_CROP_SIZE
    history_steps: int = HISTORY_STEPS
    future_steps: int = FUTURE_STEPS
    thresholds: ViewThresholds = field(default_factory=ViewThresholds)


@dataclass(frozen=True)
class _Window:
    pedestrian: int
    grid_us: np.ndarray  # (G,) microseconds
    positions: np.ndarray  # (G, 2) global metres
    view_steps: int  # views are computed for grid steps 0 .. view_steps - 1
    limit_us: int  # latest annotation a view's box may use


def _windows(scene: SceneInput, s: SceneSettings) -> list[_Window]:
    keys = scene.pedestrians.keys
    grids: list[tuple[int, np.ndarray, int, int]] = []  # pedestrian, grid, view steps, limit
    for p in range(len(scene.pedestrians)):
        times = keys.times_us[keys.starts[p] : keys.starts[p + 1]]
        if s.anchor == "all":
            grid = full_grid(times)
            if len(grid) >= s.history_steps + s.future_steps:
                grids.append((p, grid, len(grid), int(times[-1])))
            continue
        for k in keyframe_anchors(times, s.history_steps, s.future_steps)[:: s.stride]:
            grid = anchored_grid(int(times[k]), s.history_steps, s.future_steps)
            grids.append((p, grid, s.history_steps, int(times[k])))
    if not grids:
        return []
    # Grid times up to t0 are interpolated between annotations up to t0 (an anchor is an
    # annotation time, and exact hits ignore the neighbours), which keeps the variant causal.
    owner = np.concatenate([np.full(len(g[1]), g[0]) for g in grids])
    centres = keys.interpolate(owner, np.concatenate([g[1] for g in grids])).centres
    bounds = np.cumsum([0] + [len(g[1]) for g in grids])
    return [_Window(p, grid, centres[a:b, :2], steps, limit)
            for (p, grid, steps, limit), a, b in zip(grids, bounds[:-1], bounds[1:], strict=True)]


@dataclass
class _Candidates:
    """The candidate-view table of a scene (see :mod:`plan`), one row per view, ordered by
    window, camera and step."""

    window: np.ndarray
    camera: np.ndarray
    step: np.ndarray
    image: np.ndarray
    kept: np.ndarray
    box: np.ndarray
    visible: np.ndarray


def _candidates(scene: SceneInput, windows: list[_Window], s: SceneSettings) -> _Candidates:
    if not windows or not scene.cameras:
        empty = np.zeros(0, dtype=np.int64)
        return _Candidates(empty, empty, empty, empty, empty.astype(bool),
                           np.zeros((0, 4)), np.zeros((0, 4)))
    step = np.concatenate([np.arange(w.view_steps) for w in windows])
    window = np.concatenate([np.full(w.view_steps, i) for i, w in enumerate(windows)])
    query = np.concatenate([w.grid_us[: w.view_steps] for w in windows])
    limit = np.concatenate([np.full(w.view_steps, w.limit_us) for w in windows])
    owner = np.array([w.pedestrian for w in windows])[window]
    blocks = []
    for c, stream in enumerate(scene.cameras):
        v = camera_views(scene.pedestrians.keys, owner, stream, query, limit, s.thresholds,
                         causal=s.anchor == "keyframe")
        blocks.append((window, np.full(len(step), c), step, v.image, v.kept, v.box,
                       v.visible_box))
    columns = [np.concatenate(parts) for parts in zip(*blocks, strict=True)]
    order = np.lexsort((columns[2], columns[1], columns[0]))
    return _Candidates(*(column[order] for column in columns))


def _plan(c: _Candidates, windows: list[_Window], s: SceneSettings) -> Plan:
    # In the causal variant the stride already thinned the anchors.
    stride = s.stride if s.anchor == "all" else 1
    window_steps = np.array([len(w.grid_us) for w in windows], dtype=np.int64)
    return plan_tracks(c.window, c.camera, c.step, c.kept, window_steps,
                       history_steps=s.history_steps, future_steps=s.future_steps, stride=stride)


@dataclass(frozen=True)
class ScenePlan:
    """A scene's views, tracks and instances, and the crops they need: everything known
    before an image is decoded.

    Attributes:
        windows: the pedestrians' grids.
        candidates: the candidate-view table.
        plan: its tracks and instances.
        crop_order: (M,) candidate row of each of the scene's M crop rows, in row order
            (by camera, image, candidate row, so each image's crops are adjacent).
    """

    windows: list[_Window]
    candidates: _Candidates
    plan: Plan
    crop_order: np.ndarray

    @property
    def crop_rows(self) -> int:
        return len(self.crop_order)


def plan_scene(scene: SceneInput, settings: SceneSettings) -> ScenePlan:
    """Views, tracks, instances and the crop rows of one scene (no image is read)."""
    windows = _windows(scene, settings)
    cand = _candidates(scene, windows, settings)
    plan = _plan(cand, windows, settings)
    needed = plan.needed_rows()
    order = needed[np.lexsort((needed, cand.image[needed], cand.camera[needed]))]
    return ScenePlan(windows, cand, plan, order)


def cut_scene(scene: SceneInput, planned: ScenePlan, settings: SceneSettings, crops: CropFile,
              first_row: int, out_dir: Path) -> dict[str, Any]:
    """Cut a planned scene's crops into rows ``first_row`` .. of ``crops``, then write its
    tables into ``out_dir`` (replaced atomically; the summary in it marks the scene done, so
    it appears only after every row is written). Returns the summary."""
    windows, cand, plan = planned.windows, planned.candidates, planned.plan
    crop_of_row, skipped, decoded = _cut_crops(scene, cand, planned.crop_order,
                                               settings.crop_size, crops, first_row)
    problems = Counter(problem for _, problem in skipped)
    if problems:
        # Fewer views can only remove instances (see plan), so every crop the new plan
        # needs is already cut; the other rows stay in the file, unreferenced.
        cand = replace(cand, kept=cand.kept & (crop_of_row != _BAD_IMAGE))
        plan = _plan(cand, windows, settings)
    tmp = out_dir.with_name(f".{out_dir.name}.tmp-{uuid.uuid4().hex}")
    tmp.mkdir(parents=True)
    try:
        summary = _write_outputs(scene, windows, cand, plan, crop_of_row, settings, tmp)
        np.save(tmp / VIEWS, _views(scene, planned))
        summary["counts"]["images_decoded"] = decoded
        summary["counts"].update({f"images_{p}": problems[p] for p in IMAGE_PROBLEMS})
        summary["skipped_images"] = [list(pair) for pair in skipped]
        summary["crop_rows"] = {"first": first_row, "count": planned.crop_rows}
        write_json_atomic(tmp / SUMMARY, summary)
        if out_dir.exists():
            shutil.rmtree(out_dir)
        os.replace(tmp, out_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return summary


_BAD_IMAGE = -2


def _views(scene: SceneInput, planned: ScenePlan) -> np.ndarray:
    """(M, 3) the camera behind each of the scene's crop rows (see :func:`crop_views`)."""
    order, cand = planned.crop_order, planned.candidates
    views = np.zeros((len(order), 3))
    windows = crop_windows(cand.box[order])
    for c, stream in enumerate(scene.cameras):
        rows = np.flatnonzero(cand.camera[order] == c)
        if len(rows):
            views[rows] = crop_views(stream, cand.image[order[rows]], windows[rows])
    return views


def _cut_crops(scene: SceneInput, cand: _Candidates, order: np.ndarray, size: int,
               crops: CropFile, first_row: int
               ) -> tuple[np.ndarray, list[tuple[str, str]], int]:
    """Decode each image the crop rows ``order`` need once and write its crops at their rows.

    Returns the scene crop row of each candidate view (-1 without a crop, ``_BAD_IMAGE`` for
    views whose image is unusable), the (file name, problem) of each unusable image in the
    order met, and the number of images decoded.
    """
    windows = crop_windows(cand.box[order])
    crop_of_row = np.full(len(cand.kept), -1, dtype=np.int64)
    crop_of_row[order] = np.arange(len(order))
    skipped: list[tuple[str, str]] = []
    decoded = 0
    pairs = np.stack([cand.camera[order], cand.image[order]], axis=1)
    bounds = np.flatnonzero(np.any(np.diff(pairs, axis=0) != 0, axis=1)) + 1
    starts = np.concatenate([[0], bounds]) if len(order) else np.zeros(0, dtype=np.int64)
    ends = np.append(bounds, len(order)) if len(order) else starts
    fd = os.open(crops.path, os.O_WRONLY)
    try:
        for start, end in zip(starts, ends, strict=True):
            c, img = int(cand.camera[order[start]]), int(cand.image[order[start]])
            stream = scene.cameras[c]
            image, problem = read_image(scene.dataroot / stream.filenames[img],
                                        int(stream.widths[img]), int(stream.heights[img]))
            batch = np.zeros((end - start, size, size, 3), dtype=np.uint8)
            if problem is None:
                decoded += 1
                for i, (left, top, side) in enumerate(windows[start:end]):
                    cut_square(image, int(left), int(top), int(side), size, out=batch[i])
            else:  # its rows are written as zeros: a resumed build may find a stale crop there
                skipped.append((str(stream.filenames[img]), problem))
                crop_of_row[(cand.camera == c) & (cand.image == img)] = _BAD_IMAGE
            crops.write(fd, first_row + int(start), batch)
    finally:
        os.close(fd)
    return crop_of_row, skipped, decoded


@dataclass(frozen=True)
class _Grids:
    """All windows' grids end to end: window w owns rows offsets[w]:offsets[w + 1]."""

    offsets: np.ndarray  # (W + 1,)
    positions: np.ndarray  # (sum G, 2) global metres
    times_us: np.ndarray  # (sum G,)
    pedestrian: np.ndarray  # (W,)

    @classmethod
    def of(cls, windows: list[_Window]) -> _Grids:
        if not windows:
            return cls(np.zeros(1, np.int64), np.zeros((0, 2)), np.zeros(0, np.int64),
                       np.zeros(0, np.int64))
        return cls(np.cumsum([0] + [len(w.grid_us) for w in windows]),
                   np.concatenate([w.positions for w in windows]),
                   np.concatenate([w.grid_us for w in windows]),
                   np.array([w.pedestrian for w in windows], dtype=np.int64))

    def row(self, cand: _Candidates, rows: np.ndarray) -> np.ndarray:
        """Grid row of candidate views."""
        return self.offsets[cand.window[rows]] + cand.step[rows]


def _write_outputs(scene: SceneInput, windows: list[_Window], cand: _Candidates, plan: Plan,
                   crop_of_row: np.ndarray, s: SceneSettings, folder: Path) -> dict[str, Any]:
    grids = _Grids.of(windows)
    needed = np.zeros(len(cand.kept), dtype=bool)
    needed[plan.needed_rows()] = True
    frames = _frames_table(scene, grids, cand, plan, np.where(needed, crop_of_row, -1))
    frames.to_parquet(folder / "frames.parquet", index=False)
    tracks = _tracks_table(scene, grids, frames, windows, cand, plan)
    tracks.to_parquet(folder / "tracks.parquet", index=False)
    _write_instances(folder, grids, cand, plan, crop_of_row, s.future_steps)
    counts = {
        "pedestrians": len(scene.pedestrians),
        "windows": len(windows),
        "candidate_views": int((cand.image >= 0).sum()),
        "kept_views": int(cand.kept.sum()),
        "tracks": plan.num_tracks,
        "instances": len(plan.t0_rows),
        "crops": int(needed.sum()),
    }
    tokens = tracks["instance_token"].to_numpy(object)[plan.instance_track]
    per_token = pd.Series(tokens, dtype=object).value_counts().sort_index()
    return {"scene_token": scene.token, "scene_name": scene.name, "counts": counts,
            "instances_per_token": {str(k): int(v) for k, v in per_token.items()}}


def _frames_table(scene: SceneInput, grids: _Grids, cand: _Candidates, plan: Plan,
                  crop: np.ndarray) -> pd.DataFrame:
    rows = plan.track_rows
    flat = grids.row(cand, rows)
    tokens = np.append(scene.pedestrians.tokens, "").astype(object)
    channels = np.array([c.channel for c in scene.cameras] or [""], dtype=object)
    image_ts, sd_token, key_frame = _image_columns(scene, cand.camera[rows], cand.image[rows])
    corners = ("x0", "y0", "x1", "y1")
    return pd.DataFrame({
        "track": plan.track_of_row,
        "step": cand.step[rows],
        "instance_token": tokens[grids.pedestrian[cand.window[rows]]] if len(rows) else
        np.zeros(0, object),
        "channel": channels[cand.camera[rows]],
        "grid_timestamp_us": grids.times_us[flat],
        "image_timestamp_us": image_ts,
        "sample_data_token": sd_token,
        "is_key_frame": key_frame,
        "x": grids.positions[flat, 0],
        "y": grids.positions[flat, 1],
        **{f"box_{n}": cand.box[rows, i] for i, n in enumerate(corners)},
        **{f"visible_{n}": cand.visible[rows, i] for i, n in enumerate(corners)},
        "crop": crop[rows],
    })


def _image_columns(scene: SceneInput, camera: np.ndarray, image: np.ndarray):
    ts = np.zeros(len(camera), dtype=np.int64)
    token = np.empty(len(camera), dtype=object)
    key = np.zeros(len(camera), dtype=bool)
    for c, stream in enumerate(scene.cameras):
        rows = np.flatnonzero(camera == c)
        ts[rows] = stream.timestamps_us[image[rows]]
        token[rows] = stream.tokens[image[rows]]
        key[rows] = stream.is_key_frame[image[rows]]
    return ts, token, key


def _tracks_table(scene: SceneInput, grids: _Grids, frames: pd.DataFrame,
                  windows: list[_Window], cand: _Candidates, plan: Plan) -> pd.DataFrame:
    first_rows = np.flatnonzero(np.diff(plan.track_of_row, prepend=-1) != 0)
    win = cand.window[plan.track_rows[first_rows]]
    ped = grids.pedestrian[win] if len(win) else np.zeros(0, np.int64)
    steps = frames.groupby("track")["step"].agg(["min", "max"])
    return pd.DataFrame({
        "track": np.arange(plan.num_tracks, dtype=np.int64),
        "instance_token": scene.pedestrians.tokens[ped].astype(object),
        "category": scene.pedestrians.categories[ped].astype(object),
        "channel": frames["channel"].to_numpy()[first_rows],
        "first_step": steps["min"].to_numpy(np.int64),
        "last_step": steps["max"].to_numpy(np.int64),
        "grid_start_us": np.array([windows[w].grid_us[0] for w in win], dtype=np.int64),
    })


def _write_instances(folder: Path, grids: _Grids, cand: _Candidates, plan: Plan,
                     crop_of_row: np.ndarray, future_steps: int) -> None:
    t0_flat = grids.row(cand, plan.t0_rows)
    h = plan.history_rows.shape[1]
    history_index = t0_flat[:, None] + np.arange(-(h - 1), 1)[None, :]
    future_index = t0_flat[:, None] + np.arange(1, future_steps + 1)[None, :]
    crop = crop_of_row[plan.history_rows]
    if (crop < 0).any():
        raise AssertionError("an instance's history lacks a crop")  # a builder bug
    np.savez(
        folder / "instances.npz",
        track=plan.instance_track,
        t0_step=cand.step[plan.t0_rows],
        t0_timestamp_us=grids.times_us[t0_flat],
        history=grids.positions[history_index].reshape(len(t0_flat), h, 2),
        future=grids.positions[future_index].reshape(len(t0_flat), future_steps, 2),
        crop=crop,
    )

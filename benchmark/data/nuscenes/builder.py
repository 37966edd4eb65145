"""The NuScenes-Appearance builder: a nuScenes-format dataroot -> a pedbench dataset.

Work is streamed scene by scene into a work folder beside the output,
``<out parent>/.<out name>.work/``, tied to the build (tables' SHA-256, options, builder
output version): an interrupted build resumes without redoing finished scenes, a build with
other options or data starts over, and the dataset is assembled through ``DatasetWriter``
at the end (then the work folder is removed).

This process plans the scenes in order of scene name (cheap: no image is read), which fixes
where each scene's crops go in the one crops file of the work folder (``crops.npy``, see
:mod:`cropfile`); the cutting (decoding, cropping, writing the rows in place and the scene's
tables) is one task per scene on an executor of :mod:`benchmark.scaleout` while later scenes
are planned: this process when ``workers=1``, ``workers`` processes (started before the
tables load, so their start-up overlaps it), or a Dask cluster (``scheduler``). Each crop is
written once: the finished crops file becomes the dataset's by a rename, so a build needs
free disk for about the dataset's size. A scene's task writes its rows and then its folder
atomically, so a task run again after its worker died gives the same bytes. Results do not
depend on ``workers`` or ``scheduler``.

A synthetic dataroot (``benchmark.data.synthetic``) is treated exactly like real nuScenes;
its ``synthetic_config.json`` is recorded in the manifest's source.

Before any work starts the options are checked, an ``out`` that holds something other than a
dataset is refused, and a lock file beside it (``.<out name>.lock``) is taken for the whole
build, so a second build into the same ``out`` says so at once instead of racing for the
work folder. At most min(``workers``, cores, scenes) processes start. Ctrl-C: the scenes not
yet started are cancelled and the ones being cut finish (they are kept for the resumed
build), with neither worker tracebacks nor a hung pool; pool workers also end when the build
process dies, even by SIGKILL. A pool worker that dies stops the build with a sentence (the
next run resumes); on Dask its scene is run again on another worker.
"""

from __future__ import annotations

import json
import shutil
import warnings
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Executor, Future, wait
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from benchmark.data.format import (
    CROPS,
    Dataset,
    build_lock,
    check_replaceable,
    claim_work_folder,
    dataset_name,
)
from benchmark.data.nuscenes.assemble import FinishedScene, assemble
from benchmark.data.nuscenes.cropfile import CropFile
from benchmark.data.nuscenes.crops import DEFAULT_CROP_SIZE
from benchmark.data.nuscenes.inputs import SceneInput, scene_inputs
from benchmark.data.nuscenes.interpolate import GRID_STEP_US
from benchmark.data.nuscenes.jsontable import read_table
from benchmark.data.nuscenes.scene import (
    ANCHORS,
    FUTURE_STEPS,
    HISTORY_STEPS,
    SUMMARY,
    ScenePlan,
    SceneSettings,
    cut_scene,
    plan_scene,
)
from benchmark.data.nuscenes.splits import TRAIN_PARTS, VAL_PARTS, scene_role
from benchmark.data.nuscenes.tables import PEDESTRIAN_PREFIX, NuScenesTables
from benchmark.data.nuscenes.views import ViewThresholds
from benchmark.errors import DatasetError
from benchmark.scaleout import open_executor, slots, worker_count, worker_death

HORIZONS_S = (1.0, 2.0, 3.0)
#: Bumped whenever a scene's output changes meaning, so old work folders are not reused.
SCENE_OUTPUT_VERSION = 6
#: Bounds of the crop side S, pixels: below 8 nothing is visible; above 512 a crop costs
#: 0.8 MB, more than the camera image's pedestrian ever fills.
CROP_SIZE_RANGE = (8, 512)
_INTERRUPTED = "letting the scenes being cut finish (they are kept for the next run)"
_SUM_COUNTS = ("pedestrians", "tracks", "kept_views", "images_decoded", "images_missing",
               "images_truncated", "images_unreadable")


def build(
    dataroot: Path,
    version: str,
    out: Path,
    *,
    anchor: str = "all",
    stride: int = 1,
    crop_size: int = DEFAULT_CROP_SIZE,
    workers: int = 1,
    scheduler: str | None = None,
    seed: int = 0,
    name: str | None = None,
    progress: bool = True,
    pose_backend: str | None = None,
    **thresholds: float,
) -> Dataset:
    """Build NuScenes-Appearance from ``<dataroot>/<version>`` into the folder ``out``.

    Args:
        dataroot: nuScenes root folder (tables under ``<version>/``, images as in the tables).
        version: table folder name, e.g. ``v1.0-trainval``.
        out: the dataset folder to write (replaced atomically when complete).
        anchor: ``"all"`` (t0 at every 10 Hz step; each crop from the camera image nearest
            its grid time, which may be up to half a camera period later) or ``"keyframe"``
            (the causal variant: t0 only at keyframes, and each crop from the latest image
            taken at or before its grid time, so no input shows a moment after t0; see
            :mod:`benchmark.data.nuscenes.views`).
        stride: grid steps (``all``) or usable keyframes (``keyframe``) between instances.
        crop_size: S, the side of the stored crops, pixels.
        workers: processes that cut scenes (1: this process does); at most the cores and the
            scenes are used.
        scheduler: None (this machine, ``workers`` processes), ``"local"`` (a Dask
            ``LocalCluster`` of ``workers`` processes) or a Dask scheduler's address, whose
            workers must see ``dataroot`` and ``out``'s parent at the same paths (see
            :mod:`benchmark.scaleout`). The dataset is the same for every choice.
        seed: seed of the train/val division.
        name: dataset name in the manifest, refused before any work when it cannot be a file
            name (default: derived from the folder name of ``out``, see
            :func:`benchmark.data.format.dataset_name`).
        progress: show a progress bar.
        pose_backend: a pose backend (:data:`benchmark.pose.BACKENDS`) that fills
            ``keypoints.npy`` once the dataset is assembled (see
            :func:`benchmark.data.keypoints.add_keypoints`).
        **thresholds: view thresholds, see :class:`ViewThresholds`.
    """
    dataroot, out = Path(dataroot), Path(out)
    if scheduler is not None:  # the paths are sent to workers whose folder may be another
        dataroot, out = dataroot.absolute(), out.absolute()
    check_replaceable(out)
    name = dataset_name(out, name)
    _check_seed(seed)
    settings = _settings(anchor, stride, crop_size, workers, thresholds)
    if pose_backend is not None:
        _check_pose(pose_backend, dataroot, version)
    workers = worker_count(workers, _scene_count(dataroot, version))
    with build_lock(out):
        with open_executor(scheduler, workers, initializer=_one_thread,
                           interrupted=_INTERRUPTED) as executor:
            tables = NuScenesTables.load(dataroot, version)
            scenes, skipped = _scenes_with_a_split(tables)
            source = _source(tables)
            builder = _builder_options(settings, seed)
            work = _work_folder(out, {"source": source, "builder": builder,
                                      "scene_output_version": SCENE_OUTPUT_VERSION})
            finished = [FinishedScene(name_, work / "scenes" / token, role)
                        for token, (name_, role) in scenes.items()]
            crops = CropFile(work / CROPS, crop_size)
            if not crops.path.is_file():  # scenes marked done without their crops are not done
                shutil.rmtree(work / "scenes", ignore_errors=True)
                crops.create()
            _run_scenes(tables, finished, settings, crops, executor, progress=progress)
        crops.finish(sum(f.summary["crop_rows"]["count"] for f in finished))
        dataset = assemble(finished, crops, out, name=name, seed=seed,
                           history_steps=HISTORY_STEPS, future_steps=FUTURE_STEPS,
                           horizons_s=HORIZONS_S, rate_hz=1e6 / GRID_STEP_US, source=source,
                           builder=builder, counts=_counts(finished, skipped),
                           initiations=initiations(tables.dataroot, tables.version))
        shutil.rmtree(work, ignore_errors=True)
    if pose_backend is not None:  # after the build's lock: adding keypoints takes it again
        from benchmark.data.keypoints import add_keypoints

        dataset = add_keypoints(dataset, pose_backend, dataroot=dataroot,
                                progress=progress, workers=workers, scheduler=scheduler)
    return dataset


def _check_pose(backend: str, dataroot: Path, version: str) -> None:
    """Refuse a pose backend that cannot run here before any work starts."""
    from benchmark.pose import PoseError, check_backend

    check_backend(backend)
    if backend == "oracle" and not (dataroot / version / "synthetic_config.json").is_file():
        raise PoseError(f"{dataroot / version} is not a synthetic dataroot, so it has no true "
                        "joints for the oracle pose backend; use --pose blazepose")
    if backend == "blazepose":
        from benchmark.pose.blazepose import BlazePose

        BlazePose()  # raises with the install command when the extra is missing


def _scenes_with_a_split(tables: NuScenesTables) -> tuple[dict[str, tuple[str, str]], list[str]]:
    """token -> (name, role) of the scenes to build, by name; and the names skipped because
    they are in neither official list (warned about)."""
    order = tables.scenes.sort_values(["name", "token"], kind="stable")
    scenes, skipped = {}, []
    for token, name in zip(order["token"], order["name"], strict=True):
        role = scene_role(name)
        if role is None:
            skipped.append(name)
        else:
            scenes[token] = (name, role)
    if skipped:
        warnings.warn(f"{len(skipped)} scene(s) are in neither the official nuScenes train nor "
                      f"val list and are skipped: {', '.join(skipped[:5])}"
                      f"{' ...' if len(skipped) > 5 else ''}", stacklevel=3)
    if not scenes:
        raise DatasetError(f"{tables.dataroot / tables.version}: no scene is an official "
                           "nuScenes train or val scene, so no split can be formed")
    if all(role != "test" for _, role in scenes.values()):
        warnings.warn(f"{tables.dataroot / tables.version}: no scene is an official nuScenes "
                      "val scene, so the test split will be empty and the dataset cannot be "
                      "evaluated (it can still train)", stacklevel=3)
    return scenes, skipped


def _scene_count(dataroot: Path, version: str) -> int | None:
    """Scenes with a split, from ``scene.json`` alone (None when it cannot be read: the
    table reader then says why)."""
    try:
        names = read_table(dataroot / version / "scene.json", ["name"], table="scene")["name"]
    except DatasetError:
        return None
    return sum(scene_role(str(name)) is not None for name in names)


def _check_seed(seed: object) -> None:
    """Refuse a division seed that is not a whole number from 0 to 2**32 - 1 before any scene
    is cut (the division draws with it only at the end)."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= 2**32 - 1:
        raise DatasetError(f"the seed of the train/val division must be a whole number from 0 "
                           f"to {2**32 - 1}, got {seed!r}")


def _settings(anchor: str, stride: int, crop_size: int, workers: int,
              thresholds: dict[str, float]) -> SceneSettings:
    if anchor not in ANCHORS:
        raise DatasetError(f"unknown anchor {anchor!r}; expected one of {', '.join(ANCHORS)}")
    for label, value, low in (("stride", stride, 1), ("workers", workers, 1)):
        if int(value) != value or value < low:
            raise DatasetError(f"{label} must be an integer >= {low}, got {value!r}")
    low, high = CROP_SIZE_RANGE
    if int(crop_size) != crop_size or not low <= crop_size <= high:
        raise DatasetError(f"crop size must be an integer from {low} to {high} pixels, got "
                           f"{crop_size!r}")
    return SceneSettings(anchor=anchor, stride=int(stride), crop_size=int(crop_size),
                         history_steps=HISTORY_STEPS, future_steps=FUTURE_STEPS,
                         thresholds=ViewThresholds.from_options(thresholds))


def _source(tables: NuScenesTables) -> dict[str, Any]:
    source: dict[str, Any] = {"format": "nuscenes", "version": tables.version,
                              "tables_sha256": dict(sorted(tables.table_sha256.items()))}
    config = tables.dataroot / tables.version / "synthetic_config.json"
    if config.is_file():
        try:
            source["synthetic_config"] = json.loads(config.read_text("utf-8"))
        except json.JSONDecodeError as exc:
            raise DatasetError(f"{config}: not valid JSON ({exc})") from None
    return source


def initiations(dataroot: Path, version: str) -> dict[str, np.ndarray] | None:
    """instance token -> (n, 2) true (cue, onset) timestamps of its motion initiations, us,
    from a synthetic dataroot's behaviour table; None for any other dataroot (real data has
    no behaviour truth, so no ``initiation`` set)."""
    from benchmark.data.synthetic.extras import read_behaviours

    if not (Path(dataroot) / version / "synthetic_config.json").is_file():
        return None
    out = {}
    for token, row in read_behaviours(Path(dataroot), version).items():
        pairs = row.get("initiations")
        if pairs is None:  # a dataroot of the first generator: one initiation at most
            pairs = [] if row.get("cue_timestamp") is None else [row]
        out[token] = np.array([[p["cue_timestamp"], p["onset_timestamp"]] for p in pairs],
                              dtype=np.int64).reshape(-1, 2)
    return out


def _builder_options(s: SceneSettings, seed: int) -> dict[str, Any]:
    return {
        "name": "nuscenes-appearance",
        "anchor": s.anchor,
        "stride": s.stride,
        "crop_size": s.crop_size,
        "seed": seed,
        "thresholds": asdict(s.thresholds),
        "categories": [PEDESTRIAN_PREFIX + "*"],
        "grid_step_s": GRID_STEP_US / 1e6,
        "train_val": f"{TRAIN_PARTS}:{VAL_PARTS} by instance",
        "pose_backend": None,
    }


def _work_folder(out: Path, key: dict[str, Any]) -> Path:
    """The work folder of this build; emptied when it belongs to another build."""
    return claim_work_folder(out.with_name(f".{out.name}.work"), key, "build-key.json")


def _planned(finished: list[FinishedScene], inputs: Iterator[SceneInput],
             settings: SceneSettings,
             crops: CropFile) -> Iterator[tuple[SceneInput, ScenePlan, int, Path]]:
    """The scenes still to cut, planned in scene order, each with its first crop row (room
    for its rows made in ``crops``) and folder; ``inputs`` yields the scenes without a
    summary, in the same order."""
    first_row = 0
    for scene in finished:
        if (scene.folder / SUMMARY).is_file():
            first_row += scene.summary["crop_rows"]["count"]
            continue
        scene_input = next(inputs)
        planned = plan_scene(scene_input, settings)
        crops.reserve(first_row + planned.crop_rows)
        yield scene_input, planned, first_row, scene.folder
        first_row += planned.crop_rows




def _run_scenes(tables: NuScenesTables, finished: list[FinishedScene], settings: SceneSettings,
                crops: CropFile, executor: Executor, *, progress: bool) -> None:
    """Cut the scenes without a summary, one task each on ``executor``; planning the next
    ones here overlaps the workers' decoding."""
    from tqdm import tqdm

    todo = [f for f in finished if not (f.folder / SUMMARY).is_file()]
    jobs = _planned(finished, scene_inputs(tables, [f.folder.name for f in todo]), settings,
                    crops)
    bar = tqdm(total=len(finished), initial=len(finished) - len(todo), desc="build nuscenes",
               unit="scene", disable=not progress)
    with bar:
        pending: dict[Future, str] = {}  # an error or Ctrl-C here: the executor cancels the rest
        for scene, planned, first_row, folder in jobs:
            # A bounded queue keeps only a few scenes' inputs and plans in memory.
            if len(pending) >= 2 * slots(executor):
                _collect(pending, bar)
            future = executor.submit(cut_scene, scene, planned, settings, crops, first_row,
                                     folder)
            pending[future] = scene.name
            if future.done():  # in this process: an error stops the build at once
                _collect(pending, bar)
        while pending:
            _collect(pending, bar)


def _collect(pending: dict[Future, str], bar) -> None:
    """Wait for one or more of the ``pending`` scenes and take them out of it."""
    finished, _ = wait(pending, return_when=FIRST_COMPLETED)
    for future in finished:
        name = pending.pop(future)
        try:
            future.result()
        except Exception as exc:
            death = worker_death(exc)
            if death is None:
                raise
            raise DatasetError(f"scene {name}: the worker process cutting it died ({death}); "
                               "the scenes finished are kept, so re-run the same command to "
                               "resume") from exc
        bar.update()


def _one_thread() -> None:
    """A worker is one core's worth of work; OpenCV's own threads would oversubscribe."""
    import cv2

    cv2.setNumThreads(1)


def _counts(finished: list[FinishedScene], skipped: list[str]) -> dict[str, int]:
    totals = dict.fromkeys(_SUM_COUNTS, 0)
    unreferenced = 0
    for scene in finished:
        scene_counts = scene.summary["counts"]
        for key in _SUM_COUNTS:
            totals[key] += int(scene_counts[key])
        unreferenced += scene.summary["crop_rows"]["count"] - int(scene_counts["crops"])
    if unreferenced:
        # Only when there are some, so that the manifest (and fingerprint) of a dataset whose
        # every crop row is referenced does not depend on this count.
        totals["crops_unreferenced"] = unreferenced
    return {"scenes": len(finished), "scenes_without_split": len(skipped), **totals}

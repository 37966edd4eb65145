"""``pedbench keypoints``: add pose keypoints to a built dataset without re-decoding images.

The backend runs over ``crops.npy`` (``blazepose``) or the dataroot's true joints (``oracle``)
in chunks of rows, one task per chunk on an executor of :mod:`benchmark.scaleout` (this
process, ``workers`` processes or a Dask cluster, whose workers read ``crops.npy`` from the
dataset's path); this process saves each finished chunk in a work folder beside the dataset
(``.<name>.keypoints.work/``), so an interrupted run resumes where it stopped. The backend's
output does not depend on how the rows are split or on its threads, so neither does the
dataset. When every
row is done, ``keypoints.npy`` and the manifest's ``keypoints`` entry (backend, version,
crops without a person) are put in place atomically, which gives the dataset a new
fingerprint; then the work folder is removed. A dataset folder holding files pedbench did
not write is refused before any work, since the replacement would delete them.
"""

from __future__ import annotations

from concurrent.futures import FIRST_COMPLETED, Future, wait
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from benchmark.data.format import (
    CROPS,
    KEYPOINTS,
    Dataset,
    amend_dataset,
    check_replaceable,
    claim_work_folder,
)
from benchmark.pose import NUM_KEYPOINTS, PoseError, check_backend
from benchmark.scaleout import check_workers, open_executor, slots, worker_count, worker_death

if TYPE_CHECKING:
    from benchmark.data.synthetic.extras import TrueJoints

CHUNK_ROWS = 4096


def add_keypoints(dataset: Dataset, backend: str, *, dataroot: Path | None = None,
                  progress: bool = True, chunk_rows: int = CHUNK_ROWS, workers: int = 1,
                  scheduler: str | None = None) -> Dataset:
    """Fill ``keypoints.npy`` of ``dataset`` with ``backend``; returns the amended dataset.

    Args:
        dataset: a dataset with crops.
        backend: a name of :data:`benchmark.pose.BACKENDS`.
        dataroot: the synthetic dataroot the dataset was built from (``oracle`` only).
        progress: show a progress bar.
        chunk_rows: crop rows per saved chunk (and per task).
        workers: processes that estimate chunks (1: this process does); ignored by
            ``oracle``, which only maps tables.
        scheduler: None, ``"local"`` or a Dask scheduler's address (see
            :func:`benchmark.scaleout.open_executor`); ignored by ``oracle``.
    """
    check_backend(backend)
    check_workers(workers)
    check_replaceable(dataset.path)  # refused before the estimation, not after it
    if not dataset.has_crops:
        raise PoseError(f"dataset {dataset.name!r} has no image crops, so it can have no "
                        "keypoints (ETH/UCY has trajectories only)")
    if backend == "oracle":
        keypoints, version = _oracle(dataset, dataroot)
    else:
        keypoints, version = _estimated(dataset, backend, progress, chunk_rows, workers,
                                        scheduler)
    referenced = np.unique(dataset.table("frames")["crop_index"].to_numpy(np.int64))
    referenced = referenced[referenced >= 0]
    no_person = int((keypoints[referenced, :, 2] == 0).all(axis=1).sum())
    entry = {"backend": backend, "version": version, "crops_without_person": no_person}
    builder = dict(dataset.manifest.get("builder") or {})
    if "pose_backend" in builder:
        builder["pose_backend"] = backend
    return amend_dataset(dataset, {KEYPOINTS: keypoints},
                         {"keypoints": entry, "builder": builder},
                         leftovers=[_work_folder(dataset)])


def _oracle(dataset: Dataset, dataroot: Path | None) -> tuple[NDArray[np.float32], str]:
    from benchmark.data.nuscenes.crops import crop_windows
    from benchmark.data.synthetic.extras import read_joints
    from benchmark.pose.oracle import VERSION, oracle_keypoints

    source = dataset.manifest.get("source") or {}
    if "synthetic_config" not in source:
        raise PoseError(f"dataset {dataset.name!r} was not built from a synthetic dataroot, "
                        "so there are no true joints for the oracle backend; use "
                        "--pose blazepose")
    if dataroot is None:
        raise PoseError(f"the oracle backend needs the synthetic dataroot dataset "
                        f"{dataset.name!r} was built from; pass it with --dataroot")
    joints = read_joints(Path(dataroot), source["version"])
    rows, true = joints_of_crops(dataset.table("frames"), joints)
    boxes = rows[["box_x0", "box_y0", "box_x1", "box_y1"]].to_numpy(np.float64)
    keypoints = oracle_keypoints(rows["crop_index"].to_numpy(np.int64), crop_windows(boxes),
                                 true, len(dataset.crops))
    return keypoints, VERSION


def joints_of_crops(frames: pd.DataFrame, joints: TrueJoints
                    ) -> tuple[pd.DataFrame, NDArray[np.float32]]:
    """The frames rows of the crops that show a rendered pedestrian, one per crop row, and
    their (N, 17, 3) true joints. A crop whose pedestrian the image does not show although
    its annotated box is on screen is left out, so its keypoints stay zero: the box of
    smoothed annotations (``--smoothing``) can lie metres from the body.

    Args:
        frames: the dataset's ``frames`` table (``crop_index``, ``sample_data_token``,
            ``instance_token``, ``box_x0`` .. ``box_y1``).
        joints: the dataroot's true joints.

    Raises:
        PoseError: a pedestrian the joints table never names, so the dataset was built
            from another dataroot.
    """
    rows = frames[frames["crop_index"] >= 0].drop_duplicates("crop_index")
    index = joints.index()
    pairs = zip(rows["sample_data_token"].tolist(), rows["instance_token"].tolist(), strict=True)
    found = np.array([index.get(pair, -1) for pair in pairs], dtype=np.int64)
    drawn = set(joints.instance_tokens.tolist())
    foreign = (found < 0) & ~rows["instance_token"].isin(drawn).to_numpy()
    if foreign.any():
        first = rows.iloc[int(np.argmax(foreign))]
        raise PoseError(
            f"the dataroot's joints table has no row for image {first['sample_data_token']} "
            f"and pedestrian {first['instance_token']}: the dataset was not built from this "
            "dataroot; pass the dataroot it was built from (--dataroot)")
    return rows[found >= 0], joints.joints[found[found >= 0]]


def _estimated(dataset: Dataset, backend: str, progress: bool, chunk_rows: int, workers: int,
               scheduler: str | None) -> tuple[NDArray[np.float32], str]:
    from tqdm import tqdm

    from benchmark.pose.blazepose import BlazePose

    # Made here first: a missing install is one sentence before any work.
    _ESTIMATORS[None] = BlazePose()
    version = _ESTIMATORS[None].version
    crops = dataset.crops
    work = _work_folder(dataset)
    claim_work_folder(work, {"fingerprint": dataset.fingerprint, "backend": backend,
                             "version": version, "chunk_rows": chunk_rows})
    chunks = [(start, min(start + chunk_rows, len(crops)))
              for start in range(0, len(crops), chunk_rows)]
    todo = [chunk for chunk in chunks if not _part(work, chunk[0]).is_file()]
    # A worker process is one core's worth; this process alone may use the backend's default.
    workers = worker_count(workers, len(todo))
    threads = None if scheduler is None and workers == 1 else 1
    path = str((dataset.path / CROPS).absolute())
    bar = tqdm(total=len(chunks), initial=len(chunks) - len(todo), desc=f"keypoints {backend}",
               unit="chunk", disable=not progress)
    interrupted = "waiting for the chunks being estimated; the saved ones are kept for the next run"
    with bar, open_executor(scheduler, workers, interrupted=interrupted) as executor:
        pending: dict[Future, tuple[int, int]] = {}
        for start, stop in todo:
            if len(pending) >= 2 * slots(executor):
                _save_finished(pending, work, bar)
            future = executor.submit(estimate_rows, path, start, stop, threads)
            pending[future] = (start, stop)
            if future.done():
                _save_finished(pending, work, bar)
        while pending:
            _save_finished(pending, work, bar)
    out = np.zeros((len(crops), NUM_KEYPOINTS, 3), dtype=np.float32)
    for start, stop in chunks:
        out[start:stop] = np.load(_part(work, start))
    return out, version


def estimate_rows(crops_path: str, start: int, stop: int, threads: int | None) -> np.ndarray:
    """(stop - start, 17, 3) BlazePose keypoints of rows ``start`` .. ``stop - 1`` of the crops
    file at ``crops_path``, on ``threads`` threads (None: the backend's default); one task,
    the estimator is made once per process."""
    estimator = _ESTIMATORS.get(threads)
    if estimator is None:
        from benchmark.pose.blazepose import BlazePose

        estimator = BlazePose() if threads is None else BlazePose(threads=threads)
        _ESTIMATORS[threads] = estimator
    crops = np.load(crops_path, mmap_mode="r")
    return _checked(estimator.estimate(np.asarray(crops[start:stop])), stop - start)


_ESTIMATORS: dict[int | None, Any] = {}


def _save_finished(pending: dict[Future, tuple[int, int]], work: Path, bar) -> None:
    """Wait for one or more chunks of ``pending``; save each in ``work`` atomically."""
    finished, _ = wait(pending, return_when=FIRST_COMPLETED)
    for future in finished:
        start, stop = pending.pop(future)
        try:
            keypoints = future.result()
        except Exception as exc:
            death = worker_death(exc)
            if death is None:
                raise
            raise PoseError(f"crop rows {start} to {stop - 1}: the worker process estimating "
                            f"them died ({death}); the chunks finished are kept, so re-run "
                            "the same command to resume") from exc
        part = _part(work, start)
        tmp = part.with_name(f".{part.name}.tmp.npy")
        np.save(tmp, keypoints)
        tmp.replace(part)
        bar.update()


def _part(work: Path, start: int) -> Path:
    return work / f"rows-{start:09d}.npy"


def _checked(keypoints: np.ndarray, rows: int) -> np.ndarray:
    if keypoints.shape != (rows, NUM_KEYPOINTS, 3) or not np.isfinite(keypoints).all():
        raise PoseError(f"the pose backend returned {keypoints.shape} keypoints with non-finite "
                        f"values for {rows} crops; expected finite ({rows}, 17, 3)")
    return keypoints


def _work_folder(dataset: Dataset) -> Path:
    return dataset.path.with_name(f".{dataset.path.name}.keypoints.work")

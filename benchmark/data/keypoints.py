"""``pedbench keypoints``: add pose keypoints to a built dataset without re-decoding images.

The backend runs over ``crops.npy`` (``blazepose``) or the dataroot's true joints (``oracle``)
in chunks of rows; each finished chunk is saved in a work folder beside the dataset
(``.<name>.keypoints.work/``), so an interrupted run resumes where it stopped. When every
row is done, ``keypoints.npy`` and the manifest's ``keypoints`` entry (backend, version,
crops without a person) are put in place atomically, which gives the dataset a new
fingerprint; then the work folder is removed.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from benchmark.data.format import KEYPOINTS, Dataset, amend_dataset, claim_work_folder
from benchmark.pose import NUM_KEYPOINTS, PoseError, check_backend

CHUNK_ROWS = 4096


def add_keypoints(dataset: Dataset, backend: str, *, dataroot: Path | None = None,
                  progress: bool = True, chunk_rows: int = CHUNK_ROWS) -> Dataset:
    """Fill ``keypoints.npy`` of ``dataset`` with ``backend``; returns the amended dataset.

    Args:
        dataset: a dataset with crops.
        backend: a name of :data:`benchmark.pose.BACKENDS`.
        dataroot: the synthetic dataroot the dataset was built from (``oracle`` only).
        progress: show a progress bar.
        chunk_rows: crop rows per saved chunk.
    """
    check_backend(backend)
    if not dataset.has_crops:
        raise PoseError(f"dataset {dataset.name!r} has no image crops, so it can have no "
                        "keypoints (ETH/UCY has trajectories only)")
    if backend == "oracle":
        keypoints, version = _oracle(dataset, dataroot)
    else:
        keypoints, version = _estimated(dataset, backend, progress, chunk_rows)
    referenced = np.unique(dataset.table("frames")["crop_index"].to_numpy(np.int64))
    referenced = referenced[referenced >= 0]
    no_person = int((keypoints[referenced, :, 2] == 0).all(axis=1).sum())
    entry = {"backend": backend, "version": version, "crops_without_person": no_person}
    builder = dict(dataset.manifest.get("builder") or {})
    if "pose_backend" in builder:
        builder["pose_backend"] = backend
    amended = amend_dataset(dataset, {KEYPOINTS: keypoints},
                            {"keypoints": entry, "builder": builder})
    shutil.rmtree(_work_folder(dataset), ignore_errors=True)
    return amended


def _oracle(dataset: Dataset, dataroot: Path | None) -> tuple[NDArray[np.float32], str]:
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
    return oracle_keypoints(dataset.table("frames"), len(dataset.crops), joints), VERSION


def _estimated(dataset: Dataset, backend: str, progress: bool,
               chunk_rows: int) -> tuple[NDArray[np.float32], str]:
    from tqdm import tqdm

    from benchmark.pose.blazepose import BlazePose

    estimator = BlazePose()
    crops = dataset.crops
    work = _work_folder(dataset)
    claim_work_folder(work, {"fingerprint": dataset.fingerprint, "backend": backend,
                             "version": estimator.version, "chunk_rows": chunk_rows})
    out = np.zeros((len(crops), NUM_KEYPOINTS, 3), dtype=np.float32)
    starts = range(0, len(crops), chunk_rows)
    for start in tqdm(starts, desc=f"keypoints {backend}", unit="chunk", disable=not progress):
        part = work / f"rows-{start:09d}.npy"
        stop = min(start + chunk_rows, len(crops))
        if part.is_file():
            out[start:stop] = np.load(part)
            continue
        out[start:stop] = _checked(estimator.estimate(np.asarray(crops[start:stop])), stop - start)
        tmp = part.with_name(f".{part.name}.tmp.npy")
        np.save(tmp, out[start:stop])
        tmp.replace(part)
    return out, estimator.version


def _checked(keypoints: np.ndarray, rows: int) -> np.ndarray:
    if keypoints.shape != (rows, NUM_KEYPOINTS, 3) or not np.isfinite(keypoints).all():
        raise PoseError(f"the pose backend returned {keypoints.shape} keypoints with non-finite "
                        f"values for {rows} crops; expected finite ({rows}, 17, 3)")
    return keypoints


def _work_folder(dataset: Dataset) -> Path:
    return dataset.path.with_name(f".{dataset.path.name}.keypoints.work")

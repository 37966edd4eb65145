"""``pedbench export``: one split's inputs, as a plugin's ``History`` holds them, for any
framework (the format is ``docs/forecast-files.md``).

An export is a folder::

    export.json              what it is: format and version, dataset name and fingerprint,
                             split, rate, history and future steps, horizons, inputs, counts,
                             and each file's SHA-256 and size
    index.parquet            one row per instance, in the arrays' row order: ``instance_id``
                             (int64, opaque); train and val also ``pedestrian_id``
    positions.npy            float64 (N, H, 2) history positions, world metres, last row t0
    timestamps.npy           float64 (H,) seconds relative to t0
    future_timestamps.npy    float64 (T,) seconds after t0 a forecast covers
    crop_index.npy           int64 (N, H) row of each history frame in crops.npy (-1: none)
    crops.npy                uint8 (M, S, S, 3) RGB, the distinct crops the split uses
    keypoints.npy            float32 (M, 17, 3) COCO-17 x, y in [0, 1] crop coordinates, score
    views.npy                float64 (M, 3) camera x, y (world m), world bearing (rad)
    future.npy               float64 (N, T, 2) train and val only

Crops, keypoints and views are written only when the dataset has them and ``inputs`` asks;
overlapping windows share crops, so they are stored once and indexed, as
``TrainingSplit.crop_table`` gives them to a plugin. The test split's export holds no
future, no evaluation-set membership (both sets are selected on the future) and no
pedestrian or track id, and its instances are in the order of their opaque ids, which
follows neither the tracks nor the dataset's rows; crops are numbered in order of first use
in that order.

An opaque id (:func:`opaque_ids`) is a bijection of the dataset's instance id keyed by the
dataset's fingerprint: pedbench maps it back exactly, ids of another dataset build do not
match, and anyone holding pedbench and the dataset can compute it too (it hides the order,
not a secret). The folder is written under a temporary name and renamed into place, so a
failed export leaves nothing half-written at ``out``.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import uuid
from collections.abc import Collection
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.lib.format import open_memmap
from tqdm import tqdm

from benchmark import __version__, replacing
from benchmark.data.format import Dataset
from benchmark.errors import PedbenchError
from benchmark.fileio import sha256_file, write_json_atomic
from benchmark.protocol import INPUT_NAMES, NDArrayI64

FORMAT_NAME = "pedbench-export"
FORMAT_VERSION = 1
MANIFEST = "export.json"
INDEX = "index.parquet"
#: The inputs that come from the crop table, in the order they are written.
CROP_INPUTS = ("crops", "keypoints", "views")
#: Crop rows copied per step: a few MB of crops at a time, whatever the dataset's size.
_COPY_ROWS = 2048
_MASK63 = np.uint64((1 << 63) - 1)
#: Rounds of the opaque-id mixer: each xor-shift and each multiplication by an odd constant
#: modulo 2^63 is a bijection of [0, 2^63), so distinct instance ids stay distinct.
_ROUNDS = ((31, 0x3F58476D1CE4E5B9), (27, 0x14D049BB133111EB), (33, 0x5851F42D4C957F2D))


class ExportError(PedbenchError):
    """An export cannot be written: ``--out`` holds something else, or the inputs asked for
    are not in the dataset."""


def opaque_ids(fingerprint: str, instance_ids: NDArrayI64) -> NDArrayI64:
    """(N,) non-negative int64 ids that stand for the dataset's (N,) ``instance_ids`` in
    exports and forecast files: a bijection of [0, 2^63) keyed by the dataset's
    ``fingerprint``, so they are unique, carry no order, differ between dataset builds and
    map back exactly."""
    ids = np.asarray(instance_ids, dtype=np.int64)
    if len(ids) and ids.min() < 0:
        raise ExportError("instance ids must be non-negative to be exported; rebuild the "
                          "dataset")
    digest = hashlib.sha256(f"{FORMAT_NAME}:{fingerprint}".encode()).digest()
    mixed = (ids.astype(np.uint64) ^ np.uint64(int.from_bytes(digest[:8], "big"))) & _MASK63
    with np.errstate(over="ignore"):
        for shift, factor in _ROUNDS:
            mixed ^= mixed >> np.uint64(shift)
            mixed = (mixed * np.uint64(factor)) & _MASK63
    return mixed.astype(np.int64)


def export_split(dataset: Dataset, out: Path, *, split: str = "test",
                 inputs: Collection[str] | None = None, progress: bool = True) -> Path:
    """Write the export of ``split`` (see the module) to ``out`` and return it. ``inputs``:
    which of the History's inputs to write (default: every one the dataset has; positions
    always). ``out`` may be missing, an empty folder or an earlier export, which is
    replaced; anything else is refused before any work."""
    out = Path(out)
    check_out(out)
    wanted = _inputs(dataset, inputs)
    dataset.check_readable(split, wanted)
    rows = dataset.split(split)
    ids = opaque_ids(dataset.fingerprint, rows.instance_ids)
    order = np.argsort(ids, kind="stable")
    tmp = out.with_name(f".{out.name}.export-{uuid.uuid4().hex}")
    tmp.mkdir(parents=True)
    try:
        np.save(tmp / "positions.npy", rows.history[order])
        np.save(tmp / "timestamps.npy", dataset.timestamps)
        np.save(tmp / "future_timestamps.npy", dataset.future_timestamps)
        columns = {"instance_id": ids[order]}
        if split != "test":
            np.save(tmp / "future.npy", rows.future[order])
            columns["pedestrian_id"] = rows.pedestrian_ids[order]
        pq.write_table(pa.table(columns), tmp / INDEX)
        crops = _write_crop_table(dataset, rows.crop_index[order], wanted, tmp, progress) \
            if wanted & set(CROP_INPUTS) else 0
        files = sorted(p.name for p in tmp.iterdir())
        write_json_atomic(tmp / MANIFEST, {
            "format": FORMAT_NAME, "format_version": FORMAT_VERSION,
            "dataset": {"name": dataset.name, "fingerprint": dataset.fingerprint},
            "split": split, "instances": len(ids), "crops": crops,
            "inputs": sorted(wanted), "rate_hz": dataset.rate_hz,
            "history_steps": len(dataset.timestamps),
            "future_steps": len(dataset.future_timestamps),
            "horizons_s": dataset.horizons_s,
            "crop_size": dataset.manifest["crop_size"] if "crops" in wanted else None,
            "keypoints": dataset.manifest["keypoints"] if "keypoints" in wanted else None,
            "files": {name: {"sha256": sha256_file(tmp / name),
                             "bytes": (tmp / name).stat().st_size} for name in files},
            "pedbench_version": __version__,
        })
        replacing.replace_folder(out, tmp, written=_written, what="export folder",
                                 error=ExportError)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def check_out(out: Path) -> None:
    """Refuse an ``out`` that is a file, or a folder that is neither empty nor an earlier
    export (or an export holding files pedbench did not write there)."""
    replacing.recover(out)
    if out.exists() and not out.is_dir():
        raise ExportError(f"--out {out} is a file; name a folder to write the export to")
    if out.is_dir() and any(out.iterdir()):
        written = _written(out)
        if written is None:
            raise ExportError(f"--out {out} is a folder that is neither empty nor a pedbench "
                              "export, so nothing is written there; choose another --out or "
                              "empty it")
        replacing.check_foreign(out, written, "export folder", ExportError)


def _written(folder: Path) -> list[str] | None:
    """The files pedbench wrote in the export ``folder`` (its manifest and the files it
    lists); None when it is no export."""
    try:
        manifest = json.loads((folder / MANIFEST).read_text("utf-8"))
        files = manifest["files"] if manifest.get("format") == FORMAT_NAME else None
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return None
    if not isinstance(files, dict):
        return None
    return [MANIFEST, *(name for name in files if isinstance(name, str))]


def _inputs(dataset: Dataset, inputs: Collection[str] | None) -> frozenset[str]:
    available = dataset.available_inputs()
    if inputs is None:
        return available
    wanted = frozenset(inputs) | {"positions"}
    unknown = sorted(wanted - INPUT_NAMES)
    if unknown:
        raise ExportError(f"--inputs names {', '.join(unknown)}; the inputs are "
                          f"{', '.join(sorted(INPUT_NAMES))}")
    missing = sorted(wanted - available)
    if missing:
        raise ExportError(f"dataset {dataset.name!r} has no {', '.join(missing)}; it has "
                          f"{', '.join(sorted(available))}")
    return wanted


def _write_crop_table(dataset: Dataset, crop_index: NDArrayI64, wanted: frozenset[str],
                      out: Path, progress: bool) -> int:
    """Write crop_index.npy and the crops, keypoints and views the (N, H) ``crop_index``
    (rows of the dataset's crop table) uses, renumbered in order of first use; returns how
    many crop rows were written."""
    flat = crop_index.reshape(-1)
    used = flat >= 0
    distinct, first = np.unique(flat[used], return_index=True)
    by_first_use = np.argsort(first, kind="stable")
    new_row = np.empty(len(distinct), dtype=np.int64)
    new_row[by_first_use] = np.arange(len(distinct))
    renumbered = np.full(flat.shape, -1, dtype=np.int64)
    renumbered[used] = new_row[np.searchsorted(distinct, flat[used])]
    np.save(out / "crop_index.npy", renumbered.reshape(crop_index.shape))
    source_rows = distinct[by_first_use]
    for name in CROP_INPUTS:
        if name not in wanted:
            continue
        source = getattr(dataset, name)
        target = open_memmap(out / f"{name}.npy", mode="w+", dtype=source.dtype,
                             shape=(len(source_rows), *source.shape[1:]))
        for start in tqdm(range(0, len(source_rows), _COPY_ROWS), desc=f"export {name}",
                          unit="chunk", disable=not progress, leave=False):
            chunk = source_rows[start:start + _COPY_ROWS]
            target[start:start + len(chunk)] = source[chunk]
        target.flush()
        del target
    return len(source_rows)

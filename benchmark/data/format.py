"""The on-disk dataset format (DESIGN §5.3): writer, reader and verification.

A dataset is a folder::

    manifest.json                 what it is, how it was built, counts, and per file the
                                  SHA-256 of its bytes and of its content
    tracks.parquet                one row per track (at least ``track_id`` and ``split``)
    frames.parquet                one row per track step (at least ``track_id``)
    crops.npy                     uint8 (M, S, S, 3), read as a memory map (appearance data)
    keypoints.npy                 float32 (M, 17, 3), optional, row-aligned with crops
    views.npy                     float64 (M, 3), optional, row-aligned with crops: camera x,
                                  y (world m) and world bearing (rad) of the crop-centre ray
    splits/<split>/history.npy    float64 (N, H, 2) world metres, last row t0
    splits/<split>/future.npy     float64 (N, T, 2) world metres
    splits/<split>/crop_index.npy int64 (N, H) rows of crops.npy, -1 without crops
    splits/<split>/instance_id.npy int64 (N,) dataset-wide prediction-instance ids
    splits/<split>/track_id.npy   int64 (N,)
    splits/test/motion_changes.npy int64 sorted rows of the test split (DESIGN §2)
    splits/test/<set>.npy         int64 sorted rows of any further evaluation set the
                                  manifest's ``subsets`` declares (e.g. ``initiation``)
    skipped_images.csv            optional: file, reason of each source image the build
                                  skipped (written only when one was)

The manifest lists every file with ``sha256`` and ``bytes`` (the bytes on disk, which loading
and ``pedbench verify`` check) and ``content_sha256`` (what the file holds,
:mod:`benchmark.data.content`).

The **fingerprint** (:func:`fingerprint_of`, DESIGN §5.3) is the SHA-256 of the canonical
JSON of every manifest field that describes the data (all but
:data:`UNFINGERPRINTED_FIELDS`) and the sorted (relative path, content hash) pairs, so the
same data has one fingerprint on any machine, with any supported numpy/pandas/pyarrow, in any
folder. Another format version is refused with one sentence (:func:`old_format_message`).

A dataset's **name** enters checkpoint and record paths, so it is always valid
(:func:`benchmark.paths.check_name`): the name a builder is given, or one derived from the
folder's name (:func:`dataset_name`); a manifest with an invalid name is read under the name
derived from it.

Writing goes to a hidden sibling folder, renamed into place when complete through a
journaled swap (:mod:`benchmark.replacing`), so no failure leaves a half-written dataset and
a folder holding files pedbench did not write is never replaced. Reading checks the
manifest's fields, each file's size on opening and its SHA-256 before its first read, then
each array's dtype and shape against the manifest and its values (finite positions and
views, row indices in range).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import shutil
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from tokenize import TokenError
from typing import Any

import numpy as np
import pandas as pd

from benchmark import locking, paths, replacing
from benchmark.data import verified
from benchmark.data.content import file_hashes
from benchmark.data.sets import EVALUATION_SETS, FULL, MOTION_CHANGES, ordered_sets
from benchmark.data.subsets import motion_changes_set
from benchmark.errors import DatasetError
from benchmark.fileio import sha256_file, write_json_atomic
from benchmark.pose import NUM_KEYPOINTS
from benchmark.protocol import History, NDArrayF64, NDArrayI64

FORMAT_NAME = "pedbench-dataset"
FORMAT_VERSION = 2
#: Manifest fields left out of the fingerprint: the name (a label, often the folder's) and
#: the file table, which enters as (path, content hash) pairs only.
UNFINGERPRINTED_FIELDS = ("name", "files")
MANIFEST = "manifest.json"
CROPS = "crops.npy"
KEYPOINTS = "keypoints.npy"
VIEWS = "views.npy"
SKIPPED_IMAGES = "skipped_images.csv"
SKIPPED_COLUMNS = ("file", "reason")
TABLES = ("tracks", "frames")
SPLITS = ("train", "val", "test")
#: The name of a dataset whose folder name gives no letter or digit to derive one from.
FALLBACK_NAME = "dataset"
_SPLIT_ARRAYS = {
    "history": np.float64,
    "future": np.float64,
    "crop_index": np.int64,
    "instance_id": np.int64,
    "track_id": np.int64,
}
# A fixed-size .npy header lets crops be streamed to disk before their count is known.
_NPY_HEADER_BYTES = 128
_HASHER = ThreadPoolExecutor(max_workers=1, thread_name_prefix="pedbench-hash")
#: What numpy's .npy reader raises on a damaged file (a flipped header byte can give any).
_NPY_ERRORS = (ValueError, OSError, SyntaxError, TokenError, EOFError, TypeError)
_FINITE_CHUNK_ROWS = 1 << 16


def hash_check(path: Path) -> verified.Check:
    """Hash ``path``; the check records the file's identity only if it held still meanwhile."""
    before = os.stat(path)
    digest = sha256_file(path)
    after = os.stat(path)
    checked_ns = time.time_ns() if _identity(before) == _identity(after) else 0
    return verified.Check.of(digest, before, checked_ns)


def hash_file(path: Path) -> tuple[verified.Check, str]:
    """:func:`hash_check` of ``path`` and its content hash (:mod:`benchmark.data.content`),
    from one read where the format allows."""
    before = os.stat(path)
    digest, content = file_hashes(path)
    after = os.stat(path)
    checked_ns = time.time_ns() if _identity(before) == _identity(after) else 0
    return verified.Check.of(digest, before, checked_ns), content


def fingerprint_of(manifest: Mapping[str, Any]) -> str:
    """The dataset fingerprint (see the module docstring): SHA-256 of the canonical JSON of
    the manifest's fields but :data:`UNFINGERPRINTED_FIELDS`, with each file's content hash."""
    described = {k: v for k, v in manifest.items() if k not in UNFINGERPRINTED_FIELDS}
    described["files"] = sorted((rel, entry["content_sha256"])
                                for rel, entry in manifest["files"].items())
    canonical = json.dumps(described, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


def _identity(stat: os.stat_result) -> tuple[int, int, int, int]:
    return stat.st_size, stat.st_mtime_ns, stat.st_ino, stat.st_dev


def check_replaceable(out: Path) -> None:
    """Refuse to write a dataset at ``out`` when something other than a dataset (or an empty
    folder) is there, e.g. ``--out`` pointing at the sources, or a dataset folder that holds
    files pedbench did not write (a replacement would delete them); builders call it first.
    An interrupted replacement of ``out`` is finished first (:mod:`benchmark.replacing`)."""
    out = Path(out)
    replacing.recover(out)
    if out.exists() and not (out / MANIFEST).is_file() and (
        not out.is_dir() or any(out.iterdir())
    ):
        what = "a folder that is not a pedbench dataset" if out.is_dir() else "a file"
        raise DatasetError(f"{out} exists and is {what}; choose another --out or remove it")
    if out.is_dir():
        replacing.check_foreign(out, _written(out), "dataset folder", DatasetError)


def _written(folder: Path) -> list[str] | None:
    """The files pedbench wrote in the dataset folder ``folder``: its manifest and the files
    the manifest lists; None when it has no readable manifest (pedbench wrote nothing)."""
    try:
        files = json.loads((folder / MANIFEST).read_text("utf-8"))["files"]
    except (OSError, ValueError, TypeError, KeyError):
        return None
    return [MANIFEST, *(rel for rel in files if isinstance(rel, str))] \
        if isinstance(files, dict) else None


class _GrowingNpy:
    """A .npy file of rows appended in chunks; the header is fixed up on close."""

    def __init__(self, path: Path, row_shape: tuple[int, ...], dtype: np.dtype) -> None:
        self.path = path
        self.row_shape = tuple(row_shape)
        self.dtype = np.dtype(dtype)
        self.rows = 0
        self.handle = open(path, "wb")
        self.handle.write(self._header())

    def _header(self) -> bytes:
        shape = (self.rows, *self.row_shape)
        text = f"{{'descr': '{self.dtype.str}', 'fortran_order': False, 'shape': {shape}, }}"
        prefix = b"\x93NUMPY\x01\x00"
        body_len = _NPY_HEADER_BYTES - len(prefix) - 2
        body = text.ljust(body_len - 1).encode("latin1") + b"\n"
        if len(body) != body_len:
            raise DatasetError(f"{self.path}: array shape {shape} too large for the header")
        return prefix + body_len.to_bytes(2, "little") + body

    def append(self, rows: np.ndarray) -> int:
        rows = np.ascontiguousarray(rows, dtype=self.dtype)
        if rows.shape[1:] != self.row_shape:
            raise DatasetError(
                f"{self.path.name}: rows of shape {self.row_shape} expected, got {rows.shape[1:]}"
            )
        first = self.rows
        self.handle.write(memoryview(rows).cast("B"))  # no copy of the rows
        self.rows += len(rows)
        return first

    def close(self) -> None:
        if self.handle.closed:
            return
        self.handle.seek(0)
        self.handle.write(self._header())
        self.handle.close()


def dataset_name(out: Path | str, name: str | None = None) -> str:
    """The name of the dataset a builder writes to the folder ``out``: ``name`` when given
    (a DatasetError at once when it cannot be a file name), else the folder's name made
    valid by :func:`benchmark.paths.derive_name` ("my set" -> "my-set")."""
    if name is not None:
        return paths.check_name(name, f"dataset name {name!r}", error=DatasetError)
    return paths.derive_name(Path(out).absolute().name, FALLBACK_NAME)


@dataclass(frozen=True)
class SplitArrays:
    """The per-split instance arrays a builder hands to :class:`DatasetWriter`."""

    history: NDArrayF64  # (N, H, 2)
    future: NDArrayF64  # (N, T, 2)
    crop_index: NDArrayI64  # (N, H), -1 without crops
    instance_id: NDArrayI64  # (N,)
    track_id: NDArrayI64  # (N,)


class DatasetWriter:
    """Writes one dataset folder atomically.

    Usage::

        with DatasetWriter(out, name="synthetic", crop_size=96) as writer:
            first = writer.append_crops(crops)          # streamed, any number of calls
            writer.write_table("tracks", tracks_df)
            writer.write_split("train", SplitArrays(...))
            dataset = writer.finish(source={...}, builder={...}, rate_hz=10.0, ...)

    Leaving the block with an exception removes the partial folder and keeps any existing
    dataset at ``out`` untouched. A builder may call :meth:`seal_crops` once the last crop
    is appended: the (large) crops file is then hashed in the background while it writes the
    tables and splits. ``leftovers``, siblings of ``out`` the builder made (its work folder),
    are removed once the dataset is in place, also when a kill between the renames is
    recovered (:func:`benchmark.replacing.replace_folder`).
    """

    def __init__(
        self,
        out_dir: Path | str,
        *,
        name: str,
        crop_size: int | None = None,
        with_keypoints: bool = False,
        leftovers: Sequence[Path] = (),
    ) -> None:
        self.out_dir = Path(out_dir)
        self.leftovers = tuple(leftovers)
        self.name = paths.check_name(name, f"dataset name {name!r}", error=DatasetError)
        self.crop_size = crop_size
        self.with_keypoints = with_keypoints
        self._check_replaceable()
        self.out_dir.parent.mkdir(parents=True, exist_ok=True)
        self.tmp_dir = self.out_dir.with_name(f".{self.out_dir.name}.partial-{uuid.uuid4().hex}")
        self.tmp_dir.mkdir()
        self._splits: dict[str, SplitArrays] = {}
        self._crops: _GrowingNpy | None = None
        self._keypoints: _GrowingNpy | None = None
        if crop_size is not None:
            self._crops = _GrowingNpy(self.tmp_dir / CROPS, (crop_size, crop_size, 3), np.uint8)
            if with_keypoints:
                self._keypoints = _GrowingNpy(
                    self.tmp_dir / KEYPOINTS, (NUM_KEYPOINTS, 3), np.float32
                )
        self._hashes: dict[str, Future] = {}
        self._checks: dict[str, verified.Check] = {}
        self._finished = False

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self._finished:
            self.abort()

    def abort(self) -> None:
        for stream in (self._crops, self._keypoints):
            if stream is not None:
                stream.handle.close()
        shutil.rmtree(self.tmp_dir, ignore_errors=True)

    @property
    def num_crops(self) -> int:
        return 0 if self._crops is None else self._crops.rows

    def append_crops(self, crops: np.ndarray, keypoints: np.ndarray | None = None) -> int:
        """Append (n, S, S, 3) uint8 crops (and their (n, 17, 3) keypoints); return the row
        index of the first one."""
        if self._crops is None:
            raise DatasetError(f"dataset {self.name!r} was opened without crops (crop_size=None)")
        if (keypoints is None) != (self._keypoints is None):
            raise DatasetError(
                f"dataset {self.name!r}: keypoints must be given with every crop batch "
                "exactly when the writer was opened with_keypoints=True"
            )
        if keypoints is not None:
            if len(keypoints) != len(crops):
                raise DatasetError(f"{len(keypoints)} keypoint rows for {len(crops)} crops")
            self._keypoints.append(keypoints)
        return self._crops.append(crops)

    def adopt_crops(self, path: Path, rows: int) -> None:
        """Take a complete crops file instead of appending: ``path`` (a .npy of uint8
        (rows, S, S, 3) with a 128-byte header, on the output's filesystem) is renamed into the
        dataset and hashed in the background. The header is rewritten to this writer's own,
        so the dataset's bytes do not depend on which of the two ways wrote its crops."""
        path = Path(path)
        if self._crops is None or self._keypoints is not None or self._crops.rows:
            raise DatasetError(f"dataset {self.name!r}: crops can be adopted only by a writer "
                               "opened with crop_size, without keypoints and before any append")
        stream = self._crops
        expected = (rows, *stream.row_shape)
        try:
            with open(path, "rb") as handle:
                np.lib.format.read_magic(handle)
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(handle)
                data_start = handle.tell()
        except (OSError, ValueError) as exc:
            raise DatasetError(f"{path}: not a readable .npy crops file ({exc})") from None
        size = path.stat().st_size
        if (shape, fortran, dtype) != (expected, False, np.dtype(np.uint8)) or \
                data_start != _NPY_HEADER_BYTES or \
                size != _NPY_HEADER_BYTES + int(np.prod(expected)):
            raise DatasetError(
                f"{path}: expected uint8 crops of shape {expected} after a "
                f"{_NPY_HEADER_BYTES}-byte header, found {dtype} {shape} at byte {data_start} "
                f"in {size} bytes; rebuild the crops file")
        stream.handle.close()
        # Renaming over an existing file makes ext4 flush the new one first (auto_da_alloc):
        # a second or more for a large file that is still in the page cache.
        stream.path.unlink()
        os.replace(path, stream.path)
        stream.rows = rows
        with open(stream.path, "r+b") as handle:
            handle.write(stream._header())
        self._hashes[stream.path.name] = _HASHER.submit(hash_file, stream.path)

    def seal_crops(self) -> None:
        """No more crops: close the crop files and start hashing them in the background."""
        for stream in (self._crops, self._keypoints):
            if stream is not None and not stream.handle.closed:
                stream.close()
                self._hashes[stream.path.name] = _HASHER.submit(hash_file, stream.path)

    def write_table(self, name: str, table: pd.DataFrame) -> None:
        """Write ``<name>.parquet`` (``tracks`` and ``frames`` are required)."""
        if "track_id" not in table.columns:
            raise DatasetError(f"table {name!r} needs a 'track_id' column")
        table.to_parquet(self.tmp_dir / f"{name}.parquet", index=False)

    def write_skipped_images(self, rows: Sequence[tuple[str, str]]) -> None:
        """List the source images the build skipped, as (file, reason); nothing is written
        when there are none, so a clean build's manifest does not change."""
        if not rows:
            return
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(SKIPPED_COLUMNS)
        writer.writerows(rows)
        (self.tmp_dir / SKIPPED_IMAGES).write_text(buffer.getvalue(), encoding="utf-8")

    def write_split(self, split: str, arrays: SplitArrays) -> None:
        if split not in SPLITS:
            raise DatasetError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
        n = len(arrays.instance_id)
        for field, dtype in _SPLIT_ARRAYS.items():
            value = np.asarray(getattr(arrays, field))
            if len(value) != n:
                raise DatasetError(f"split {split!r}: {field} has {len(value)} rows, expected {n}")
            if value.dtype != dtype:
                raise DatasetError(f"split {split!r}: {field} must be {np.dtype(dtype)}")
        for field in ("history", "future"):
            value = np.asarray(getattr(arrays, field))
            finite = np.isfinite(value).all(axis=tuple(range(1, value.ndim)))
            if not finite.all():
                row = int(np.flatnonzero(~finite)[0])
                raise DatasetError(
                    f"split {split!r}: {field} of instance {int(arrays.instance_id[row])} "
                    f"(row {row}) is not finite; the source data holds a NaN or infinity there"
                )
        self._splits[split] = arrays

    def finish(
        self,
        *,
        source: Mapping[str, Any],
        builder: Mapping[str, Any],
        rate_hz: float,
        history_steps: int,
        future_steps: int,
        horizons_s: Sequence[float],
        keypoints_backend: str | None = None,
        counts: Mapping[str, Any] | None = None,
        subsets: Mapping[str, tuple[NDArrayI64, Mapping[str, Any]]] | None = None,
        views: NDArrayF64 | None = None,
    ) -> Dataset:
        """Write the split arrays, the motion-changes subset and the manifest; move the folder
        into place; return the opened dataset.

        ``subsets`` adds evaluation sets: name -> (rows of the test split, the definition
        stored in the manifest); ``views`` is the (M, 3) views array, row-aligned with the
        crops."""
        missing = [s for s in SPLITS if s not in self._splits]
        if missing:
            raise DatasetError(f"dataset {self.name!r}: splits not written: {', '.join(missing)}")
        for table in TABLES:
            if not (self.tmp_dir / f"{table}.parquet").exists():
                raise DatasetError(f"dataset {self.name!r}: table {table!r} not written")
        timestamps, future_timestamps = step_times(rate_hz, history_steps, future_steps)
        horizon_steps = horizons_to_steps(horizons_s, rate_hz, future_steps)
        all_counts: dict[str, Any] = {}
        for split, arrays in self._splits.items():
            self._check_split_shapes(split, arrays, history_steps, future_steps)
            folder = self.tmp_dir / "splits" / split
            folder.mkdir(parents=True)
            for field in _SPLIT_ARRAYS:
                np.save(folder / f"{field}.npy", np.ascontiguousarray(getattr(arrays, field)))
            all_counts[split] = int(len(arrays.instance_id))
        test = self._splits["test"]
        subset, definition = motion_changes_set(test.history, test.future, timestamps,
                                                future_timestamps)
        np.save(self.tmp_dir / "splits" / "test" / f"{MOTION_CHANGES}.npy", subset)
        all_counts[MOTION_CHANGES] = int(len(subset))
        declared = {MOTION_CHANGES: {"split": "test", **definition}}
        for set_name, (rows, definition) in sorted((subsets or {}).items()):
            self._write_subset(set_name, rows, len(test.instance_id))
            declared[set_name] = {"split": "test", **dict(definition)}
            all_counts[set_name] = int(len(rows))
        if views is not None:
            self._write_views(views)
        all_counts["crops"] = self.num_crops
        all_counts.update(counts or {})
        self.seal_crops()
        manifest = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "name": self.name,
            "source": dict(source),
            "builder": dict(builder),
            "rate_hz": float(rate_hz),
            "history_steps": int(history_steps),
            "future_steps": int(future_steps),
            "horizons_s": [float(h) for h in horizons_s],
            "horizon_steps": horizon_steps,
            "crop_size": self.crop_size,
            "keypoints": None if self._keypoints is None else {"backend": keypoints_backend},
            "subsets": declared,
            "counts": all_counts,
            "files": self._file_table(),
        }
        write_json_atomic(self.tmp_dir / MANIFEST, manifest)
        self._move_into_place()
        self._finished = True
        verified.remember(self.out_dir, self._checks)  # the renames kept every file's identity
        return open_dataset(self.out_dir)

    def _write_subset(self, name: str, rows: NDArrayI64, n_test: int) -> None:
        if name in EVALUATION_SETS or not name.isidentifier():
            raise DatasetError(f"dataset {self.name!r}: evaluation set name {name!r} is taken "
                               "or not a plain identifier")
        rows = np.asarray(rows, dtype=np.int64)
        if rows.ndim != 1 or (len(rows) and (rows.min() < 0 or rows.max() >= n_test
                                             or (np.diff(rows) <= 0).any())):
            raise DatasetError(f"dataset {self.name!r}: evaluation set {name!r} must be sorted, "
                               f"distinct rows of the {n_test} test instances")
        np.save(self.tmp_dir / "splits" / "test" / f"{name}.npy", rows)

    def _write_views(self, views: NDArrayF64) -> None:
        views = np.ascontiguousarray(views, dtype=np.float64)
        if views.shape != (self.num_crops, 3) or not np.isfinite(views).all():
            raise DatasetError(f"dataset {self.name!r}: views must be finite, of shape "
                               f"({self.num_crops}, 3), got {views.shape}")
        np.save(self.tmp_dir / VIEWS, views)

    def _check_split_shapes(self, split: str, a: SplitArrays, h: int, t: int) -> None:
        n = len(a.instance_id)
        expected = {"history": (n, h, 2), "future": (n, t, 2), "crop_index": (n, h)}
        for field, shape in expected.items():
            if getattr(a, field).shape != shape:
                raise DatasetError(
                    f"split {split!r}: {field} has shape {getattr(a, field).shape}, "
                    f"expected {shape}"
                )
        if self._crops is not None and n and (a.crop_index.min() < 0
                                              or a.crop_index.max() >= self._crops.rows):
            raise DatasetError(f"split {split!r}: crop_index outside 0..{self._crops.rows - 1}")

    def _file_table(self) -> dict[str, dict[str, Any]]:
        table = {}
        for path in sorted(p for p in self.tmp_dir.rglob("*") if p.is_file()):
            rel = path.relative_to(self.tmp_dir).as_posix()
            if rel != MANIFEST:
                pending = self._hashes.get(rel)
                check, content = pending.result() if pending is not None else hash_file(path)
                self._checks[rel] = check
                table[rel] = {"sha256": check.sha256, "content_sha256": content,
                              "bytes": path.stat().st_size}
        return table

    def _check_replaceable(self) -> None:
        """Never replace something that is not a dataset (e.g. --out pointing at sources)."""
        check_replaceable(self.out_dir)

    def _move_into_place(self) -> None:
        self._check_replaceable()
        replacing.replace_folder(self.out_dir, self.tmp_dir, written=_written,
                                 what="dataset folder", error=DatasetError,
                                 leftovers=self.leftovers)


def claim_work_folder(work: Path, key: Mapping[str, Any], key_file: str = "key.json") -> Path:
    """``work``, the resumable work folder of a job identified by ``key`` (JSON-ready): kept
    when it holds the same job's files, emptied when another job's, created when missing."""
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()
    marker = work / key_file
    if work.exists():
        try:
            same = json.loads(marker.read_text("utf-8")).get("digest") == digest
        except (OSError, json.JSONDecodeError, AttributeError):
            same = False
        if not same:
            shutil.rmtree(work)
    if not work.exists():
        work.mkdir(parents=True)
        write_json_atomic(marker, {"digest": digest, "key": dict(key)})
    return work


def amend_dataset(dataset: Dataset, arrays: Mapping[str, np.ndarray],
                  changes: Mapping[str, Any], *, leftovers: Sequence[Path] = ()) -> Dataset:
    """A copy of ``dataset`` with some arrays added or replaced and manifest fields changed,
    put in place of the original atomically (a new fingerprint; nothing is half-written).

    The copy is a sibling folder of hard links to the unchanged files, so no large file is
    copied; a failure before the final rename leaves the original untouched, a kill between
    the renames is finished by the next open (:mod:`benchmark.replacing`), and a dataset
    folder holding files pedbench did not write is refused before anything is written.

    Args:
        dataset: the dataset to amend.
        arrays: file name relative to the dataset (e.g. ``keypoints.npy``) -> array to store.
        changes: top-level manifest fields to set.
        leftovers: siblings of the dataset folder the caller made for the copy (its work
            folder), removed once the copy is in place (:func:`benchmark.replacing
            .replace_folder`).
    """
    source = dataset.path
    check_replaceable(source)
    with build_lock(source, "pedbench process writing"):
        return _amend(source, arrays, changes, leftovers)


def _amend(source: Path, arrays: Mapping[str, np.ndarray], changes: Mapping[str, Any],
           leftovers: Sequence[Path]) -> Dataset:
    tmp = source.with_name(f".{source.name}.partial-{uuid.uuid4().hex}")
    tmp.mkdir()
    checks = {}
    try:
        manifest = json.loads((source / MANIFEST).read_text("utf-8"))
        for rel in manifest["files"]:
            if rel not in arrays:
                (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
                os.link(source / rel, tmp / rel)
        for rel, array in arrays.items():
            np.save(tmp / rel, np.ascontiguousarray(array))
            checks[rel], content = hash_file(tmp / rel)
            manifest["files"][rel] = {"sha256": checks[rel].sha256, "content_sha256": content,
                                      "bytes": (tmp / rel).stat().st_size}
        manifest["files"] = dict(sorted(manifest["files"].items()))
        manifest.update(changes)
        write_json_atomic(tmp / MANIFEST, manifest)
        replacing.replace_folder(source, tmp, written=_written, what="dataset folder",
                                 error=DatasetError, leftovers=leftovers)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    verified.remember(source, checks)
    return open_dataset(source)


def step_times(
    rate_hz: float, history_steps: int, future_steps: int
) -> tuple[NDArrayF64, NDArrayF64]:
    """(H,) history and (T,) future timestamps in seconds relative to t0."""
    dt = 1.0 / rate_hz
    history = np.arange(-(history_steps - 1), 1, dtype=np.float64) * dt
    future = np.arange(1, future_steps + 1, dtype=np.float64) * dt
    return history, future


def horizons_to_steps(horizons_s: Sequence[float], rate_hz: float, future_steps: int) -> list[int]:
    """Future step (1-based) of each horizon; raises unless each falls on a step."""
    steps = []
    for horizon in horizons_s:
        step = round(horizon * rate_hz)
        if abs(step - horizon * rate_hz) > 1e-6 or not 1 <= step <= future_steps:
            raise DatasetError(
                f"horizon {horizon} s is not one of the {future_steps} future steps at {rate_hz} Hz"
            )
        steps.append(int(step))
    return steps


class Split:
    """The instances of one split (or of a subset of it); implements
    :class:`benchmark.protocol.TrainingSplit`."""

    def __init__(self, dataset: Dataset, name: str, rows: NDArrayI64 | None = None) -> None:
        self.dataset = dataset
        self.name = name
        self._rows = rows
        self.timestamps = dataset.timestamps
        self.future_timestamps = dataset.future_timestamps

    def _array(self, field: str) -> np.ndarray:
        values = self.dataset._split_array(self.name, field)
        return values if self._rows is None else values[self._rows]

    @cached_property
    def history(self) -> NDArrayF64:
        return self._array("history")

    @cached_property
    def future(self) -> NDArrayF64:
        return self._array("future")

    @cached_property
    def crop_index(self) -> NDArrayI64:
        return self._array("crop_index")

    @cached_property
    def instance_ids(self) -> NDArrayI64:
        return self._array("instance_id")

    @cached_property
    def track_ids(self) -> NDArrayI64:
        return self._array("track_id")

    @cached_property
    def pedestrian_ids(self) -> NDArrayI64:
        """(N,) the person each instance follows (:meth:`Dataset.pedestrian_of_tracks`)."""
        return self.dataset.pedestrian_of_tracks(self.track_ids)

    def __len__(self) -> int:
        return len(self.instance_ids)

    def crop_table(self) -> tuple[NDArrayI64, np.ndarray]:
        """(N, H) crop rows of the split's history frames and the dataset's crops memory map
        (:class:`benchmark.protocol.TrainingSplit`)."""
        return self.crop_index, self.dataset.crops

    def subset(self, rows: NDArrayI64) -> Split:
        """A view of some rows of this split, in the order given."""
        rows = np.asarray(rows, dtype=np.int64)
        base = rows if self._rows is None else self._rows[rows]
        return Split(self.dataset, self.name, base)

    def history_batch(self, rows: NDArrayI64, inputs: frozenset[str]) -> History:
        """The History of the given rows, with crops/keypoints only when ``inputs`` asks."""
        crops = keypoints = views = None
        if inputs & {"crops", "keypoints", "views"}:
            index = self.crop_index[rows]
            if "crops" in inputs:
                crops = self.dataset.crops_for(index)
            if "keypoints" in inputs:
                keypoints = self.dataset.keypoints_for(index)
            if "views" in inputs:
                views = self.dataset.views_for(index)
        return History(
            positions=self.history[rows],
            timestamps=self.timestamps,
            future_timestamps=self.future_timestamps,
            crops=crops,
            keypoints=keypoints,
            views=views,
            instance_ids=self.instance_ids[rows],
        )

    def batches(
        self,
        batch_size: int,
        *,
        inputs: frozenset[str] = frozenset({"positions"}),
        shuffle: bool = False,
        seed: int = 0,
    ) -> Iterator[tuple[History, NDArrayF64]]:
        order = np.arange(len(self))
        if shuffle:
            order = np.random.default_rng(seed).permutation(len(self))
        for start in range(0, len(order), batch_size):
            rows = order[start : start + batch_size]
            if not shuffle:
                rows = slice(start, start + batch_size)
            yield self.history_batch(rows, inputs), self.future[rows]


class Dataset:
    """An opened dataset folder. Opening checks the manifest (every field's type and range)
    and every file's size. Every file is read only after its SHA-256 has matched the manifest
    (a passed check is remembered, see :mod:`benchmark.data.verified`), and each array is
    checked against the manifest when loaded: dtype and shape, finite positions, crop and
    evaluation-set rows in range. :meth:`verify` checks every hash again."""

    def __init__(self, path: Path) -> None:
        self.path = path
        manifest_path = path / MANIFEST
        if not manifest_path.is_file():
            raise DatasetError(
                f"{path} is not a pedbench dataset: {MANIFEST} is missing "
                "(build one with 'pedbench build' or 'pedbench synth')"
            )
        try:
            self.manifest: dict[str, Any] = json.loads(manifest_path.read_bytes())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise DatasetError(f"{manifest_path}: not valid JSON ({exc}); rebuild it") from None
        self._check_manifest(manifest_path)
        self.fingerprint = fingerprint_of(self.manifest)
        self._check_sizes()
        self._arrays: dict[tuple[str, str], np.ndarray] = {}
        self._hash_checked: set[str] = set()

    def _check_manifest(self, manifest_path: Path) -> None:
        m = self.manifest
        if not isinstance(m, dict) or m.get("format") != FORMAT_NAME:
            raise DatasetError(f"{manifest_path}: not a {FORMAT_NAME} manifest")
        if m.get("format_version") != FORMAT_VERSION:
            raise DatasetError(old_format_message(self.path, m.get("format_version")))
        required = ("name", "rate_hz", "history_steps", "future_steps", "horizons_s", "counts",
                    "files", "crop_size", "keypoints")
        for key in required:
            if key not in m:
                raise DatasetError(f"{manifest_path}: field {key!r} is missing; rebuild it")
        problem = _manifest_problem(m)
        if problem is None:
            try:
                horizons_to_steps(m["horizons_s"], m["rate_hz"], m["future_steps"])
            except DatasetError as exc:
                problem = f"field 'horizons_s': {exc}"
        if problem is None:
            unlisted = [rel for rel in self._expected_arrays if rel not in m["files"]]
            unlisted += [f"{t}.parquet" for t in TABLES if f"{t}.parquet" not in m["files"]]
            if unlisted:
                problem = f"field 'files' lists no {unlisted[0]!r}"
        if problem is not None:
            raise DatasetError(f"{manifest_path}: {problem}; rebuild the dataset")

    def _check_sizes(self) -> None:
        for rel, entry in self.manifest["files"].items():
            path = self.path / rel
            if not path.is_file():
                raise DatasetError(f"{path}: file listed in the manifest is missing")
            size = path.stat().st_size
            if size != entry["bytes"]:
                raise DatasetError(
                    f"{path}: {size} bytes, the manifest says {entry['bytes']} "
                    "(truncated or replaced); rebuild the dataset"
                )

    # --- manifest views -------------------------------------------------------------
    @property
    def name(self) -> str:
        """The name records and checkpoints use: the manifest's, or the valid name derived
        from it when it is not one (see the module docstring)."""
        return paths.derive_name(self.manifest["name"], FALLBACK_NAME)

    @property
    def rate_hz(self) -> float:
        return float(self.manifest["rate_hz"])

    @property
    def horizons_s(self) -> list[float]:
        return [float(h) for h in self.manifest["horizons_s"]]

    @property
    def horizon_steps(self) -> list[int]:
        return horizons_to_steps(self.horizons_s, self.rate_hz, self.manifest["future_steps"])

    @cached_property
    def timestamps(self) -> NDArrayF64:
        return step_times(self.rate_hz, self.manifest["history_steps"],
                          self.manifest["future_steps"])[0]

    @cached_property
    def future_timestamps(self) -> NDArrayF64:
        return step_times(self.rate_hz, self.manifest["history_steps"],
                          self.manifest["future_steps"])[1]

    @property
    def has_crops(self) -> bool:
        return self.manifest["crop_size"] is not None

    @property
    def has_keypoints(self) -> bool:
        return self.manifest["keypoints"] is not None

    @property
    def has_views(self) -> bool:
        return VIEWS in self.manifest["files"]

    def available_inputs(self) -> frozenset[str]:
        inputs = {"positions"}
        if self.has_crops:
            inputs.add("crops")
        if self.has_keypoints:
            inputs.add("keypoints")
        if self.has_views:
            inputs.add("views")
        return frozenset(inputs)

    @property
    def evaluation_sets(self) -> tuple[str, ...]:
        """Every evaluation set of the dataset in table order: ``full``, ``motion_changes``,
        then those the manifest's ``subsets`` adds, by name."""
        return ordered_sets((*EVALUATION_SETS, *(self.manifest.get("subsets") or {})))

    @cached_property
    def _expected_arrays(self) -> dict[str, tuple[tuple[int | None, ...], np.dtype, str]]:
        """File -> (shape, dtype, where the shape comes from) of every array the manifest
        implies; None in a shape: any length."""
        m, counts = self.manifest, self.manifest["counts"]
        h, t = m["history_steps"], m["future_steps"]
        f8, i8 = np.dtype("<f8"), np.dtype("<i8")
        out = {}
        for split in SPLITS:
            n, where = counts.get(split), f"counts[{split!r}]"
            folder = f"splits/{split}"
            out[f"{folder}/history.npy"] = ((n, h, 2), f8, f"({where}, history_steps, 2)")
            out[f"{folder}/future.npy"] = ((n, t, 2), f8, f"({where}, future_steps, 2)")
            out[f"{folder}/crop_index.npy"] = ((n, h), i8, f"({where}, history_steps)")
            for field in ("instance_id", "track_id"):
                out[f"{folder}/{field}.npy"] = ((n,), i8, f"({where},)")
        for name in self.evaluation_sets[1:]:
            out[f"splits/test/{name}.npy"] = ((counts.get(name),), i8, f"(counts[{name!r}],)")
        rows = counts.get("crops")
        if m["crop_size"] is not None:
            s = m["crop_size"]
            out[CROPS] = ((rows, s, s, 3), np.dtype("|u1"), "(counts['crops'], crop_size, "
                                                             "crop_size, 3)")
            if m["keypoints"] is not None:
                out[KEYPOINTS] = ((rows, NUM_KEYPOINTS, 3), np.dtype("<f4"),
                                  "(counts['crops'], 17, 3)")
        if VIEWS in m["files"]:
            out[VIEWS] = ((rows, 3), f8, "(counts['crops'], 3)")
        return out

    # --- arrays -----------------------------------------------------------------------
    def _check_hash(self, rel: str) -> Path:
        """The path of ``rel`` once its bytes have matched the manifest's SHA-256."""
        path = self.path / rel
        if rel in self._hash_checked:
            return path
        entry = self.manifest["files"].get(rel)
        if entry is None:
            raise DatasetError(f"{path}: not listed in the dataset's manifest")
        if not verified.passed(self.path, rel, entry["sha256"]):
            try:
                check = hash_check(path)
            except OSError as exc:
                raise DatasetError(f"{path}: unreadable ({exc}); rebuild the dataset") from None
            if check.sha256 != entry["sha256"]:
                raise DatasetError(
                    f"{path}: contents differ from the SHA-256 in the manifest (corrupt or "
                    f"edited), so nothing is scored from it; 'pedbench verify {self.path}' "
                    "lists every such file; rebuild the dataset"
                )
            verified.remember(self.path, {rel: check})
        self._hash_checked.add(rel)
        return path

    def _load(self, rel: str, mmap: bool = False) -> np.ndarray:
        path = self._check_hash(rel)
        try:
            array = np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
        except _NPY_ERRORS as exc:
            raise DatasetError(f"{path}: unreadable array ({exc}); rebuild the dataset") from None
        problem = self._array_problem(rel, array.shape, array.dtype)
        if problem:
            raise DatasetError(f"{path}: {problem}; rebuild the dataset")
        return array

    def _array_problem(self, rel: str, shape: tuple[int, ...], dtype: np.dtype) -> str | None:
        if rel not in self._expected_arrays:
            return None
        expected, expected_dtype, where = self._expected_arrays[rel]
        same = len(shape) == len(expected) and all(
            e is None or e == a for e, a in zip(expected, shape, strict=True))
        if same and dtype == expected_dtype:
            return None
        shown = tuple("?" if e is None else e for e in expected)
        return (f"{dtype} array of shape {shape}, but the manifest implies {expected_dtype} "
                f"{shown} = {where}")

    def _split_array(self, split: str, field: str) -> np.ndarray:
        key = (split, field)
        if key not in self._arrays:
            rel = f"splits/{split}/{field}.npy"
            values = self._load(rel)
            if field in ("history", "future"):
                self._check_positions(split, rel, values)
            elif field == "crop_index" and self.has_crops:
                crops = self.manifest["counts"].get("crops")
                self._check_rows(rel, values, len(self.crops) if crops is None else crops,
                                 "crops.npy")
            self._arrays[key] = values
        return self._arrays[key]

    def _check_positions(self, split: str, rel: str, positions: np.ndarray) -> None:
        finite = np.isfinite(positions)
        if finite.all():
            return
        row, step, axis = (int(i) for i in np.argwhere(~finite)[0])
        instance = int(self._split_array(split, "instance_id")[row])
        raise DatasetError(
            f"{self.path / rel}: instance {instance} (row {row}) has a non-finite position "
            f"({positions[row, step, axis]} at step {step}); the dataset is damaged, rebuild it"
        )

    def _check_rows(self, rel: str, rows: np.ndarray, n: int, of: str,
                    *, increasing: bool = False) -> None:
        """Refuse row indices outside 0 .. n - 1 (and, if asked, not strictly increasing)."""
        flat = rows.reshape(-1)
        bad = np.flatnonzero((flat < 0) | (flat >= n))
        if len(bad):
            raise DatasetError(
                f"{self.path / rel}: row index {int(flat[bad[0]])} at position {int(bad[0])} "
                f"is outside 0..{n - 1}, the rows of {of}; rebuild the dataset"
            )
        if increasing and len(flat) > 1 and (np.diff(flat) <= 0).any():
            at = int(np.flatnonzero(np.diff(flat) <= 0)[0]) + 1
            raise DatasetError(f"{self.path / rel}: rows must be sorted and distinct, but row "
                               f"{int(flat[at])} follows {int(flat[at - 1])}; rebuild the dataset")

    def split(self, name: str) -> Split:
        if name not in SPLITS:
            raise DatasetError(f"unknown split {name!r}; expected one of {', '.join(SPLITS)}")
        return Split(self, name)

    def evaluation_rows(self, name: str) -> NDArrayI64 | None:
        """Rows of the test split in evaluation set ``name`` (None: all of them)."""
        if name == FULL:
            return None
        if name not in self.evaluation_sets:
            raise DatasetError(
                f"dataset {self.name!r} has no evaluation set {name!r}; it has "
                f"{', '.join(self.evaluation_sets)}"
            )
        key = ("evaluation", name)
        if key not in self._arrays:
            rel = f"splits/test/{name}.npy"
            rows = self._load(rel)
            self._check_rows(rel, rows, self.manifest["counts"]["test"], "the test split",
                             increasing=True)
            self._arrays[key] = rows
        return self._arrays[key]

    def evaluation_set(self, name: str) -> Split:
        """``full`` (the test split) or one of its subsets."""
        rows = self.evaluation_rows(name)
        test = self.split("test")
        return test if rows is None else test.subset(rows)

    def check_readable(self, split: str, inputs: frozenset[str] = frozenset()) -> None:
        """Read, and so check, every file a run on ``split`` reads: its arrays, every
        evaluation set for the test split, and the crops, keypoints and views ``inputs``
        asks for; a run calls this before any work."""
        for field in _SPLIT_ARRAYS:
            self._split_array(split, field)
        if split == "test":
            for name in self.evaluation_sets:
                self.evaluation_rows(name)
        for wanted, attribute in (("crops", "crops"), ("keypoints", "keypoints"),
                                  ("views", "views")):
            if wanted in inputs:
                getattr(self, attribute)

    @cached_property
    def crops(self) -> np.ndarray:
        """(M, S, S, 3) uint8 memory map."""
        if not self.has_crops:
            raise DatasetError(f"dataset {self.name!r} has no image crops")
        return self._load(CROPS, mmap=True)

    @cached_property
    def keypoints(self) -> np.ndarray:
        """(M, 17, 3) float32 memory map."""
        if not self.has_keypoints:
            raise DatasetError(
                f"dataset {self.name!r} has no keypoints; rebuild it with a pose backend"
            )
        keypoints = self._load(KEYPOINTS, mmap=True)
        for start in range(0, len(keypoints), _FINITE_CHUNK_ROWS):
            chunk = keypoints[start : start + _FINITE_CHUNK_ROWS]
            if not np.isfinite(chunk).all():
                row = start + int(np.flatnonzero(~np.isfinite(chunk).all(axis=(1, 2)))[0])
                raise DatasetError(f"{self.path / KEYPOINTS}: crop row {row} has non-finite "
                                   "keypoints; recompute them with 'pedbench keypoints'")
        return keypoints

    def crops_for(self, index: NDArrayI64) -> np.ndarray:
        """Crops of an (B, H) index array, as a (B, H, S, S, 3) array."""
        flat = np.take(self.crops, index.reshape(-1), axis=0)
        return flat.reshape(*index.shape, *flat.shape[1:])

    def keypoints_for(self, index: NDArrayI64) -> np.ndarray:
        flat = np.take(self.keypoints, index.reshape(-1), axis=0)
        return flat.reshape(*index.shape, *flat.shape[1:])

    @cached_property
    def views(self) -> np.ndarray:
        """(M, 3) float64: camera x, y (world m) and world bearing (rad) of each crop."""
        if not self.has_views:
            raise DatasetError(f"dataset {self.name!r} has no views.npy; rebuild it with this "
                               "pedbench (pedbench build nuscenes ...)")
        views = self._load(VIEWS)
        if not np.isfinite(views).all():
            row = int(np.flatnonzero(~np.isfinite(views).all(axis=1))[0])
            raise DatasetError(f"{self.path / VIEWS}: crop row {row} has a non-finite view; "
                               "rebuild the dataset")
        return views

    def views_for(self, index: NDArrayI64) -> np.ndarray:
        """Views of an (B, H) index array, as a (B, H, 3) array."""
        return self.views[index]

    def table(self, name: str) -> pd.DataFrame:
        path = self._check_hash(f"{name}.parquet")
        try:
            table = pd.read_parquet(path)
        except Exception as exc:  # pyarrow raises several types for corrupt files
            raise DatasetError(f"{path}: unreadable table ({exc})") from None
        if "track_id" not in table.columns:
            raise DatasetError(f"{path}: the table has no 'track_id' column; rebuild the dataset")
        return table

    def pedestrian_of_tracks(self, track_ids: NDArrayI64) -> NDArrayI64:
        """The pedestrian of each track: one id per annotated person, shared by all of that
        person's tracks (one per camera run). A person is the tracks table's
        ``instance_token`` (nuScenes and the synthetic world) or its ``file`` and ``ped_id``
        (ETH/UCY); a dataset whose tracks name no person counts each track as one. Ids
        number the persons in sorted order, so one dataset always gives the same ids."""
        codes = self._pedestrian_codes
        rows = np.searchsorted(codes[0], track_ids)
        if len(track_ids) and (rows.max() >= len(codes[0])
                               or not np.array_equal(codes[0][rows], track_ids)):
            raise DatasetError(f"{self.path}: an instance names a track that tracks.parquet "
                               "does not hold; rebuild the dataset")
        return codes[1][rows]

    @cached_property
    def _pedestrian_codes(self) -> tuple[NDArrayI64, NDArrayI64]:
        """(sorted track ids, the pedestrian id of each)."""
        tracks = self.table("tracks")
        if "instance_token" in tracks.columns:
            keys = tracks["instance_token"].astype(str)
        elif {"file", "ped_id"} <= set(tracks.columns):
            keys = tracks["file"].astype(str) + "\0" + tracks["ped_id"].astype(str)
        else:
            keys = tracks["track_id"].astype(str)
        _, person = np.unique(keys.to_numpy(dtype=str), return_inverse=True)
        track = tracks["track_id"].to_numpy(np.int64)
        order = np.argsort(track, kind="stable")
        return track[order], person.astype(np.int64)[order]

    def skipped_images(self) -> list[tuple[str, str]]:
        """(file, reason) of every source image the build skipped (empty when none was)."""
        if SKIPPED_IMAGES not in self.manifest["files"]:
            return []
        path = self._check_hash(SKIPPED_IMAGES)
        try:
            rows = list(csv.reader(io.StringIO(path.read_text("utf-8"))))
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            raise DatasetError(f"{path}: unreadable ({exc}); rebuild the dataset") from None
        if not rows or rows[0] != list(SKIPPED_COLUMNS) or any(len(r) != 2 for r in rows[1:]):
            raise DatasetError(f"{path}: expected a CSV of {', '.join(SKIPPED_COLUMNS)}; "
                               "rebuild the dataset")
        return [(file, reason) for file, reason in rows[1:]]

    def verify(self, progress: bool = False) -> list[str]:
        """Every problem found, one line each (empty when the dataset is intact)."""
        problems = []
        entries = sorted(self.manifest["files"].items())
        if progress:
            from tqdm import tqdm

            entries = tqdm(entries, desc="verify", unit="file")
        passed = {}
        for rel, entry in entries:
            path = self.path / rel
            if not path.is_file():
                problems.append(f"{path}: missing")
            elif path.stat().st_size != entry["bytes"]:
                problems.append(f"{path}: {path.stat().st_size} bytes, expected {entry['bytes']}")
            elif (hashed := self._hashes_for_verify(path))[0].sha256 != entry["sha256"]:
                problems.append(f"{path}: SHA-256 differs from the manifest (corrupt or edited)")
            elif isinstance(hashed[1], DatasetError):
                problems.append(str(hashed[1]))
            elif hashed[1] != entry["content_sha256"]:
                problems.append(f"{path}: content hash differs from the manifest (edited "
                                "manifest), so the fingerprint does not describe this file")
            elif (problem := self._header_problem(rel)) is not None:
                problems.append(f"{path}: {problem}")
            else:
                passed[rel] = hashed[0]
        verified.remember(self.path, passed)
        listed = set(self.manifest["files"]) | {MANIFEST}
        for path in sorted(p for p in self.path.rglob("*") if p.is_file()):
            if path.relative_to(self.path).as_posix() not in listed:
                problems.append(f"{path}: not listed in the manifest (foreign file)")
        return problems

    @staticmethod
    def _hashes_for_verify(path: Path) -> tuple[verified.Check, str | DatasetError]:
        """(byte check, content hash) of ``path``; where its content cannot be read (a
        damaged header), the byte check alone and the error in place of the content hash."""
        try:
            return hash_file(path)
        except DatasetError as exc:
            return hash_check(path), exc

    def _header_problem(self, rel: str) -> str | None:
        """What is wrong with the .npy header of ``rel`` against the manifest, if anything."""
        if rel not in self._expected_arrays:
            return None
        try:
            with open(self.path / rel, "rb") as handle:
                version = np.lib.format.read_magic(handle)
                read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                        else np.lib.format.read_array_header_2_0)
                shape, _, dtype = read(handle)
        except _NPY_ERRORS as exc:
            return f"unreadable .npy header ({exc})"
        return self._array_problem(rel, shape, dtype)


def _manifest_problem(m: Mapping[str, Any]) -> str | None:
    """The first manifest field of the wrong type or out of range, as a phrase."""
    def whole(low: int) -> Callable[[Any], bool]:
        return lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= low

    def number(v: Any) -> bool:
        return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)

    rules: list[tuple[str, Callable[[Any], bool], str]] = [
        ("name", lambda v: isinstance(v, str) and bool(v), "a non-empty string"),
        ("rate_hz", lambda v: number(v) and v > 0, "a positive number of samples per second"),
        ("history_steps", whole(1), "a whole number >= 1"),
        ("future_steps", whole(1), "a whole number >= 1"),
        ("horizons_s", lambda v: isinstance(v, list) and bool(v) and all(
            number(h) and h > 0 for h in v), "a non-empty list of positive seconds"),
        ("crop_size", lambda v: v is None or whole(1)(v), "null or a whole number of pixels"),
        ("keypoints", lambda v: v is None or isinstance(v, dict), "null or an object"),
        ("counts", lambda v: isinstance(v, dict) and all(s in v for s in SPLITS) and all(
            whole(0)(v[k]) for k in (*SPLITS, MOTION_CHANGES, "crops", *(m.get("subsets") or
                                                                           ())) if k in v),
         "an object with whole numbers >= 0 for " + ", ".join(SPLITS)
         + " and each evaluation set"),
        ("files", lambda v: isinstance(v, dict) and all(
            _is_file_entry(rel, e) for rel, e in v.items()),
         "an object of relative path -> {sha256, content_sha256: 64 hex digits each, "
         "bytes: a whole number}"),
        ("subsets", lambda v: isinstance(v, dict) and all(
            isinstance(k, str) and k.isidentifier() and isinstance(d, dict)
            for k, d in v.items()), "an object of evaluation-set name -> definition"),
        ("source", lambda v: isinstance(v, dict), "an object"),
        ("builder", lambda v: isinstance(v, dict), "an object"),
    ]
    for field, valid, what in rules:
        if field in m and not valid(m[field]):
            shown = repr(m[field])
            shown = shown if len(shown) <= 60 else shown[:57] + "..."
            return f"field {field!r} must be {what}, got {shown}"
    return None


def _is_file_entry(rel: Any, entry: Any) -> bool:
    if not isinstance(rel, str) or not isinstance(entry, dict):
        return False
    parts = rel.split("/")
    size = entry.get("bytes")
    return (rel != MANIFEST and "" not in parts and ".." not in parts and "." not in parts
            and "\\" not in rel and _is_digest(entry.get("sha256"))
            and _is_digest(entry.get("content_sha256"))
            and isinstance(size, int) and not isinstance(size, bool) and size >= 0)


def _is_digest(value: Any) -> bool:
    return (isinstance(value, str) and len(value) == 64
            and all(c in "0123456789abcdef" for c in value))


def old_format_message(path: Path, version: Any) -> str:
    """The one sentence that refuses a dataset of another format version."""
    return (f"{path} holds a dataset of format version {version!r} and this pedbench reads "
            f"version {FORMAT_VERSION}; rebuild it with the 'pedbench build' command that made "
            "it (the default dataset rebuilds itself when next used)")


def open_dataset(path: Path | str) -> Dataset:
    """The dataset at ``path``, once an interrupted replacement of it is finished or rolled
    back and old copies left by one are removed (:func:`benchmark.replacing.recover`)."""
    path = Path(path)
    replacing.recover(path)
    if not path.is_dir():
        raise DatasetError(f"{path}: no such dataset folder")
    return Dataset(path)


@contextmanager
def build_lock(out: Path, what: str = "'pedbench build' into") -> Iterator[None]:
    """Hold ``<out parent>/.<out name>.lock`` while ``out`` is written (a build by any
    builder, or an amendment such as ``pedbench keypoints``); a second writer of the same
    ``out`` is refused at once, naming the process that holds it. Holding the lock, no
    other process can be writing a staging folder of ``out``, so those a killed writer left
    (``.<out name>.partial-*``) are removed."""

    def refuse(holder: str) -> None:
        raise DatasetError(f"another {what} {out} is running (process {holder}); wait for "
                           "it to end, or choose another --out")

    with locking.hold(out.with_name(f".{out.name}.lock"), busy=refuse):
        for stale in out.parent.glob(f".{out.name}.partial-*"):
            shutil.rmtree(stale, ignore_errors=True)
        yield

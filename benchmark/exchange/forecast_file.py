"""The forecast file: a framework's forecasts for every instance of an export, in one
``.npz`` (a zip of ``.npy`` arrays, as ``numpy.savez`` writes it; ``docs/forecast-files.md``).

Fields, N instances, K modes, T future steps:

    instance_id   int (N,)             the export's opaque ids, each once, in any order
    means         float (N, K, T, 2)   world metres
    covariances   float (N, K, T, 2, 2) m², symmetric positive definite; optional
    weights       float (N, K)         non-negative, each row summing to 1

Reading checks only that the file is such a zip of these fields; what they hold is checked
by :mod:`benchmark.exchange.scoring` with the plugins' validator. Members stored
uncompressed (``numpy.savez``) are read in place from a memory map of the file, so the
file's bytes are read once, by the SHA-256 that the record names; compressed members
(``numpy.savez_compressed``) are decompressed.
"""

from __future__ import annotations

import hashlib
import io
import mmap
import os
import struct
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmark.errors import PedbenchError, StorageError
from benchmark.fileio import os_error_sentence
from benchmark.protocol import Forecast, NDArrayI64

#: Every field of a forecast file; covariances may be left out.
FIELDS = ("instance_id", "means", "covariances", "weights")
REQUIRED = ("instance_id", "means", "weights")
_LOCAL_HEADER = b"PK\x03\x04"
#: Offsets in a zip member's local header of its name's and extra field's lengths.
_NAME_LENGTH, _EXTRA_LENGTH = 10, 11


class ForecastFileError(PedbenchError, ValueError):
    """A forecast file cannot be read or does not match the export it answers; the message
    names the file, the field and, where one is to blame, the instance id."""


@dataclass(frozen=True)
class ForecastFile:
    """A forecast file as read: its path, the SHA-256 of its bytes, the (N,) opaque
    instance ids and the forecast row for row (not yet validated; arrays may be read-only,
    unaligned views of the file)."""

    path: Path
    sha256: str
    instance_ids: NDArrayI64
    forecast: Forecast


def read_forecast_file(path: Path) -> ForecastFile:
    """Read ``path`` (see the module); ForecastFileError names the file and field when it is
    no zip of .npy arrays, lacks a required field, holds another one, or its ids are not
    (N,) integers."""
    path = Path(path)
    if not path.is_file():
        what = "is a folder" if path.is_dir() else "does not exist"
        raise ForecastFileError(f"forecast file {path} {what}; name the .npz file to score")
    with open(path, "rb") as handle:
        if os.fstat(handle.fileno()).st_size == 0:
            raise ForecastFileError(f"forecast file {path} is empty; write it with "
                                    "numpy.savez")
        mapped = mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ)
    digest = hashlib.sha256(mapped).hexdigest()
    try:
        with zipfile.ZipFile(path) as archive:
            arrays = _members(path, archive, mapped)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError) as exc:
        raise ForecastFileError(f"forecast file {path} is not an .npz file ({exc}); write "
                                "it with numpy.savez") from None
    for field in REQUIRED:
        if field not in arrays:
            raise ForecastFileError(f"forecast file {path} has no field {field!r}; it needs "
                                    f"{', '.join(REQUIRED)} and may hold covariances")
    ids = arrays["instance_id"]
    if ids.ndim != 1 or not np.issubdtype(ids.dtype, np.integer):
        raise ForecastFileError(f"forecast file {path}: field 'instance_id' must hold (N,) "
                                f"integers, the export's ids; it holds {ids.dtype} of shape "
                                f"{ids.shape}")
    forecast = Forecast(arrays["means"], arrays.get("covariances"), arrays["weights"])
    return ForecastFile(path, digest, ids.astype(np.int64, copy=False), forecast)


def write_forecast_file(path: Path, instance_ids: NDArrayI64, forecast: Forecast) -> None:
    """Write ``forecast`` for the opaque ``instance_ids`` (N,) as a forecast file at
    ``path``, uncompressed, through a temporary file and a rename."""
    path = Path(path)
    arrays = {"instance_id": np.asarray(instance_ids, dtype=np.int64),
              "means": forecast.means, "weights": forecast.weights}
    if forecast.covariances is not None:
        arrays["covariances"] = forecast.covariances
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        with open(tmp, "wb") as handle:
            np.savez(handle, **arrays)
        os.replace(tmp, path)
    except OSError as exc:
        raise StorageError(os_error_sentence(exc, path)) from exc
    finally:
        tmp.unlink(missing_ok=True)


def _members(path: Path, archive: zipfile.ZipFile, mapped: mmap.mmap) -> dict[str, np.ndarray]:
    arrays: dict[str, np.ndarray] = {}
    for info in archive.infolist():
        field = info.filename.removesuffix(".npy")
        if field not in FIELDS or field in arrays:
            problem = "twice" if field in arrays else \
                f"but it is none of {', '.join(FIELDS)}"
            raise ForecastFileError(f"forecast file {path} holds {info.filename!r} {problem}; "
                                    "remove it and write the file again")
        try:
            if info.compress_type == zipfile.ZIP_STORED and not info.flag_bits & 0x1:
                arrays[field] = _in_place(mapped, info)
            else:
                with archive.open(info) as member:
                    arrays[field] = np.lib.format.read_array(member, allow_pickle=False)
        except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
            raise ForecastFileError(f"forecast file {path}: field {field!r} is not a "
                                    f"readable .npy array ({exc}); write it with "
                                    "numpy.savez") from None
    return arrays


def _in_place(mapped: mmap.mmap, info: zipfile.ZipInfo) -> np.ndarray:
    """The .npy array of an uncompressed member: a read-only view of ``mapped``, which may
    be unaligned for its dtype (a zip member starts anywhere); scoring gathers each batch
    into an aligned copy, so no whole-file copy is made."""
    start = info.header_offset
    header = struct.unpack(zipfile.structFileHeader, mapped[start:start + zipfile.sizeFileHeader])
    if header[0] != _LOCAL_HEADER:
        raise ValueError("its zip entry is damaged")
    data = start + zipfile.sizeFileHeader + header[_NAME_LENGTH] + header[_EXTRA_LENGTH]
    head = io.BytesIO(mapped[data:data + min(info.file_size, 1 << 16)])
    version = np.lib.format.read_magic(head)
    read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else \
        np.lib.format.read_array_header_2_0
    shape, fortran, dtype = read_header(head)
    if dtype.hasobject:
        raise ValueError("it holds Python objects, not numbers")
    count = int(np.prod(shape, dtype=np.int64))
    if head.tell() + count * dtype.itemsize != info.file_size:
        raise ValueError("its size does not match its header")
    array = np.frombuffer(mapped, dtype=dtype, count=count, offset=data + head.tell())
    return array.reshape(shape, order="F" if fortran else "C")

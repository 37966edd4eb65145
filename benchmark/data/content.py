"""Content hashes of dataset files: what a file holds, whatever wrote it (DESIGN §5.3).

A file's *byte* hash (SHA-256 of its bytes) changes with anything its writer adds: a .npy
header's padding, a Parquet file's compression, row groups, ``created_by`` string and the
pandas metadata that names the pandas version. Its *content* hash does not:

- ``.npy``: the array in canonical form: its dtype as a little-endian ``numpy`` dtype string
  (``<f8``, ``|u1``), its shape, and its values as C-order little-endian bytes;
- ``.parquet``: the table's values: each column's name, its Arrow type (with ``string`` and
  ``large_string``, ``binary`` and ``large_binary``, ``list`` and ``large_list`` taken as one,
  and dictionary columns decoded), its validity and its values, never the file's metadata;
- anything else (JSON, CSV): its bytes.

Every field is fed to the hash with its length in front, so no two contents give one stream.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from tokenize import TokenError
from typing import Any

import numpy as np

from benchmark.errors import DatasetError
from benchmark.fileio import sha256_file

_CHUNK = 1 << 22
_NPY_TAG = b"pedbench-npy-v1"
_TABLE_TAG = b"pedbench-table-v1"


def _feed(digest: Any, *parts: bytes) -> None:
    for part in parts:
        digest.update(len(part).to_bytes(8, "little"))
        digest.update(part)


def _npy_prefix(dtype: np.dtype, shape: tuple[int, ...]) -> Any:
    digest = hashlib.sha256()
    _feed(digest, _NPY_TAG, dtype.str.encode(), json.dumps(list(shape)).encode())
    return digest


def _canonical_dtype(dtype: np.dtype) -> np.dtype:
    return dtype.newbyteorder("<") if dtype.byteorder == ">" else dtype


def array_content_sha256(array: np.ndarray) -> str:
    """Content hash of an array: canonical dtype string, shape, C-order little-endian bytes."""
    array = np.asarray(array)
    dtype = _canonical_dtype(array.dtype)
    if dtype.hasobject:
        raise DatasetError("arrays of Python objects have no canonical content hash")
    digest = _npy_prefix(dtype, array.shape)
    data = np.ascontiguousarray(array, dtype=dtype)
    digest.update(len(data.data.cast("B")).to_bytes(8, "little"))
    digest.update(data.data.cast("B"))
    return digest.hexdigest()


def file_hashes(path: Path) -> tuple[str, str]:
    """(SHA-256 of the file's bytes, its content hash) in one read of a .npy file (the
    content hash of a C-order little-endian array is that of the bytes after its header);
    a Parquet file is read twice, anything else once."""
    path = Path(path)
    if path.suffix == ".npy":
        return _npy_hashes(path)
    if path.suffix == ".parquet":
        raw = sha256_file(path)
        return raw, table_content_sha256(path)
    raw = sha256_file(path)
    return raw, raw


def _npy_hashes(path: Path) -> tuple[str, str]:
    raw = hashlib.sha256()
    with open(path, "rb") as handle:
        try:
            version = np.lib.format.read_magic(handle)
            read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                    else np.lib.format.read_array_header_2_0)
            shape, fortran, dtype = read(handle)
        except (ValueError, OSError, SyntaxError, TokenError, EOFError, TypeError) as exc:
            raise DatasetError(f"{path}: unreadable .npy header ({exc})") from None
        if dtype.hasobject:
            raise DatasetError(f"{path}: an array of Python objects, which pedbench never "
                               "writes")
        if fortran or dtype.byteorder == ">":
            array = np.load(path, mmap_mode="r", allow_pickle=False)
            return sha256_file(path), array_content_sha256(array)
        header = handle.tell()
        handle.seek(0)
        raw.update(handle.read(header))
        content = _npy_prefix(dtype, shape)
        content.update((int(np.prod(shape)) * dtype.itemsize).to_bytes(8, "little"))
        while chunk := handle.read(_CHUNK):
            raw.update(chunk)
            content.update(chunk)
    return raw.hexdigest(), content.hexdigest()


def table_content_sha256(path: Path) -> str:
    """Content hash of a Parquet table: column names, normalised Arrow types and values."""
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow raises several types for corrupt files
        raise DatasetError(f"{path}: unreadable table ({exc})") from None
    digest = hashlib.sha256()
    _feed(digest, _TABLE_TAG, str(table.num_rows).encode())
    for name, column in zip(table.column_names, table.columns, strict=True):
        array = _plain(column.combine_chunks())
        _feed(digest, name.encode(), _type_name(array.type).encode())
        _feed(digest, *_value_parts(array))
    return digest.hexdigest()


def _plain(array: Any) -> Any:
    """``array`` with dictionary encoding undone and large offsets for variable-width types."""
    import pyarrow as pa

    if pa.types.is_dictionary(array.type):
        array = array.dictionary_decode()
    if pa.types.is_string(array.type):
        array = array.cast(pa.large_string())
    elif pa.types.is_binary(array.type):
        array = array.cast(pa.large_binary())
    return array


def _type_name(arrow_type: Any) -> str:
    """The Arrow type's name with the offset width of strings, binaries and lists left out
    (pandas 3 writes ``large_string`` where pandas 2 wrote ``string``)."""
    name = str(arrow_type)
    for large, plain in (("large_string", "string"), ("large_binary", "binary"),
                         ("large_list", "list")):
        name = name.replace(large, plain)
    return name


def _value_parts(array: Any) -> tuple[bytes, ...]:
    """(validity bytes, value bytes...) of a one-chunk Arrow array, nulls as zeros."""
    import pyarrow as pa
    import pyarrow.compute as pc

    valid = np.asarray(array.is_valid(), dtype=np.uint8).tobytes()
    kind = array.type
    if pa.types.is_large_string(kind) or pa.types.is_large_binary(kind):
        filled = pc.fill_null(array, "" if pa.types.is_large_string(kind) else b"")
        lengths = np.asarray(pc.binary_length(filled), dtype="<i8")
        offsets = np.frombuffer(filled.buffers()[1], dtype="<i8")[
            filled.offset:filled.offset + len(filled) + 1]
        data = filled.buffers()[2]
        values = b"" if data is None else data.to_pybytes()[offsets[0]:offsets[-1]]
        return valid, lengths.tobytes(), values
    if pa.types.is_boolean(kind):
        values = np.asarray(pc.fill_null(array, False), dtype=np.uint8)
        return valid, values.tobytes()
    if pa.types.is_primitive(kind) and not pa.types.is_null(kind) and kind.bit_width >= 8:
        # Arrow buffers are little-endian; the bytes of null slots are unspecified.
        width, n = kind.bit_width // 8, len(array)
        raw = np.frombuffer(array.buffers()[1], dtype=np.uint8)
        values = raw[array.offset * width:(array.offset + n) * width].reshape(n, width).copy()
        values[~np.asarray(array.is_valid(), dtype=bool)] = 0
        return valid, values.tobytes()
    # Nested and rare types: their values as canonical JSON (slower; not in built tables).
    return valid, json.dumps(array.to_pylist(), sort_keys=True, default=str).encode()

"""Content hashes: an array's canonical dtype, shape and values, whatever its byte order,
memory order or .npy header; a table's values (see test_format_fingerprint for Parquet)."""

from __future__ import annotations

import numpy as np

from benchmark.data.content import array_content_sha256, file_hashes


def test_byte_order_and_memory_order_leave_the_content_hash(tmp_path):
    values = np.arange(24, dtype="<f8").reshape(2, 3, 4) / 7
    np.save(tmp_path / "c.npy", values)
    np.save(tmp_path / "big.npy", values.astype(">f8"))
    np.save(tmp_path / "fortran.npy", np.asfortranarray(values))
    hashes = {name: file_hashes(tmp_path / f"{name}.npy") for name in ("c", "big", "fortran")}
    assert len({raw for raw, _ in hashes.values()}) == 3
    assert {content for _, content in hashes.values()} == {array_content_sha256(values)}


def test_dtype_shape_and_values_enter_the_content_hash():
    values = np.arange(6, dtype=np.int64)
    reference = array_content_sha256(values)
    assert array_content_sha256(values.astype(np.int32)) != reference
    assert array_content_sha256(values.reshape(2, 3)) != reference
    assert array_content_sha256(values[::-1]) != reference
    assert array_content_sha256(values.copy()) == reference


def test_other_files_are_hashed_by_their_bytes(tmp_path):
    (tmp_path / "skipped_images.csv").write_text("file,reason\na.jpg,truncated\n")
    raw, content = file_hashes(tmp_path / "skipped_images.csv")
    assert raw == content

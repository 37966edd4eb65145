"""The dataset fingerprint is a function of content only (DESIGN §5.3): not of the folder's
name, not of a Parquet writer's metadata or compression; and datasets of the older format,
whose fingerprint was the manifest's bytes, are refused in one sentence."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from benchmark.data import catalog
from benchmark.data.content import file_hashes
from benchmark.data.format import (
    FORMAT_VERSION,
    MANIFEST,
    dataset_name,
    old_format_message,
    open_dataset,
)
from benchmark.errors import DatasetError
from tests.helpers import write_tiny_dataset


def _manifest(path: Path) -> dict:
    return json.loads((path / MANIFEST).read_text())


def _resave_entry(path: Path, rel: str) -> None:
    """Record ``rel``'s new bytes in the manifest (sha256, bytes) as a re-saving tool would,
    keeping the content hash the writer recorded."""
    manifest = _manifest(path)
    data = (path / rel).read_bytes()
    manifest["files"][rel].update(sha256=hashlib.sha256(data).hexdigest(), bytes=len(data))
    (path / MANIFEST).write_text(json.dumps(manifest))


def test_the_folder_name_and_the_name_derived_from_it_leave_the_fingerprint(tmp_path):
    a, b = tmp_path / "first set", tmp_path / "second"
    first = open_dataset(write_tiny_dataset(a, seed=3, name=dataset_name(a)))
    second = open_dataset(write_tiny_dataset(b, seed=3, name=dataset_name(b)))
    assert (first.name, second.name) == ("first-set", "second")
    assert first.fingerprint == second.fingerprint
    other = open_dataset(write_tiny_dataset(tmp_path / "other", seed=4))
    assert other.fingerprint != first.fingerprint


def test_a_table_rewritten_by_another_writer_keeps_its_content_hash(tmp_path):
    path = write_tiny_dataset(tmp_path / "ds", seed=1)
    before = open_dataset(path)
    values = before.table("tracks")
    rel = "tracks.parquet"
    old_bytes, old_content = file_hashes(path / rel)
    table = pq.read_table(path / rel)
    # Another pandas: large_string columns, its own metadata; another pyarrow: zstd, small
    # row groups, dictionary pages off.
    pandas = json.loads(table.schema.metadata[b"pandas"])
    pandas.update(pandas_version="9.9.9", creator={"library": "pyarrow", "version": "99.0"})
    schema = pa.schema([pa.field(f.name, pa.large_string() if pa.types.is_string(f.type)
                                 else f.type) for f in table.schema],
                       metadata={b"pandas": json.dumps(pandas).encode(), b"by": b"other"})
    pq.write_table(table.cast(schema), path / rel, compression="zstd", row_group_size=7,
                   use_dictionary=False)
    new_bytes, new_content = file_hashes(path / rel)
    assert new_bytes != old_bytes and new_content == old_content
    _resave_entry(path, rel)
    after = open_dataset(path)
    assert after.fingerprint == before.fingerprint
    assert after.verify() == []
    assert after.table("tracks").equals(values)


def test_changed_values_change_the_content_hash_and_so_the_fingerprint(tmp_path):
    path = write_tiny_dataset(tmp_path / "ds", seed=1)
    rel = "tracks.parquet"
    table = pq.read_table(path / rel)
    _, content = file_hashes(path / rel)
    splits = table["split"].to_pylist()
    splits[0] = "val" if splits[0] != "val" else "train"
    changed = table.set_column(table.column_names.index("split"), "split", pa.array(splits))
    pq.write_table(changed, path / rel)
    assert file_hashes(path / rel)[1] != content
    renamed = table.rename_columns(["track_id", "fold"])
    pq.write_table(renamed, path / rel)
    assert file_hashes(path / rel)[1] != content


def test_verify_finds_a_content_hash_that_does_not_describe_the_file(tmp_path):
    path = write_tiny_dataset(tmp_path / "ds")
    manifest = _manifest(path)
    manifest["files"]["frames.parquet"]["content_sha256"] = "0" * 64
    (path / MANIFEST).write_text(json.dumps(manifest))
    problems = open_dataset(path).verify()
    assert len(problems) == 1 and "frames.parquet: content hash differs" in problems[0]


def test_a_dataset_of_the_older_format_is_refused_in_one_sentence(tmp_path):
    path = write_tiny_dataset(tmp_path / "ds")
    manifest = _manifest(path)
    for entry in manifest["files"].values():  # as format version 1 wrote it
        del entry["content_sha256"]
    (path / MANIFEST).write_text(json.dumps({**manifest, "format_version": 1}))
    with pytest.raises(DatasetError) as caught:
        open_dataset(path)
    message = str(caught.value)
    assert message == old_format_message(path, 1)
    assert message.count(". ") == 0 and "rebuild it with the 'pedbench build'" in message
    assert f"version {FORMAT_VERSION}" in message


def test_a_cached_default_of_the_older_format_is_not_current(tmp_path, monkeypatch):
    from benchmark.data.synthetic import DEFAULT_CONFIG

    path = tmp_path / "synthetic"
    path.mkdir()
    manifest = {"format_version": FORMAT_VERSION,
                "source": {"synthetic_config": DEFAULT_CONFIG.to_dict()}}
    (path / MANIFEST).write_text(json.dumps(manifest))
    assert catalog._current(path)
    (path / MANIFEST).write_text(json.dumps({**manifest, "format_version": 1}))
    assert not catalog._current(path)

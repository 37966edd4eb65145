"""Atomic writes refused by the system are one sentence and keep what was there."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
import textwrap

import pytest

from benchmark import fileio
from benchmark.errors import StorageError

#: Runs write_bytes_atomic under a 1000-byte file size limit (``ulimit -f``), SIGXFSZ ignored
#: so that the write fails with EFBIG instead of killing the process.
_FULL_DISK = textwrap.dedent("""
    import resource, signal, sys
    from pathlib import Path
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (1000, 1000))
    from benchmark import fileio
    from benchmark.errors import StorageError
    try:
        fileio.write_bytes_atomic(Path(sys.argv[1]), b"x" * 5000)
    except StorageError as exc:
        print(exc)
        sys.exit(3)
""")


def test_a_write_past_the_file_size_limit_is_one_sentence_and_keeps_the_old_file(tmp_path):
    target = tmp_path / "record.json"
    target.write_text("the old record")
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    done = subprocess.run([sys.executable, "-c", _FULL_DISK, str(target)], env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 3, done.stderr
    assert done.stdout.strip().startswith(f"cannot write {target} (File too large): ")
    assert "ulimit -f" in done.stdout and "\n" not in done.stdout.strip()
    assert target.read_text() == "the old record"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["record.json"]  # no temporary file


@pytest.mark.parametrize("code, advice", [(errno.ENOSPC, "the disk is full"),
                                          (errno.EROFS, "the file system is read-only"),
                                          (errno.ELOOP, "remove the link loop")])
def test_a_refused_rename_removes_the_temporary_file(tmp_path, monkeypatch, code, advice):
    target = tmp_path / "LEADERBOARD.md"
    target.write_text("old")

    def refuse(src, dst):
        raise OSError(code, os.strerror(code), str(dst))

    monkeypatch.setattr(fileio.os, "replace", refuse)
    with pytest.raises(StorageError, match=rf"cannot write {target} \(.*\): .*{advice}"):
        fileio.write_text_atomic(target, "new")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["LEADERBOARD.md"]


def test_a_folder_that_cannot_be_made_is_one_sentence(tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(StorageError, match=r"cannot write .*file/sub/x.json \(Not a directory\)"):
        fileio.write_json_atomic(tmp_path / "file" / "sub" / "x.json", {})

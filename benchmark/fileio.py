"""File helpers every part of pedbench shares: atomic writes, SHA-256 of files, and the one
sentence that says why the operating system refused a file.

An atomic write goes to a temporary sibling and is renamed into place, so a reader sees the
old file or the new one, never half of one. A write the system refuses (a full or read-only
disk, the ``ulimit -f`` size limit, a link loop) removes its temporary file, leaves the old
file as it was and raises :class:`benchmark.errors.StorageError` naming the file and the
cause. JSON is written with sorted keys, two-space indent and a final newline, so the same
payload always gives the same bytes (and hash).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from benchmark.errors import StorageError

_HASH_CHUNK = 1 << 22

#: What to do about each error the system gives for a file pedbench writes or reads.
_ADVICE = {
    errno.ENOSPC: "the disk is full; free space and re-run the same command",
    errno.EDQUOT: "the disk quota is used up; free space and re-run the same command",
    errno.EFBIG: "the file would exceed the largest file this process may write (ulimit -f) "
                 "or the file system allows; raise the limit or write elsewhere",
    errno.EROFS: "the file system is read-only; point PEDBENCH_HOME, --out or --results at "
                 "a writable folder",
    errno.EACCES: "permission is denied; make the folder writable or choose another",
    errno.EPERM: "the operation is not permitted there; make the folder writable or choose "
                 "another",
    errno.ELOOP: "a symbolic link on the way to it leads back to itself; remove the link loop",
    errno.ENOTDIR: "a part of its path is a file, not a folder; remove that file or choose "
                   "another path",
    errno.EISDIR: "it is a folder; name a file instead",
    errno.ENAMETOOLONG: "its name is too long for the file system; choose a shorter path",
}


def os_error_sentence(exc: OSError, path: str | Path | None = None, action: str = "write") -> str:
    """``exc`` as one sentence: the file (``path``, else the one ``exc`` names), the system's
    reason and what to do; everything written before is untouched."""
    where = path if path is not None else exc.filename
    reason = exc.strerror or str(exc)
    advice = _ADVICE.get(exc.errno, "check the path and re-run; --debug shows where")
    subject = f"cannot {action} {where}" if where is not None else f"cannot {action} a file"
    return f"{subject} ({reason}): {advice}; the files written before it are kept"


def sha256_file(path: Path) -> str:
    """Hex SHA-256 of a file's bytes, read in chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while chunk := handle.read(_HASH_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def write_bytes_atomic(path: Path, payload: bytes) -> None:
    """Write through a temporary file and a rename, so readers never see half a file; a
    refused write raises StorageError and leaves neither a temporary file nor a changed
    ``path``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_bytes(payload)
        os.replace(tmp, path)
    except OSError as exc:
        raise StorageError(os_error_sentence(exc, path)) from exc
    finally:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass  # e.g. a read-only folder, where the temporary file was never made


@contextlib.contextmanager
def atomic_file(path: Path) -> Iterator[Path]:
    """A temporary sibling of ``path`` to write in pieces (an archive streamed member by
    member), renamed to ``path`` when the block ends and removed when it raises; a refused
    write raises StorageError as :func:`write_bytes_atomic` does."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        yield tmp
        os.replace(tmp, path)
    except OSError as exc:
        raise StorageError(os_error_sentence(exc, path)) from exc
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)


def write_text_atomic(path: Path, text: str) -> None:
    write_bytes_atomic(path, text.encode("utf-8"))


def dumps_json(payload: Any) -> str:
    """The text :func:`write_json_atomic` writes for ``payload``."""
    return json.dumps(payload, indent=2, sort_keys=True) + "\n"


def write_json_atomic(path: Path, payload: Any) -> None:
    write_text_atomic(path, dumps_json(payload))

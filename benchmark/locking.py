"""File locks that say who holds them, so one process at a time builds a dataset, trains a
checkpoint or replaces a folder, and the others wait for it or are told who to wait for.

A lock is ``flock`` on a small file holding the holder's process id. The file is removed on
release; a process that meanwhile locked the removed file tries again on the new one, so two
processes never both hold the lock. ``flock`` ends with its process, so a killed holder
never leaves a stale lock behind.
"""

from __future__ import annotations

import fcntl
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

#: How long a waiter reads a held lock file for its holder's id: the holder writes it just
#: after it gets the lock, so an empty file means that moment has not passed yet.
HOLDER_WAIT_S = 1.0


def _holder(handle) -> str:
    """The process id written in a held lock file, or "?" if none appears in time."""
    deadline = time.monotonic() + HOLDER_WAIT_S
    while True:
        handle.seek(0)
        holder = handle.read().strip()
        if holder or time.monotonic() > deadline:
            return holder or "?"
        time.sleep(0.01)


@contextmanager
def hold(path: Path, *, busy: Callable[[str], None] | None = None) -> Iterator[None]:
    """Hold the lock file ``path`` for the block. When another process holds it, ``busy`` is
    called once with that process's id (it may raise to refuse instead of waiting), and then
    the lock is waited for."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    told = False
    while True:
        handle = open(path, "a+")
        try:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                if busy is not None and not told:
                    told = True
                    busy(_holder(handle))
                fcntl.flock(handle, fcntl.LOCK_EX)
            if os.stat(path).st_ino == os.fstat(handle.fileno()).st_ino:
                break  # the file locked is still the lock file: the holder did not remove it
        except FileNotFoundError:
            pass
        except BaseException:
            handle.close()
            raise
        handle.close()
    try:
        handle.truncate(0)
        handle.write(f"{os.getpid()}\n")
        handle.flush()
        yield
    finally:
        path.unlink(missing_ok=True)
        handle.close()

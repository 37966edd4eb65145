"""Replacing a folder by a complete successor so that a kill at any moment leaves it findable,
and never deleting files pedbench did not write there.

A replacement (:func:`replace_folder`) writes a journal, ``.<name>.replacing.json``, naming
the successor, the old copy and the leftovers (siblings its writer made for it, such as a
build's work folder), then renames the folder to its old copy (``.<name>.old-<uuid>``), the
successor to the folder, removes the leftovers, the journal and last the old copy. A process
killed on the way leaves the journal or an old copy behind; :func:`recover`, called before a
folder is read or replaced, finishes such a replacement (the successor named by a journal
was complete, so it is put in place, and the leftovers are removed), or rolls it back to the
old copy when the successor is gone, and removes old copies once the folder is in place.
Replacements and recoveries of one folder hold its lock, ``.<name>.replacing.lock``
(:mod:`benchmark.locking`), so none sees another half done.

Before the folder is replaced, every file in it is checked against the files pedbench wrote
there (the caller says which); any other file is named and the replacement refused, as
``git clean`` refuses without ``-f``, so a user's notes or results kept in a dataset or
checkpoint folder are never deleted with it.
"""

from __future__ import annotations

import glob
import json
import os
import shutil
import uuid
from collections.abc import Callable, Collection, Iterable
from pathlib import Path

from benchmark import locking
from benchmark.errors import PedbenchError
from benchmark.fileio import write_json_atomic

#: How many foreign files a refusal names.
_NAMED = 3


def journal_path(target: Path) -> Path:
    return target.with_name(f".{target.name}.replacing.json")


def lock_path(target: Path) -> Path:
    return target.with_name(f".{target.name}.replacing.lock")


def old_copies(target: Path) -> list[Path]:
    """The old copies of ``target`` that replacements left, oldest first."""
    pattern = str(target.with_name(f".{glob.escape(target.name)}.old-*"))
    return sorted((Path(p) for p in glob.glob(pattern)), key=_mtime)


def foreign_files(folder: Path, written: Collection[str] | None) -> list[str]:
    """The files under ``folder`` (relative POSIX paths, sorted) that are not in ``written``,
    the files pedbench wrote there; every file when ``written`` is None (pedbench wrote none
    of them). Folders count only through their files; a symbolic link counts as a file."""
    if not folder.is_dir():
        return []
    known = set(written or ())
    return sorted(rel for p in folder.rglob("*") if p.is_symlink() or not p.is_dir()
                  if (rel := p.relative_to(folder).as_posix()) not in known)


def check_foreign(folder: Path, written: Collection[str] | None, what: str,
                  error: type[PedbenchError] = PedbenchError) -> None:
    """Refuse to replace ``folder`` (``what``, e.g. "dataset folder") while it holds files
    pedbench did not write, naming them."""
    foreign = foreign_files(folder, written)
    if foreign:
        named = ", ".join(foreign[:_NAMED]) + (f" and {len(foreign) - _NAMED} more"
                                               if len(foreign) > _NAMED else "")
        raise error(f"{what} {folder} holds {len(foreign)} file(s) pedbench did not write "
                    f"there ({named}); replacing the folder would delete them, so move them "
                    "out of it and re-run")


def replace_folder(target: Path, successor: Path, *,
                   written: Callable[[Path], Collection[str] | None], what: str,
                   error: type[PedbenchError] = PedbenchError,
                   leftovers: Collection[Path] = ()) -> None:
    """Put the complete folder ``successor`` (a sibling) in place of ``target`` (see the
    module); ``written(target)`` gives the files pedbench wrote in the folder now there.
    ``leftovers`` are siblings named ``.<name>.*`` that the writer of ``successor`` made
    (e.g. a build's work folder) and that are removed once it is in place, by this call
    or by the recovery that finishes it after a kill."""
    with locking.hold(lock_path(target)):
        _recover(target)
        if target.exists():
            check_foreign(target, written(target), what, error)
        old = target.with_name(f".{target.name}.old-{uuid.uuid4().hex}")
        journal = journal_path(target)
        left = [Path(p).name for p in leftovers]
        if not all(_sibling_name(n, target) and Path(p).parent == target.parent
                   for n, p in zip(left, leftovers, strict=True)):
            raise ValueError(f"leftovers of {target} must be its siblings named "
                             f".{target.name}.*, got {list(leftovers)}")
        write_json_atomic(journal, {"successor": successor.name, "old": old.name,
                                    "leftovers": left})
        if target.exists():
            os.replace(target, old)
        os.replace(successor, target)
        _remove(target.with_name(n) for n in left)
        journal.unlink()
        shutil.rmtree(old, ignore_errors=True)


def recover(target: Path) -> None:
    """Finish or roll back an interrupted replacement of ``target`` and remove the old copies
    left behind; writes nothing (so works on a read-only disk) when there is nothing to do."""
    target = Path(target)
    if not journal_path(target).exists() and not old_copies(target):
        return
    with locking.hold(lock_path(target)):
        _recover(target)


def _recover(target: Path) -> None:
    """:func:`recover` with the folder's lock held."""
    journal = journal_path(target)
    entry = _read_journal(journal, target)
    if entry is not None:
        successor, old, leftovers = entry
        if successor.is_dir() and not old.exists():  # killed before the first rename
            if target.exists():
                os.replace(target, old)
            os.replace(successor, target)
        elif successor.is_dir() and not target.exists():  # killed between the renames
            os.replace(successor, target)
        elif not target.exists() and old.is_dir():  # the successor is gone: roll back
            os.replace(old, target)
            leftovers = []  # the writer's work may resume from them
        _remove(leftovers)
    journal.unlink(missing_ok=True)
    olds = old_copies(target)
    if not target.exists() and olds:  # an old copy without a journal: roll back to the newest
        os.replace(olds.pop(), target)
    for old in olds:
        shutil.rmtree(old, ignore_errors=True)


def _read_journal(journal: Path, target: Path) -> tuple[Path, Path, list[Path]] | None:
    """(successor, old copy, leftovers) a journal names, all siblings of ``target``; None
    when there is no journal or it is unreadable (it was being written: nothing was renamed
    yet). Leftovers that are not siblings named ``.<name>.*`` are left out."""
    try:
        entry = json.loads(journal.read_text("utf-8"))
        names = entry["successor"], entry["old"]
        left = entry.get("leftovers", [])
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return None
    if not all(_sibling_name(n, target) for n in names):
        return None
    leftovers = [target.with_name(n) for n in left if _sibling_name(n, target)] \
        if isinstance(left, list) else []
    return target.with_name(names[0]), target.with_name(names[1]), leftovers


def _sibling_name(name: object, target: Path) -> bool:
    """Whether ``name`` names a sibling of ``target`` of pedbench's: ``.<name>.<more>``."""
    return (isinstance(name, str) and name.startswith(f".{target.name}.")
            and len(name) > len(target.name) + 2 and "/" not in name and "\0" not in name)


def _remove(folders: Iterable[Path]) -> None:
    for folder in folders:
        if folder.is_symlink() or folder.is_file():
            folder.unlink(missing_ok=True)
        else:
            shutil.rmtree(folder, ignore_errors=True)


def _mtime(path: Path) -> float:
    try:
        return path.lstat().st_mtime
    except OSError:
        return 0.0

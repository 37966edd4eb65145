"""Where pedbench keeps its cache: datasets, checkpoints and result records.

``$PEDBENCH_HOME`` if set, else ``$XDG_CACHE_HOME/pedbench``, else ``~/.cache/pedbench``.
"""

from __future__ import annotations

import os
from pathlib import Path

from benchmark.errors import PedbenchError

DEFAULT_DATASET = "synthetic"


def home() -> Path:
    if os.environ.get("PEDBENCH_HOME"):
        return folder_path(os.environ["PEDBENCH_HOME"], "PEDBENCH_HOME")
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return folder_path(Path(cache).expanduser() / "pedbench", "the cache folder")


def folder_path(value: str | Path, what: str) -> Path:
    """``value`` as a folder path, refused (naming ``what``, e.g. ``--results``) when it, or
    the nearest existing path above it, is a file, so no work starts that must fail."""
    path = Path(value).expanduser()
    nearest = _nearest_existing(path)
    if not nearest.is_dir():
        where = "is a file" if nearest == path else f"lies under {nearest}, which is a file"
        raise PedbenchError(f"{what} {value} {where}; it must name a folder")
    return path


def file_path(value: str | Path, what: str) -> Path:
    """``value`` as the path of a file to write, refused when it names a folder or lies under
    a file."""
    path = Path(value).expanduser()
    if path.is_dir():
        raise PedbenchError(f"{what} {value} is a folder; name the file to write, "
                            f"e.g. {path / 'figure.png'}")
    nearest = _nearest_existing(path.parent)
    if not nearest.is_dir():
        raise PedbenchError(f"{what} {value} lies under {nearest}, which is a file, not a "
                            "folder")
    return path


def _nearest_existing(path: Path) -> Path:
    for candidate in (path, *path.parents):
        if candidate.exists():
            return candidate
    return Path(path.anchor or ".")


def datasets_dir() -> Path:
    return home() / "datasets"


def dataroots_dir() -> Path:
    """Generated source dataroots (the synthetic world) live here."""
    return home() / "dataroots"


def checkpoints_dir() -> Path:
    return home() / "checkpoints"


def results_dir() -> Path:
    return home() / "results"


def verified_dir() -> Path:
    """Remembered hash checks of dataset files (:mod:`benchmark.data.verified`)."""
    return home() / "verified"

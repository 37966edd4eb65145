"""Where pedbench keeps its cache (datasets, checkpoints and result records), which names may
become part of a path, and the check that a path to write stays inside its folder.

The cache is ``$PEDBENCH_HOME`` if set, else ``$XDG_CACHE_HOME/pedbench``, else
``~/.cache/pedbench``.

Every name that becomes a file or folder name (a predictor's entry-point name, a dataset's
name, a checkpoint's config variant) passes :func:`check_name` before any work starts, and
every path pedbench creates or replaces under one of its folders passes :func:`inside`
first. ``inside`` compares resolved paths, so a cache folder that is itself a symlink (e.g.
``$PEDBENCH_HOME/datasets`` on another disk) works, while a name or a link that leads out
of the folder is refused before anything is written.
"""

from __future__ import annotations

import os
import re
import unicodedata
from pathlib import Path

from benchmark.errors import PedbenchError

DEFAULT_DATASET = "synthetic"
#: Longest name :func:`check_name` accepts: room for the suffixes pedbench adds (``@`` and a
#: variant, ``.instances.npz``, ``.<name>.old-<uuid>``) within a file system's 255 bytes.
MAX_NAME_LENGTH = 100
NAME_RULE = ("letters, digits, '_', '.', '+' and '-', not starting with '.', at most "
             f"{MAX_NAME_LENGTH} characters")
_NAME_CHARACTER = re.compile(r"[A-Za-z0-9_.+-]")
_NOT_NAME_CHARACTERS = re.compile(r"[^A-Za-z0-9_.+-]+")


def name_problem(value: object) -> str | None:
    """Why ``value`` cannot be a file or folder name, as a phrase ("contains '/'"); None when
    it can. A name is a non-empty string of :data:`NAME_RULE`: never ``.`` or ``..``, never
    a path with a separator or a drive, never a hidden file, and the same bytes on every
    file system."""
    if not isinstance(value, str):
        return f"is a {type(value).__name__}, not a string"
    if not value:
        return "is empty"
    bad = next((c for c in value if not _NAME_CHARACTER.fullmatch(c)), None)
    if bad is not None:
        return f"contains {bad!r}"
    if value.startswith("."):
        return "starts with '.'"
    if len(value) > MAX_NAME_LENGTH:
        return f"has {len(value)} characters"
    return None


def check_name(value: object, what: str, *, fix: str | None = None,
               error: type[PedbenchError] = PedbenchError) -> str:
    """``value`` if it can be a file or folder name, else ``error``: one sentence of ``what``
    (the value and where it comes from, e.g. "predictor name '../x' from distribution
    'evil 1.0'"), the problem and ``fix`` (by default: the rule to rename it by)."""
    problem = name_problem(value)
    if problem is None:
        return value  # type: ignore[return-value]  # name_problem proved it a str
    fix = fix or f"rename it using only {NAME_RULE}"
    raise error(f"{what} cannot be used as a file name: it {problem}; {fix}")


def derive_name(text: str, fallback: str) -> str:
    """A valid name made from ``text``: ``text`` itself when it is one; else accents are
    dropped (``é`` -> ``e``), each run of other characters becomes ``-``, leading ``.`` and
    ``-`` and trailing ``-`` are removed and the result is cut to :data:`MAX_NAME_LENGTH`;
    ``fallback`` when nothing is left ("my set" -> "my-set", "数据" -> ``fallback``)."""
    if name_problem(text) is None:
        return text
    plain = "".join(c for c in unicodedata.normalize("NFKD", text)
                    if not unicodedata.combining(c))
    name = _NOT_NAME_CHARACTERS.sub("-", plain).lstrip(".-")[:MAX_NAME_LENGTH].rstrip("-")
    return check_name(name or fallback, f"name {name or fallback!r} derived from {text!r}")


def inside(root: str | Path, path: str | Path, what: str, *,
           error: type[PedbenchError] = PedbenchError) -> Path:
    """``path`` (as given) once proven to lie strictly inside ``root``, both resolved with
    every symlink followed; else ``error`` naming ``what`` and where it leads. So a
    symlinked ``root`` is fine, and a name or link leading out of it is refused."""
    try:
        real_root = Path(root).expanduser().resolve()
        real = Path(path).expanduser().resolve()
    except (OSError, RuntimeError) as exc:  # RuntimeError: a symlink loop
        raise error(f"{what} {path} cannot be resolved ({exc}); remove the link loop or "
                    "unreadable folder on the way to it") from None
    if real_root not in real.parents:
        leads = "" if real == Path(path).absolute() else f" (it resolves to {real})"
        raise error(
            f"{what} {path} lies outside {real_root}{leads}; pedbench writes only inside "
            "that folder, so remove the link or name that leads out of it")
    return Path(path)


def home() -> Path:
    if os.environ.get("PEDBENCH_HOME"):
        return folder_path(os.environ["PEDBENCH_HOME"], "PEDBENCH_HOME")
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return folder_path(Path(cache).expanduser() / "pedbench", "the cache folder")


def folder_path(value: str | Path, what: str) -> Path:
    """``value`` as a folder path, refused (naming ``what``, e.g. ``--results``) when it, or
    the nearest existing path above it, is a file, so no work starts that must fail."""
    path = Path(value).expanduser()
    nearest = _nearest_existing(path, what)
    if not nearest.is_dir():
        where = "is a file" if nearest == path else f"lies under {nearest}, which is a file"
        raise PedbenchError(f"{what} {value} {where}; it must name a folder")
    return path


def file_path(value: str | Path, what: str) -> Path:
    """``value`` as the path of a file to write, refused when it names a folder or lies under
    a file. A symbolic link is written through: the path returned is the file it leads to,
    so the link stays; a link that leads nowhere (a loop, a missing target) or out of the
    folder that holds it is refused."""
    path = Path(value).expanduser()
    if path.is_symlink():
        return _link_target(path, value, what)
    if path.is_dir():
        raise PedbenchError(f"{what} {value} is a folder; name the file to write, "
                            f"e.g. {path / 'figure.png'}")
    nearest = _nearest_existing(path.parent, what)
    if not nearest.is_dir():
        raise PedbenchError(f"{what} {value} lies under {nearest}, which is a file, not a "
                            "folder")
    return path


def _link_target(link: Path, value: str | Path, what: str) -> Path:
    """The file the symbolic link ``link`` (given as ``value``) leads to, once proven to lie
    in the folder that holds the link and not to be a folder."""
    try:
        target = link.resolve(strict=True)
    except (OSError, RuntimeError):  # RuntimeError: a symlink loop
        raise PedbenchError(f"{what} {value} is a symbolic link that leads nowhere (a link "
                            "loop or a missing target); remove or fix the link, or name "
                            "another file") from None
    inside(link.parent, link, what)
    if target.is_dir():
        raise PedbenchError(f"{what} {value} is a link to the folder {target}; name the file "
                            f"to write, e.g. {link / 'figure.png'}")
    return target


def _nearest_existing(path: Path, what: str) -> Path:
    """The nearest of ``path`` and the folders above it that exists; a symbolic link on the
    way that leads nowhere (a loop, a missing target) is refused, naming ``what``."""
    for candidate in (path, *path.parents):
        try:
            if candidate.exists():
                return candidate
            broken = candidate.is_symlink()
        except OSError as exc:  # e.g. a folder on the way that may not be read
            raise PedbenchError(f"{what} {path}: {candidate} cannot be read "
                                f"({exc.strerror}); choose a folder you may use") from None
        if broken:
            raise PedbenchError(f"{what} {path}: {candidate} is a symbolic link that leads "
                                "nowhere (a link loop or a missing target); remove or fix "
                                "the link")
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

"""Train-if-needed: checkpoints tied to the dataset fingerprint and the predictor config.

A checkpoint lives at ``$PEDBENCH_HOME/checkpoints/<dataset>-<fingerprint12>/<predictor>/``
when it was trained with the predictor's default config and seed 0, and at
``<predictor>@<variant>/`` otherwise, where ``variant`` is the first 12 hex digits of the
SHA-256 of the effective config and seed (:func:`variant_name`). So a study of seeds or
options keeps one checkpoint per setting and never costs the default one; going back to a
setting loads its checkpoint instead of training again.

Training happens in a sibling folder, ``.<predictor>.training/``, which replaces the
checkpoint folder by a rename only once it is complete, so a failed, interrupted or refused
training never costs the checkpoint that was there:

- ``pedbench-training.json`` (the *key*: dataset fingerprint, predictor, distribution,
  version, config, seed) is written there before ``fit`` starts; the predictor keeps its
  resume state in the same folder, so an interrupted training resumes on the next run. A
  training folder whose key differs is wiped first: nothing trained for other data or
  settings is reused.
- ``pedbench-checkpoint.json`` (the key plus the SHA-256 of every saved file) is written
  after ``save`` succeeds and marks the checkpoint complete.

One process at a time loads, trains or replaces a checkpoint: ``.<predictor>.lock`` beside
the folder (:mod:`benchmark.locking`) is held throughout, so a second ``pedbench run`` of the
same setting says which process is training it, waits, and then loads its checkpoint; a
training folder found without a holder is an interrupted training and resumes. Where the
lock cannot be made (a read-only cache, or one this user may not write), a complete
checkpoint is loaded without it, reading only; anything that would need writing is one
sentence saying what to do. The swap is
recoverable after a kill and refused while the checkpoint folder holds files other than the
saved ones ``pedbench-checkpoint.json`` lists (:mod:`benchmark.replacing`).

The seed is checked before any folder is touched, and every folder is proven to lie inside
``$PEDBENCH_HOME/checkpoints`` (resolved, so that folder may be a symlink) before it is
created, removed or renamed (:func:`benchmark.paths.inside`).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import inspect
import json
import shutil
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchmark import locking, paths, replacing
from benchmark.data.format import Dataset
from benchmark.errors import PedbenchError
from benchmark.fileio import sha256_file, write_json_atomic
from benchmark.protocol import is_trainable
from benchmark.registry import PluginInfo, predictor_config

TRAINING_KEY = "pedbench-training.json"
COMPLETE = "pedbench-checkpoint.json"
#: Why a lock file cannot be made: a read-only file system or a folder that may not be written.
_NOT_WRITABLE = (errno.EROFS, errno.EACCES, errno.EPERM)
#: Training seeds: every value numpy's and torch's generators accept.
MAX_SEED = 2**32 - 1


@dataclass(frozen=True)
class CheckpointState:
    directory: Path
    sha256: str
    trained_now: bool
    #: Seconds the training took, when it ran (None for a checkpoint that did not say).
    train_s: float | None


def checkpoint_dir(dataset: Dataset, predictor_name: str, variant: str | None = None) -> Path:
    """The folder of ``predictor_name``'s checkpoint on ``dataset``: the default setting's
    when ``variant`` is None, else that of :func:`variant_name`'s setting."""
    paths.check_name(predictor_name, f"predictor name {predictor_name!r}")
    paths.check_name(dataset.name, f"dataset name {dataset.name!r}")
    folder = predictor_name
    if variant is not None:
        folder += f"@{paths.check_name(variant, f'checkpoint variant {variant!r}')}"
    root = paths.checkpoints_dir()
    path = root / f"{dataset.name}-{dataset.fingerprint[:12]}" / folder
    return paths.inside(root, path, "checkpoint folder")


def variant_name(config: dict, seed: int, default_config: dict | None) -> str | None:
    """None for the default setting (``config`` equal to ``default_config`` and seed 0, or
    no ``default_config`` known), else 12 hex digits naming this config and seed."""
    if default_config is None or (seed == 0 and config == default_config):
        return None
    text = json.dumps({"config": config, "seed": seed}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def training_dir(directory: Path) -> Path:
    """Where the checkpoint that will replace ``directory`` is trained."""
    staging = directory.with_name(f".{directory.name}.training")
    return paths.inside(paths.checkpoints_dir(), staging, "training folder")


def check_seed(seed: object) -> int:
    """``seed`` as an int, or a PedbenchError saying which seeds there are."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise PedbenchError(f"the training seed must be a whole number from 0 to {MAX_SEED}, "
                            f"got {seed!r}")
    return seed


def training_key(dataset: Dataset, plugin: PluginInfo, predictor: object, seed: int,
                 required: Mapping[str, CheckpointState] | None = None) -> dict:
    """What a checkpoint was trained from: data, predictor, config, seed and, for a
    predictor that builds on others, the hash of each required checkpoint (so a retrained
    requirement retrains its dependents)."""
    key = {
        "dataset": {"name": dataset.name, "fingerprint": dataset.fingerprint},
        "predictor": {"name": plugin.name, "distribution": plugin.distribution,
                      "version": plugin.version, "config": predictor_config(predictor)},
        "seed": seed,
    }
    if required:
        key["required"] = {name: state.sha256 for name, state in sorted(required.items())}
    return key


def _read(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (FileNotFoundError, json.JSONDecodeError, UnicodeDecodeError):
        return None


def _saved_files(directory: Path) -> list[str]:
    """The relative paths of a checkpoint's saved files (not its two pedbench files)."""
    return sorted(rel for p in directory.rglob("*") if p.is_file()
                  if (rel := p.relative_to(directory).as_posix()) not in (TRAINING_KEY, COMPLETE))


def _files_digest(directory: Path) -> str:
    """SHA-256 over the sorted (name, file hash) pairs of a checkpoint's saved files."""
    digest = hashlib.sha256()
    for rel in _saved_files(directory):
        digest.update(f"{rel}\0{sha256_file(directory / rel)}\n".encode())
    return digest.hexdigest()


def _written(directory: Path) -> list[str] | None:
    """The files pedbench wrote in the checkpoint folder ``directory``: its two pedbench
    files and the saved files its completion record lists (every file there, for a record
    that lists none); None when it holds no completion record, so no checkpoint at all."""
    complete = _read(directory / COMPLETE)
    if not isinstance(complete, dict):
        return None
    files = complete.get("files")
    if not isinstance(files, list):
        files = _saved_files(directory)
    return [TRAINING_KEY, COMPLETE, *(f for f in files if isinstance(f, str))]


def ensure_trained(
    dataset: Dataset,
    plugin: PluginInfo,
    predictor: Any,
    *,
    seed: int = 0,
    progress: bool = True,
    retrain: bool = False,
    log=None,
    default_config: dict | None = None,
    required: Mapping[str, CheckpointState] | None = None,
) -> CheckpointState:
    """Load the matching checkpoint, or train one (resuming an interrupted run) and save it;
    the checkpoint folder is replaced only by a complete successor.

    ``default_config`` (the config of the predictor built without options) puts any other
    config or seed in a folder of its own (:func:`variant_name`); without it every setting
    shares the predictor's one folder. ``required`` holds the finished checkpoints of the
    predictors this one declares in ``requires``; their folders reach ``fit`` as
    ``required``."""
    log = log or (lambda message: print(message, file=sys.stderr))
    seed = check_seed(seed)
    required = dict(required or {})
    accepted = inspect.signature(predictor.fit).parameters
    if required and "required" not in accepted:
        raise PedbenchError(f"predictor {plugin.describe()} declares requires "
                            f"({', '.join(required)}) but its fit takes no 'required' argument")
    key = training_key(dataset, plugin, predictor, seed, required)
    variant = variant_name(key["predictor"]["config"], seed, default_config)
    directory = checkpoint_dir(dataset, plugin.name, variant)
    staging = training_dir(directory)

    def busy(holder: str) -> None:
        log(f"pedbench: process {holder} is training {plugin.name} on {dataset.name} into "
            f"{directory}; waiting for it to finish")

    with contextlib.ExitStack() as stack:
        try:
            stack.enter_context(locking.hold(lock_path(directory), busy=busy))
        except OSError as exc:
            if exc.errno not in _NOT_WRITABLE:
                raise
            return _load_read_only(predictor, key, plugin, directory, retrain, exc, log)
        replacing.recover(directory)
        return _load_or_train(dataset, plugin, predictor, key, directory, staging, seed=seed,
                              progress=progress, retrain=retrain, log=log, required=required,
                              accepted=accepted)


def _load_read_only(predictor: Any, key: dict, plugin: PluginInfo, directory: Path,
                    retrain: bool, exc: OSError, log) -> CheckpointState:
    """The complete checkpoint ``directory`` of ``key``, loaded without its lock, which could
    not be made (``exc``); else one sentence saying why it cannot be trained there and what
    to do."""
    interrupted = replacing.journal_path(directory).exists() or replacing.old_copies(directory)
    if not retrain and not interrupted and _is_complete(directory, key, plugin, log):
        return _load(predictor, directory)
    why = ("retraining was asked" if retrain else
           "a replacement of it was interrupted" if interrupted else
           "it holds no complete checkpoint of this dataset and config")
    raise PedbenchError(f"checkpoint folder {directory} cannot be written ({exc.strerror}) "
                        f"and {why}, so {plugin.name} cannot be trained there; make "
                        f"{paths.checkpoints_dir()} writable, or set PEDBENCH_HOME to a "
                        "folder you may write")


def _load_or_train(dataset: Dataset, plugin: PluginInfo, predictor: Any, key: dict,
                   directory: Path, staging: Path, *, seed: int, progress: bool, retrain: bool,
                   log, required: Mapping[str, CheckpointState],
                   accepted: Mapping[str, inspect.Parameter]) -> CheckpointState:
    """:func:`ensure_trained` once it holds the checkpoint's lock."""
    if not retrain:
        if _is_complete(directory, key, plugin, log):
            return _load(predictor, directory)
        if _is_complete(staging, key, plugin, log):  # trained, but the swap was interrupted
            _replace(directory, staging)
            return _load(predictor, directory)
    if directory.exists():  # refused now, not after the training it would waste
        replacing.check_foreign(directory, _written(directory), "checkpoint folder")
    if retrain or _read(staging / TRAINING_KEY) != key:
        if staging.exists():
            shutil.rmtree(staging)
        reason = "as asked" if retrain else "no checkpoint matches this dataset and config"
        log(f"pedbench: training {plugin.name} on {dataset.name} ({reason}); "
            f"checkpoint: {directory}")
    else:
        log(f"pedbench: resuming the interrupted training of {plugin.name} in {staging}")
    staging.mkdir(parents=True, exist_ok=True)
    (staging / COMPLETE).unlink(missing_ok=True)
    write_json_atomic(staging / TRAINING_KEY, key)
    started = time.perf_counter()
    kwargs: dict[str, Any] = {"seed": seed, "progress": progress}
    if "workdir" in accepted:
        kwargs["workdir"] = staging
    if "required" in accepted:
        kwargs["required"] = {name: state.directory for name, state in required.items()}
    predictor.fit(dataset.split("train"), dataset.split("val"), **kwargs)
    predictor.save(staging)
    train_s = time.perf_counter() - started
    digest = _files_digest(staging)
    write_json_atomic(staging / COMPLETE, {"key": key, "sha256": digest, "train_s": train_s,
                                           "files": _saved_files(staging)})
    _replace(directory, staging)
    return CheckpointState(directory, digest, True, train_s)


def _is_complete(directory: Path, key: dict, plugin: PluginInfo, log) -> bool:
    """Whether ``directory`` holds a complete checkpoint of ``key`` with unchanged files."""
    complete = _read(directory / COMPLETE)
    if complete is None or complete.get("key") != key:
        return False
    if _files_digest(directory) == complete.get("sha256"):
        return True
    log(f"pedbench: checkpoint files in {directory} were changed; retraining {plugin.name}")
    return False


def _load(predictor: Any, directory: Path) -> CheckpointState:
    predictor.load(directory)
    complete = _read(directory / COMPLETE)
    spent = complete.get("train_s")
    return CheckpointState(directory, complete["sha256"], False,
                           float(spent) if isinstance(spent, (int, float)) else None)


def _replace(directory: Path, successor: Path) -> None:
    """Put the complete checkpoint ``successor`` in place of ``directory`` by renames that
    survive a kill, refused while ``directory`` holds files pedbench did not write
    (:func:`benchmark.replacing.replace_folder`)."""
    root = paths.checkpoints_dir()
    for path, what in ((directory, "checkpoint folder"), (successor, "training folder")):
        paths.inside(root, path, what)  # again: links may have changed while it trained
    replacing.replace_folder(directory, successor, written=_written, what="checkpoint folder")


def lock_path(directory: Path) -> Path:
    """The lock held while the checkpoint ``directory`` is loaded, trained or replaced."""
    lock = directory.with_name(f".{directory.name}.lock")
    return paths.inside(paths.checkpoints_dir(), lock, "checkpoint lock")


def require_trainable(predictor: object, name: str) -> None:
    if not is_trainable(predictor):
        raise PedbenchError(f"predictor {name!r} does not train (it has no fit/save/load)")

"""The training loop shared by every learned predictor, and its checkpoint files.

One loop for any model: it takes a ``torch.nn.Module``, a batch source per epoch, a
validation batch source and an :class:`Objective` (training loss, validation metrics).

- Deterministic on CPU: the model is built by the caller after :func:`seeded`; each epoch
  reseeds torch and derives its shuffle seed from (seed, epoch), and the learning rate is a
  pure function of the epoch. Resuming from the state of epoch k therefore continues
  exactly as the uninterrupted run would have, bit for bit.
- Resume: after every epoch, ``<workdir>/resume.pt`` (model, optimiser, best-so-far, epoch,
  history) is replaced atomically, and ``<workdir>/train_log.csv`` is rewritten from the
  history (epoch, learning rate, training loss, validation metrics, whether it was the best
  so far; no wall-clock times, so identical runs write identical files). A resume state
  made with another ``key`` (config, seed, data) is never reused.
- Early stopping: training stops when the monitored validation metric has not improved by
  ``min_delta`` for ``patience`` epochs, or at ``epochs``; the model ends with the best
  epoch's weights.
- Divergence: a non-finite loss, gradient or validation metric raises
  :class:`TrainingError`; the last resume state, written after the last good epoch, stays.
- Weight averaging (``average_decay`` > 0, off by default): an exponential moving average of
  the weights, updated after every step (torch's ``AveragedModel``), is what is validated,
  kept as the best state and returned; the raw weights go on training.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import sys
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import Tensor, nn
from tqdm import tqdm

from benchmark.protocol import PredictorError

RESUME_FILE = "resume.pt"
LOG_FILE = "train_log.csv"


class TrainingError(PredictorError):
    """Training cannot go on (diverged, or no data to learn from)."""


@dataclass(frozen=True)
class TrainOptions:
    """Optimisation settings; all of them change the trained weights. The loop has no
    defaults of its own: each predictor chooses (and documents) its values.

    Attributes:
        epochs: most epochs to run.
        learning_rate: Adam's initial learning rate; it follows a cosine decay to
            ``final_lr_fraction`` of it at the last epoch.
        patience: epochs without improvement of the monitored metric before stopping.
        min_delta: smallest decrease of the monitored metric that counts as improvement.
        grad_clip_norm: gradients are scaled down to this global L2 norm.
        weight_decay: Adam's L2 penalty.
        final_lr_fraction: learning rate at the last epoch, as a fraction of the first.
        monitor: name of the validation metric to minimise (a key of
            :meth:`Objective.validate`'s result).
    """

    epochs: int
    learning_rate: float
    patience: int
    min_delta: float
    grad_clip_norm: float
    weight_decay: float
    final_lr_fraction: float
    monitor: str = "loss"

    def learning_rate_at(self, epoch: int) -> float:
        """Learning rate of 0-based ``epoch``."""
        progress = epoch / max(self.epochs - 1, 1)
        cosine = 0.5 * (1.0 + math.cos(math.pi * progress))
        return self.learning_rate * (self.final_lr_fraction + (1 - self.final_lr_fraction)
                                     * cosine)


class Objective(Protocol):
    """What the loop optimises and how it judges an epoch."""

    def loss(self, model: nn.Module, batch: Any, epoch: int) -> Tensor:
        """Scalar training loss of one batch at 0-based ``epoch``."""
        ...

    def validate(self, model: nn.Module, batches: Iterable[Any]) -> dict[str, float]:
        """Validation metrics over all ``batches`` (called under ``torch.no_grad``, in eval
        mode); must contain the ``monitor`` key of the options."""
        ...


@dataclass(frozen=True)
class TrainingSummary:
    """How a call to :func:`train_model` went."""

    epochs_run: int
    best_epoch: int
    best_value: float
    stopped_early: bool
    resumed_from_epoch: int


class TensorBatches:
    """Mini-batches of row-aligned tensors, reshuffled per epoch from a seed.

    Args:
        tensors: tensors sharing their first dimension (instances).
        batch_size: rows per batch (the last batch may be smaller).
        shuffle: draw a fresh permutation from the seed on every call.
    """

    def __init__(self, *tensors: Tensor, batch_size: int, shuffle: bool) -> None:
        sizes = {len(t) for t in tensors}
        if len(sizes) != 1:
            raise ValueError(f"tensors of different lengths {sorted(sizes)}")
        self.tensors, self.batch_size, self.shuffle = tensors, batch_size, shuffle
        self.rows = sizes.pop()

    def __len__(self) -> int:
        return math.ceil(self.rows / self.batch_size)

    def __call__(self, seed: int = 0) -> Iterator[tuple[Tensor, ...]]:
        if self.shuffle:
            order = torch.from_numpy(np.random.default_rng(seed).permutation(self.rows))
            order = order.to(self.tensors[0].device)
        for start in range(0, self.rows, self.batch_size):
            if self.shuffle:
                rows = order[start : start + self.batch_size]
                yield tuple(t[rows] for t in self.tensors)
            else:
                yield tuple(t[start : start + self.batch_size] for t in self.tensors)


def epoch_seed(seed: int, epoch: int) -> int:
    """The seed of 0-based ``epoch`` of a run seeded with ``seed`` (torch and shuffling)."""
    return int(np.random.SeedSequence([seed, epoch]).generate_state(1)[0])


@contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """Use ``threads`` torch CPU threads in a block (None: leave the setting alone)."""
    if threads is None:
        yield
        return
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


@contextmanager
def seeded(seed: int, threads: int | None = None) -> Iterator[None]:
    """Seed torch and turn on deterministic algorithms (and a thread count) for a block;
    torch's global RNG state and settings come back afterwards.

    On CUDA, deterministic algorithms only warn: GPU runs are not promised bit-identical.
    """
    previous = (torch.are_deterministic_algorithms_enabled(),
                torch.is_deterministic_algorithms_warn_only_enabled(), torch.get_rng_state(),
                torch.utils.deterministic.fill_uninitialized_memory)
    torch.use_deterministic_algorithms(True, warn_only=torch.cuda.is_available())
    # Deterministic mode also fills every new tensor with NaN (a debugging aid): a fifth of
    # a CNN training step on the CPU, and nothing our code reads before writing.
    torch.utils.deterministic.fill_uninitialized_memory = False
    torch.manual_seed(seed)
    try:
        with torch_threads(threads):
            yield
    finally:
        torch.use_deterministic_algorithms(previous[0], warn_only=previous[1])
        torch.set_rng_state(previous[2])
        torch.utils.deterministic.fill_uninitialized_memory = previous[3]


def train_model(
    model: nn.Module,
    objective: Objective,
    train_batches: Callable[[int], Iterable[Any]],
    val_batches: Callable[[], Iterable[Any]],
    options: TrainOptions,
    *,
    seed: int,
    key: Mapping[str, Any],
    workdir: Path | None = None,
    progress: bool = False,
    desc: str = "train",
    on_epoch_end: Callable[[int, Mapping[str, float]], None] | None = None,
    keep_start: bool = False,
    average_decay: float = 0.0,
) -> TrainingSummary:
    """Train ``model`` in place and leave it with the best validation epoch's weights.

    Args:
        model: the network, already initialised (under :func:`seeded`) and on its device.
        objective: training loss and validation metrics.
        train_batches: epoch seed -> that epoch's training batches (shuffled from the seed).
        val_batches: () -> the validation batches.
        options: optimisation settings.
        seed: the run's seed; with ``key`` it decides whether a resume state is reused.
        key: JSON-serialisable identity of the run (config, data digest); a resume state
            with another key is discarded, never reused.
        workdir: folder for ``resume.pt`` and ``train_log.csv``; None trains without them.
        progress: show a tqdm bar with the loss and validation metrics.
        desc: label of the progress bar.
        on_epoch_end: called with (0-based epoch, log row) after each epoch is saved.
        keep_start: validate the starting weights first and keep them unless an epoch
            beats them (a warm-started model then never ends worse on ``val`` than it
            began; ``best_epoch`` is -1 when it stays).
        average_decay: decay per step of the moving average of the weights that is
            validated and returned (0: none, the weights themselves).
    """
    if not 0.0 <= average_decay < 1.0:
        raise ValueError(f"average_decay must be in [0, 1), not {average_decay!r}")
    run = _Run(model, objective, options, seed, key, workdir, progress, average_decay)
    if keep_start and run.epoch == 0:
        run.validate_start(val_batches)
    start = run.epoch
    bar = tqdm(total=options.epochs, initial=start, desc=desc, unit="epoch",
               disable=not progress, file=sys.stderr, dynamic_ncols=True)
    with bar:
        while run.epoch < options.epochs and run.stale < options.patience:
            row = run.one_epoch(train_batches, val_batches)
            bar.set_postfix({k: f"{v:.3f}" for k, v in row.items() if k not in _QUIET_COLUMNS},
                            refresh=False)
            bar.update(1)
            if on_epoch_end is not None:
                on_epoch_end(run.epoch - 1, row)
    model.load_state_dict(run.best_state)
    return TrainingSummary(
        epochs_run=run.epoch, best_epoch=run.best_epoch, best_value=run.best_value,
        stopped_early=run.epoch < options.epochs, resumed_from_epoch=start,
    )


_QUIET_COLUMNS = ("epoch", "lr", "best")


class _Run:
    """The mutable state of one training run, saved after every epoch."""

    def __init__(self, model: nn.Module, objective: Objective, options: TrainOptions,
                 seed: int, key: Mapping[str, Any], workdir: Path | None,
                 progress: bool, average_decay: float = 0.0) -> None:
        self.model, self.objective, self.options, self.seed = model, objective, options, seed
        identity: dict[str, Any] = {"run": dict(key), "seed": seed, "options": asdict(options)}
        if average_decay:  # absent when off: keyed as if the option did not exist
            identity["average_decay"] = average_decay
        self.key = json.dumps(identity, sort_keys=True)
        #: The moving average of the weights (None: off); validated and kept instead.
        self.averaged = None
        if average_decay:
            from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

            self.averaged = AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(
                average_decay), use_buffers=True)
        self.workdir = workdir
        # A model may give parts of itself their own learning-rate scale (e.g. a pre-trained
        # part fine-tuned more gently): ``optimizer_groups()`` -> [{"params", "lr_scale"}].
        groups = getattr(model, "optimizer_groups", None)
        params = groups() if callable(groups) else model.parameters()
        self.optimizer = torch.optim.Adam(params, lr=options.learning_rate,
                                          weight_decay=options.weight_decay)
        self.epoch, self.stale, self.best_epoch = 0, 0, -1
        self.best_value = math.inf
        self.best_state = _clone(model.state_dict())
        self.history: list[dict[str, float]] = []
        if workdir is not None:
            self._restore(progress)

    def validate_start(self, val_batches: Callable[[], Iterable[Any]]) -> None:
        """Make the starting weights the best so far, with their validation value."""
        self.model.eval()
        with torch.no_grad():
            self.best_value = float(self._monitored(
                self.objective.validate(self.model, val_batches())))

    def _monitored(self, metrics: Mapping[str, float]) -> float:
        value = metrics.get(self.options.monitor)
        if value is None:
            raise KeyError(f"validation metrics {sorted(metrics)} lack the monitored "
                           f"{self.options.monitor!r}")
        return value

    def one_epoch(self, train_batches: Callable[[int], Iterable[Any]],
                  val_batches: Callable[[], Iterable[Any]]) -> dict[str, float]:
        epoch = self.epoch
        lr = self.options.learning_rate_at(epoch)
        for group in self.optimizer.param_groups:
            group["lr"] = lr * group.get("lr_scale", 1.0)
        train_loss = self._train_epoch(train_batches(epoch_seed(self.seed, epoch)), epoch)
        judged = self.model if self.averaged is None else self.averaged.module
        judged.eval()
        with torch.no_grad():
            metrics = self.objective.validate(judged, val_batches())
        value = self._monitored(metrics)
        if not all(math.isfinite(v) for v in metrics.values()):
            self._diverged(f"the validation metrics are {metrics} after epoch {epoch + 1}")
        improved = value < self.best_value - self.options.min_delta
        if improved:
            self.best_value, self.best_epoch, self.stale = value, epoch, 0
            self.best_state = _clone(judged.state_dict())
        else:
            self.stale += 1
        # No wall-clock column: the log stays byte-identical between identical runs, so the
        # checkpoint folder's hash only changes when the training does.
        row = {"epoch": epoch + 1, "lr": lr, "train_loss": train_loss,
               **{f"val_{k}": float(v) for k, v in metrics.items()}, "best": float(improved)}
        self.history.append(row)
        self.epoch += 1
        self._save()
        return row

    def _train_epoch(self, batches: Iterable[Any], epoch: int) -> float:
        torch.manual_seed(epoch_seed(self.seed, epoch))
        self.model.train()
        total, count = 0.0, 0
        for index, batch in enumerate(batches):
            loss = self.objective.loss(self.model, batch, epoch)
            if not torch.isfinite(loss):
                self._diverged(f"the loss is {loss.item()} at epoch {epoch + 1}, "
                               f"batch {index + 1}")
            # The model's, not the optimiser's: a frozen part's gradients must not pile up
            # (they count in the clipping norm).
            self.model.zero_grad(set_to_none=True)
            loss.backward()
            norm = nn.utils.clip_grad_norm_(self.model.parameters(), self.options.grad_clip_norm)
            if not torch.isfinite(norm):
                self._diverged(f"the gradient norm is {norm.item()} at epoch {epoch + 1}, "
                               f"batch {index + 1}")
            self.optimizer.step()
            if self.averaged is not None:
                self.averaged.update_parameters(self.model)
            total, count = total + loss.item(), count + 1
        if count == 0:
            raise TrainingError("the training split yielded no batches; it has no instances")
        return total / count

    def _diverged(self, what: str) -> None:
        kept = (f"the state after epoch {self.epoch} is kept in {self.workdir}"
                if self.workdir is not None and self.epoch else "nothing was saved")
        raise TrainingError(
            f"training diverged: {what}; {kept}; lower learning_rate "
            f"(now {self.options.learning_rate:g}) or grad_clip_norm and train again"
        )

    # --- resume state -------------------------------------------------------------------
    def _state(self) -> dict[str, Any]:
        state = {"key": self.key, "epoch": self.epoch, "stale": self.stale,
                 "best_epoch": self.best_epoch, "best_value": self.best_value,
                 "best_state": self.best_state, "model": self.model.state_dict(),
                 "optimizer": self.optimizer.state_dict(), "history": self.history}
        if self.averaged is not None:
            state["averaged"] = self.averaged.state_dict()
        return state

    def _save(self) -> None:
        if self.workdir is None:
            return
        self.workdir.mkdir(parents=True, exist_ok=True)
        atomic_torch_save(self._state(), self.workdir / RESUME_FILE)
        _write_log(self.history, self.workdir / LOG_FILE)

    def _restore(self, progress: bool) -> None:
        path = self.workdir / RESUME_FILE
        if not path.is_file():
            return
        try:
            state = torch.load(path, map_location=_device_of(self.model), weights_only=True)
        except Exception as exc:  # torch raises several types for a damaged file
            _notice(progress, f"{path}: unreadable ({exc}); training from scratch")
            return
        if state.get("key") != self.key:
            _notice(progress, f"{path} belongs to another config, seed or dataset; "
                              "training from scratch")
            return
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.averaged is not None:
            self.averaged.load_state_dict(state["averaged"])
        self.epoch, self.stale = state["epoch"], state["stale"]
        self.best_epoch, self.best_value = state["best_epoch"], state["best_value"]
        self.best_state, self.history = state["best_state"], state["history"]
        _notice(progress, f"resuming from epoch {self.epoch} saved in {path}")


def _clone(state: Mapping[str, Tensor]) -> dict[str, Tensor]:
    return {name: value.detach().clone() for name, value in state.items()}


def _device_of(model: nn.Module) -> torch.device:
    return next(model.parameters()).device


def _notice(progress: bool, message: str) -> None:
    if progress:
        tqdm.write(message, file=sys.stderr)


def _write_atomic(path: Path, payload: bytes) -> None:
    """Write through a temporary file and a rename, so a reader never sees half a file."""
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        tmp.write_bytes(payload)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_torch_save(payload: Any, path: Path) -> None:
    """``torch.save`` through a temporary file and a rename."""
    # Saving to a file names the archive's root folder after the (random) temporary file;
    # a buffer keeps the default name, so identical payloads give identical bytes.
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    _write_atomic(path, buffer.getvalue())


def atomic_json_save(payload: Any, path: Path) -> None:
    """JSON (sorted keys, two-space indent, final newline) through a temporary file and a
    rename; the same payload always gives the same bytes."""
    _write_atomic(path, (json.dumps(payload, indent=2, sort_keys=True) + "\n").encode())


def _write_log(history: list[dict[str, float]], path: Path) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(history[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(history)
    _write_atomic(path, buffer.getvalue().encode("utf-8"))

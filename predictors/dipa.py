"""``dipa``: a DiPA-style multimodal trajectory predictor (DESIGN §7; Knittel et al. 2022).

Per instance: world history -> agent frame (:mod:`predictors.models.frames`: origin at the
t0 position, +x along a robust heading) -> per-step (x, y, vx, vy) -> temporal convolutions
-> MLP decoder to K modes × T steps of means, covariances and mode weights -> world frame
(means rotated and translated, covariances R Σ Rᵀ); the parts are in
:mod:`predictors.models.backbone`. The means add the cumulative sum of the decoder's
per-step displacements to a constant-velocity anchor, so the network learns corrections to
constant velocity rather than the whole path.

Mode 0 is the *mean mode*: it regresses the conditional mean of the future and, where the
future is uncertain, carries the top weight, so the most probable mode is the forecast with
the smallest expected squared error (what predRMS and expRMS score); the other modes
specialise through winner-takes-all (what minADE/minFDE score). The loss per batch, derived
in :mod:`predictors.models.losses`::

    1 · WTA ADE (free modes) + 0.5 · CE(closest mode) + w_nll(e) · NLL
      + 1 · RMS error of the mean mode + 5 · RMS error expected under the weights

w_nll ramps from 0.1 to 1.0 over the first 10 epochs; Adam at 2e-3, cosine decay to 5 % over
60 epochs, early stopping after 20 epochs without a better validation loss. After training
the gain of the mean mode's correction is fitted on val (:mod:`predictors.models.mean_gain`).
The original layer sizes and loss weights are unpublished; :class:`DiPAConfig`'s defaults
are pedbench's own, sized to train on the default world and each ETH/UCY fold on one CPU
thread (mode weights: studies/dipa_modes).
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from benchmark.protocol import Forecast, History, TrainingSplit
from predictors.models import frames
from predictors.models.backbone import (
    AgentFrames,
    ConfigError,
    DiPAConfig,
    DiPANetwork,
    MixtureObjective,
    check_splits,
    coerce_option,
)
from predictors.models.layers import MixtureOutput
from predictors.models.mean_gain import with_gain
from predictors.models.modelfile import CheckpointedModel, TimeGrid
from predictors.models.training import TensorBatches, seeded, torch_threads, train_model

NAME = "dipa"
CHECKPOINT_FORMAT = 1
# Instances per forward pass at inference: bounds memory, big enough to amortise overhead.
_PREDICT_CHUNK = 8192


class DiPA(CheckpointedModel):
    """The ``dipa`` predictor (entry point ``predictors.dipa:DiPA``).

    Args:
        device: torch device for training and inference; default CUDA when available,
            else CPU. Not part of :attr:`config`.
        threads: torch CPU threads while fitting and predicting (default 1: every operation
            of this small network is too short for a parallel region to pay off, and on a
            shared machine a second thread that waits for a core stalls the others;
            ``perf/bench_epoch_threads.py``). Not part of :attr:`config`.
        **options: fields of :class:`DiPAConfig` (e.g. ``epochs=3``).
    """

    inputs = frozenset({"positions"})
    name = NAME
    checkpoint_format = CHECKPOINT_FORMAT

    def __init__(self, *, device: str | None = None, threads: int = 1, **options: Any) -> None:
        self.settings = DiPAConfig.from_options(options, self.name)
        #: The full effective configuration (JSON-serialisable), used to match checkpoints.
        self.config: dict[str, Any] = asdict(self.settings)
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        self.threads = coerce_option(self.name, "threads", threads, "int")
        if self.threads < 1:
            raise ConfigError(f"predictor {self.name!r}: threads must be at least 1")
        self.network: DiPANetwork | None = None
        self.grid: TimeGrid | None = None
        self.training: dict[str, Any] = {}
        self.summary: Any = None

    # --- training -------------------------------------------------------------------------
    def fit(self, train: TrainingSplit, val: TrainingSplit, *, seed: int = 0,
            progress: bool = True, workdir: Path | None = None) -> None:
        """Train on ``train``, stopping early on ``val``; resume from ``workdir`` if it holds
        the state of an interrupted run with the same config, seed and data."""
        grid = self._check_splits(train, val)
        with seeded(seed, self.threads):
            train_data = self.agent_tensors(train)
            val_data = self.agent_tensors(val)
            network = DiPANetwork(self.settings, grid).to(self.device)
            val_batches = TensorBatches(*val_data, batch_size=4096, shuffle=False)
            summary = train_model(
                network, MixtureObjective(self.settings.schedule()),
                TensorBatches(*train_data, batch_size=self.settings.batch_size, shuffle=True),
                val_batches, self.settings.train_options(), seed=seed,
                key={"predictor": self.name, "config": self.config, "grid": grid.to_json(),
                     "data": _digest(train, val)},
                workdir=None if workdir is None else Path(workdir),
                progress=progress, desc=f"train {self.name}",
            )
        self.network, self.grid = network.eval(), grid
        #: How the last :meth:`fit` went (a :class:`predictors.models.training.TrainingSummary`).
        self.summary = summary
        self.training = {"seed": seed, "epochs_run": summary.epochs_run,
                         "best_epoch": summary.best_epoch + 1,
                         "best_val_loss": summary.best_value}
        self.calibrate(val)

    def _check_splits(self, train: TrainingSplit, val: TrainingSplit) -> TimeGrid:
        return check_splits(self.name, train, val)

    def agent_tensors(self, split: TrainingSplit) -> tuple[Tensor, Tensor]:
        """(N, H, 4) motion features and (N, T, 2) agent-frame futures of a whole split, as
        float32 tensors on the predictor's device."""
        # Positions-only: the arrays are small enough to transform once and keep in memory.
        agent = AgentFrames.of(split.history, split.timestamps, self.settings)
        target = frames.to_agent(np.asarray(split.future, dtype=np.float64), agent.origin,
                                 agent.rotation)
        return (torch.as_tensor(agent.motion, dtype=torch.float32, device=self.device),
                torch.as_tensor(target, dtype=torch.float32, device=self.device))

    def build_network(self, grid: TimeGrid) -> DiPANetwork:
        return DiPANetwork(self.settings, grid)

    # --- inference ------------------------------------------------------------------------
    def predict(self, history: History) -> Forecast:
        """K-mode Gaussian-mixture forecast of every instance in ``history``."""
        network, grid = self._require_trained()
        grid.check(history, self.name)
        agent = AgentFrames.of(history.positions, history.timestamps, self.settings)
        with torch_threads(self.threads), torch.inference_mode():
            parts = []
            for start in range(0, max(history.batch_size, 1), _PREDICT_CHUNK):
                motion = torch.as_tensor(agent.motion[start : start + _PREDICT_CHUNK],
                                         dtype=torch.float32, device=self.device)
                parts.append(network(motion))
        output = MixtureOutput(*(torch.cat([getattr(p, f) for p in parts])
                                 for f in ("means", "scale_tril", "logits")),
                               sigma_floor=self.settings.sigma_floor_m)
        return with_gain(agent.forecast(output), history, self.mean_gain)


def _digest(*splits: TrainingSplit) -> str:
    """SHA-256 of the splits' history and future arrays: ties a resume state to the data."""
    digest = hashlib.sha256()
    for split in splits:
        for array in (split.history, split.future):
            digest.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
    return digest.hexdigest()

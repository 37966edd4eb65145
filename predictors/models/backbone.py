"""``dipa``: a DiPA-style multimodal trajectory predictor (DESIGN §7; Knittel et al.).

Pipeline per instance: world history -> agent frame (:mod:`predictors.models.frames`: origin at
the t0 position, +x along a robust heading) -> per-step (x, y, vx, vy) -> temporal
convolutions (:class:`predictors.models.layers.TrajectoryEncoder`) -> MLP decoder
(:class:`predictors.models.layers.MixtureDecoder`) to K modes × T steps of means and covariances
plus mode weights -> back to the world frame (means rotated and translated, covariances
R Σ Rᵀ).

The means start from a constant-velocity anchor (the last observed velocity) and add the
cumulative sum of the decoder's per-step displacements, so the network learns corrections
to constant velocity rather than the whole path.

Mode 0 is the *mean mode*: it regresses the conditional mean of the future and, where the
future is uncertain, carries the top weight, so the most probable mode is the forecast with
the smallest expected squared error (what predRMS and expRMS score); the other four modes
specialise through winner-takes-all on the futures it does not cover (what minADE/minFDE
score). The loss, per batch (terms and the reasoning in :mod:`predictors.models.losses`)::

    1 · WTA ADE (free modes) + 0.5 · CE(closest mode) + w_nll(e) · NLL
      + 1 · RMS error of the mean mode + 5 · RMS error expected under the weights

where the last term trains the weights only and w_nll ramps from 0.1 to 1.0 over the first
10 epochs. Adam at 2e-3 with a cosine decay to 5 % over 60 epochs, early
stopping after 20 epochs without a better validation loss. After training, the gain of the
mean mode's correction to constant velocity is fitted on the val split and applied to mode 0
(:mod:`predictors.models.mean_gain`; ``calibrate_mean_mode=false`` keeps the network's forecast).

The original DiPA's layer sizes and loss weights are not published in the reference; the
defaults in :class:`DiPAConfig` are this benchmark's own, sized to train on the default
dataset and on each ETH/UCY fold on one CPU thread and to forecast whole test splits in
batches (the mode weights' accuracy is in ``studies/dipa_modes``). The loss and its
schedule are in :mod:`predictors.models.losses`; the optimisation loop is
:mod:`predictors.models.training`.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from benchmark.protocol import Forecast, History, NDArrayF64, PredictorError, TrainingSplit
from predictors.models import frames
from predictors.models.layers import (
    MixtureDecoder,
    MixtureOutput,
    TrajectoryEncoder,
    covariances_from_tril,
)
from predictors.models.losses import LossSchedule, mixture_loss_terms, mixture_nll, mode_ade
from predictors.models.mean_gain import with_gain
from predictors.models.modelfile import CheckpointedModel, TimeGrid
from predictors.models.training import (
    TensorBatches,
    TrainingError,
    TrainOptions,
    seeded,
    torch_threads,
    train_model,
)

NAME = "dipa"
CHECKPOINT_FORMAT = 1
# Instances per forward pass at inference: bounds memory, big enough to amortise overhead.
_PREDICT_CHUNK = 8192


class ConfigError(PredictorError, TypeError):
    """A predictor option is unknown or has a value of the wrong type or range."""


@dataclass(frozen=True)
class DiPAConfig:
    """Everything that changes a trained DiPA model (the benchmark's own choices).

    Network: ``conv_layers`` temporal convolutions of ``channels`` channels (kernel 3) over
    the H history steps, flattened into ``features`` values; decoder MLP with two hidden
    layers of ``hidden`` units; ``modes`` mixture components; σ_floor = ``sigma_floor_m``.
    Frame: heading blend between ``heading_speed_low_mps`` and ``heading_speed_high_mps``.
    Loss: see :class:`predictors.models.losses.LossSchedule` (the ``*_weight`` and ``nll_*``
    fields; ``mean_weight`` for the mean mode's RMS error, ``expected_weight`` for the RMS
    error expected under the mode weights; both 0 give the loss without a mean mode, in
    which winner-takes-all regresses every mode).
    Optimisation: see :class:`predictors.models.training.TrainOptions`.
    ``calibrate_mean_mode``: after training, fit the gain of the mean mode's correction to
    constant velocity on the val split (:mod:`predictors.models.mean_gain`); false keeps gain 1.
    """

    modes: int = 5
    channels: int = 32
    conv_layers: int = 3
    features: int = 128
    hidden: int = 128
    sigma_floor_m: float = 0.01
    heading_speed_low_mps: float = frames.HEADING_SPEED_LOW_MPS
    heading_speed_high_mps: float = frames.HEADING_SPEED_HIGH_MPS
    wta_weight: float = 1.0
    mode_weight: float = 0.5
    nll_weight_start: float = 0.1
    nll_weight_end: float = 1.0
    nll_ramp_epochs: int = 10
    mean_weight: float = 1.0
    expected_weight: float = 5.0
    epochs: int = 60
    batch_size: int = 256
    learning_rate: float = 2e-3
    patience: int = 20
    min_delta: float = 1e-4
    grad_clip_norm: float = 5.0
    weight_decay: float = 0.0
    final_lr_fraction: float = 0.05
    calibrate_mean_mode: bool = True

    @classmethod
    def from_options(cls, options: Mapping[str, Any], predictor: str = NAME) -> DiPAConfig:
        """Build from keyword options, converting numeric strings; raise
        :class:`ConfigError` naming any unknown option or bad value."""
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(options) - set(known))
        if unknown:
            raise ConfigError(f"predictor {predictor!r} has no option {', '.join(unknown)}; "
                              f"its options are {', '.join(known)}")
        values = {name: coerce_option(predictor, name, value, known[name].type)
                  for name, value in options.items()}
        config = cls(**values)
        config._check_ranges(predictor)
        return config

    def _check_ranges(self, predictor: str) -> None:
        positive = ("modes", "channels", "conv_layers", "features", "hidden", "sigma_floor_m",
                    "epochs", "batch_size", "learning_rate", "patience", "grad_clip_norm")
        bad = [name for name in positive if getattr(self, name) <= 0]
        if not 1 <= self.modes <= 10:
            bad.append("modes")
        if self.heading_speed_high_mps <= self.heading_speed_low_mps:
            bad.append("heading_speed_high_mps")
        if bad:
            raise ConfigError(f"predictor {predictor!r}: option {bad[0]}={getattr(self, bad[0])!r}"
                              " is out of range (sizes, counts and rates must be positive, "
                              "modes at most 10, heading_speed_high_mps above the low one)")

    def schedule(self) -> LossSchedule:
        return LossSchedule(wta=self.wta_weight, mode=self.mode_weight,
                            nll_start=self.nll_weight_start, nll_end=self.nll_weight_end,
                            nll_ramp_epochs=self.nll_ramp_epochs, mean=self.mean_weight,
                            expected=self.expected_weight)

    def train_options(self) -> TrainOptions:
        shared = {f.name for f in fields(TrainOptions)} - {"monitor"}
        return TrainOptions(**{name: getattr(self, name) for name in shared}, monitor="loss")


def coerce_option(predictor: str, name: str, value: Any, kind: str) -> int | float | bool:
    """``value`` of option ``name`` as a ``kind`` ("bool", "int" or "float"), from itself or
    from its text; anything else raises ConfigError naming ``predictor`` and the option."""
    if kind == "bool":
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false"):
            return value.lower() == "true"
        raise ConfigError(f"predictor {predictor!r}: option {name} needs true or false")
    target = int if kind == "int" else float
    if isinstance(value, bool):
        value = None
    elif isinstance(value, str):
        try:
            value = target(value)
        except ValueError:
            value = None
    elif isinstance(value, int | float) and (target is float or float(value).is_integer()):
        value = target(value)
    else:
        value = None
    if value is None:
        raise ConfigError(f"predictor {predictor!r}: option {name} needs a{'n' * (target is int)}"
                          f" {target.__name__}")
    return value


class DiPANetwork(nn.Module):
    """Encoder + decoder with an optional extra feature vector between them.

    Args:
        config: sizes of the layers.
        grid: the time grid (H history steps, T future steps).
        extra_features: size of a feature vector appended to the trajectory encoding
            (appearance predictors); 0 for DiPA itself.
    """

    def __init__(self, config: DiPAConfig, grid: TimeGrid, extra_features: int = 0) -> None:
        super().__init__()
        self.encoder = TrajectoryEncoder(grid.history_steps, frames.MOTION_CHANNELS,
                                         config.channels, config.conv_layers, config.features)
        self.decoder = MixtureDecoder(self.encoder.out_features + extra_features, config.modes,
                                      grid.future_steps, config.hidden, config.sigma_floor_m)
        step_times = torch.as_tensor(grid.future_timestamps, dtype=torch.float32)
        self.register_buffer("step_times", step_times, persistent=False)

    def forward(self, motion: Tensor, extra: Tensor | None = None) -> MixtureOutput:
        """Mixture in the agent frame from (B, H, 4) motion features (and (B, E) extras)."""
        features = self.encoder(motion)
        if extra is not None:
            features = torch.cat([features, extra], dim=-1)
        # Channels 2:4 of the last row: the velocity observed at t0, m/s.
        return self.decoder(features, self.step_times, base_velocity=motion[:, -1, 2:4])


@dataclass(frozen=True)
class AgentFrames:
    """Per-instance agent frames and the network inputs in them.

    Attributes:
        motion: (B, H, 4) agent-frame x, y (m), vx, vy (m/s).
        origin: (B, 2) world position at t0, metres.
        rotation: (B, 2, 2) agent-to-world rotations.
    """

    motion: NDArrayF64
    origin: NDArrayF64
    rotation: NDArrayF64

    @classmethod
    def of(cls, positions: NDArrayF64, timestamps: NDArrayF64, config: DiPAConfig) -> AgentFrames:
        """Frames of (B, H, 2) world histories (seconds ``timestamps`` relative to t0)."""
        positions = np.asarray(positions, dtype=np.float64)
        theta = frames.estimate_heading(positions, timestamps,
                                        speed_low_mps=config.heading_speed_low_mps,
                                        speed_high_mps=config.heading_speed_high_mps)
        origin, rotation = positions[:, -1], frames.rotations(theta)
        agent = frames.to_agent(positions, origin, rotation)
        return cls(frames.motion_features(agent, timestamps), origin, rotation)

    def forecast(self, output: MixtureOutput) -> Forecast:
        """The world-frame :class:`Forecast` of an agent-frame network output."""
        means = output.means.cpu().numpy().astype(np.float64)
        covariances = covariances_from_tril(output.scale_tril.cpu().numpy(), output.sigma_floor,
                                            self.rotation)
        logits = output.logits.cpu().numpy().astype(np.float64)
        weights = np.exp(logits - logits.max(axis=1, keepdims=True))
        return Forecast(
            means=frames.to_world(means, self.origin, self.rotation),
            covariances=covariances,
            weights=weights / weights.sum(axis=1, keepdims=True),
        )


class MixtureObjective:
    """WTA + mode cross-entropy + mixture NLL + mean-mode and expected-weight RMS errors
    (:func:`predictors.models.losses.mixture_loss_terms`), weighted by a :class:`LossSchedule`.

    Batches are tuples ``(*network inputs, target)``, target (B, T, 2) in the agent frame.
    Validation reports ``loss`` (the terms at the schedule's final weights, so epochs
    compare fairly), ``minADE`` and ``minFDE`` over the whole future, metres, and ``NLL``
    at the last step, nats.
    """

    def __init__(self, schedule: LossSchedule) -> None:
        self.schedule = schedule

    def loss(self, model: nn.Module, batch: tuple[Tensor, ...], epoch: int) -> Tensor:
        terms = self._terms(model(*batch[:-1]), batch[-1])
        return self.schedule.combine(terms, self.schedule.weights(epoch))

    def _terms(self, output: MixtureOutput, target: Tensor) -> dict[str, Tensor]:
        # Without weight on the mean term, mode 0 is an ordinary WTA mode.
        return mixture_loss_terms(output, target, mean_mode=self.schedule.mean > 0)

    def validate(self, model: nn.Module, batches: Iterable[tuple[Tensor, ...]]
                 ) -> dict[str, float]:
        final = self.schedule.final_weights()
        sums: dict[str, float] = {}
        count = 0
        for batch in batches:
            output, target = model(*batch[:-1]), batch[-1]
            n = len(target)
            terms = self._terms(output, target)
            ade = mode_ade(output.means, target)
            fde = (output.means[:, :, -1] - target[:, None, -1]).norm(dim=-1)
            values = {"loss": self.schedule.combine(terms, final).item(),
                      "minADE": ade.min(dim=1).values.mean().item(),
                      "minFDE": fde.min(dim=1).values.mean().item(),
                      "NLL": mixture_nll(output, target)[:, -1].mean().item()}
            for name, value in values.items():
                sums[name] = sums.get(name, 0.0) + value * n
            count += n
        return {name: total / count for name, total in sums.items()}


class DiPA(CheckpointedModel):
    """The ``dipa`` predictor (entry point ``predictors.dipa:DiPA``).

    Args:
        device: torch device for training and inference; default CUDA when available,
            else CPU. Not part of :attr:`config`.
        threads: torch CPU threads while fitting and predicting (default 1, see below).
            Not part of :attr:`config`.

    One thread by default: every operation of this small network is too short for a
    parallel region to pay off, and on a shared machine a second thread that has to wait
    for a core stalls each of them (figures in ``perf/RESULTS.md``). Pass ``threads`` to use
    more.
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
        grid = TimeGrid.of(train)
        if grid.history_steps < 2:
            raise TrainingError(f"{self.name} needs at least 2 history steps to estimate a "
                                f"velocity; the dataset has {grid.history_steps}")
        if not grid.matches(TimeGrid.of(val)):
            raise TrainingError("the train and val splits have different time grids; "
                                "rebuild the dataset")
        for split in (train, val):
            if len(split) == 0:
                raise TrainingError(f"the {split.name} split has no instances; {self.name} "
                                    "needs both train and val instances to train")
        return grid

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

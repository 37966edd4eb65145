"""The DiPA backbone that ``dipa``, ``app_pose`` and ``app_net`` share.

:class:`DiPAConfig` (every option that changes a trained network), :class:`DiPANetwork`
(temporal-convolution encoder and mixture decoder, with room for an appearance feature
vector between them), :class:`AgentFrames` (world histories to network inputs and network
outputs back to a world :class:`Forecast`) and :class:`MixtureObjective` (DiPA's loss and
validation metrics for :func:`predictors.models.training.train_model`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from benchmark.protocol import Forecast, NDArrayF64, PredictorError, TrainingSplit
from predictors.models import frames
from predictors.models.layers import (
    MixtureDecoder,
    MixtureOutput,
    TrajectoryEncoder,
    covariances_from_tril,
)
from predictors.models.losses import LossSchedule, mixture_loss_terms, mixture_nll, mode_ade
from predictors.models.modelfile import TimeGrid
from predictors.models.training import TrainingError, TrainOptions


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
    def from_options(cls, options: Mapping[str, Any], predictor: str) -> DiPAConfig:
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


def check_splits(predictor: str, train: TrainingSplit, val: TrainingSplit) -> TimeGrid:
    """The time grid of ``train``, after checking what a trajectory network needs of the
    splits: at least 2 history steps (for a velocity), one grid for both, instances in each;
    otherwise a :class:`TrainingError` naming ``predictor``."""
    grid = TimeGrid.of(train)
    if grid.history_steps < 2:
        raise TrainingError(f"{predictor} needs at least 2 history steps to estimate a "
                            f"velocity; the dataset has {grid.history_steps}")
    if not grid.matches(TimeGrid.of(val)):
        raise TrainingError("the train and val splits have different time grids; "
                            "rebuild the dataset")
    for split in (train, val):
        if len(split) == 0:
            raise TrainingError(f"the {split.name} split has no instances; {predictor} "
                                "needs both train and val instances to train")
    return grid

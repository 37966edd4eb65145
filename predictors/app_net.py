"""``app_net``: DiPA with a per-frame MobileNetV3-Small image encoder (DESIGN §7; the paper's
App-net).

Each history crop is encoded on its own by one CNN (shared weights; no 3-D or video
convolutions): RGB scaled to [0, 1], its centre ``image_crop`` fraction kept (a crop is twice
the person's box, so the person fills the middle half of it), resized to ``image_size``
(area averaging when shrinking), normalised with ImageNet's mean and standard deviation
(so a torchvision checkpoint given with ``pretrained=PATH`` sees what it was trained on),
MobileNetV3-Small's pooled 576 features, a linear projection to ``image_features`` values
with ReLU. Temporal
convolutions across the frames (with the viewing geometry by default), concatenation with
DiPA's trajectory encoding, DiPA's decoder, and DiPA's loss, end to end: see
:mod:`predictors.appearance`.

Training has two stages, both with DiPA's loss: a trajectory warm-up (``warmup_epochs`` of
the DiPA part alone, the appearance input held at zero; cheap, positions only), then end to
end, starting with the decoder's weights on the appearance features set to zero, so the
network begins exactly as the warmed-up trajectory model and learns what the images add. An
epoch of the CNN costs minutes on a CPU where DiPA's costs seconds; without the warm-up the
few end-to-end epochs would have to learn the trajectories too.

No augmentation: a mirrored crop faces the other way in the world, so flipping would teach
the wrong direction.

Overlapping windows share crops: a stride-1 track gives consecutive windows nine crops in
common. Every forward pass therefore encodes each *distinct* crop of the batch once and
gathers the encodings per window. In training, batches are made of groups of
``windows_per_group`` consecutive instances (which share most of their crops), the groups
shuffled per epoch; at inference the distinct crops of a History are found by their bytes.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional

from benchmark.protocol import History, NDArrayI64, TrainingSplit
from predictors.app_pose import _key, agent_future
from predictors.appearance import (
    AppearanceNetwork,
    AppearanceOptions,
    AppearancePredictor,
    require_input,
    view_features,
)
from predictors.checkpoints import TimeGrid
from predictors.dipa import AgentFrames, ConfigError, MixtureObjective
from predictors.mobilenet import (
    FEATURES,
    IMAGENET_MEAN,
    IMAGENET_STD,
    MobileNetV3Small,
    load_torchvision_weights,
)
from predictors.training import TensorBatches, seeded, train_model

NAME = "app_net"
# Instances per History while the split's positions and views are gathered.
_GATHER_BATCH = 4096
# Most distinct crops encoded in one pass at inference (bounds activation memory).
_ENCODE_CHUNK = 1024
#: BatchNorm momentum of the CNN (torchvision's is 0.01; see :class:`CropEncoder`).
BATCH_NORM_MOMENTUM = 0.1
#: Defaults that differ from DiPA's for this (much slower per epoch) model.
APP_NET_DEFAULTS = {"epochs": 6, "patience": 3, "batch_size": 128}


@dataclass(frozen=True)
class AppNetOptions(AppearanceOptions):
    """``image_crop``: centre fraction of each crop the CNN sees; ``image_size``: side it is
    resized to (pixels); ``image_features``: per-frame encoding after the projection;
    ``windows_per_group``: consecutive instances kept together in a training batch;
    ``warmup_epochs``: epochs of the trajectory warm-up (0: none); ``warm_lr_scale``: the
    warmed-up DiPA part's learning rate end to end, as a fraction of the rest's (it is
    fine-tuned, the image branch learns from scratch); ``pretrained``: a local
    torchvision ``mobilenet_v3_small`` state-dict file (None: train from scratch)."""

    image_crop: float = 0.6
    image_size: int = 40
    image_features: int = 32
    windows_per_group: int = 16
    warmup_epochs: int = 40
    warm_lr_scale: float = 0.1
    pretrained: str | None = None


class CropEncoder(nn.Module):
    """(U, S, S, 3) uint8 distinct crops and (B, H) indices into them -> (B, H, F) per-frame
    features (the remaining inputs are passed through)."""

    def __init__(self, image_crop: float, image_size: int, features: int,
                 pretrained: str | None) -> None:
        super().__init__()
        self.cnn = MobileNetV3Small(num_classes=None)
        if pretrained:
            load_torchvision_weights(self.cnn, pretrained, include_classifier=False)
        # channels_last runs MobileNet's convolutions about 3x faster on the CPU.
        self.cnn.to(memory_format=torch.channels_last)
        # torchvision's BatchNorm momentum (0.01) suits ImageNet's million steps; after the
        # few thousand here its running statistics would still be far from the batches'
        # and the network would see other features in eval mode than it learnt on.
        # (Momentum is no parameter: the names and shapes stay torchvision's.)
        for module in self.cnn.modules():
            if isinstance(module, nn.BatchNorm2d):
                module.momentum = BATCH_NORM_MOMENTUM
        self.project = nn.Linear(FEATURES, features)
        self.image_crop, self.image_size = image_crop, image_size
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1),
                             persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1),
                             persistent=False)

    def encode(self, crops: Tensor) -> Tensor:
        """(U, S, S, 3) uint8 -> (U, F) features."""
        side = crops.shape[1]
        keep = max(1, round(side * self.image_crop))
        start = (side - keep) // 2
        crops = crops[:, start : start + keep, start : start + keep]
        x = crops.permute(0, 3, 1, 2).float().div_(255.0)
        if x.shape[-1] != self.image_size:
            x = functional.interpolate(x, size=(self.image_size, self.image_size),
                                       mode="area" if x.shape[-1] > self.image_size
                                       else "bilinear")
        x = ((x - self.mean) / self.std).contiguous(memory_format=torch.channels_last)
        return functional.relu(self.project(self.cnn.features_vector(x)))

    def forward(self, crops: Tensor, index: Tensor, *rest: Tensor
                ) -> tuple[Tensor, tuple[Tensor, ...]]:
        if self.training or len(crops) <= _ENCODE_CHUNK:
            encoded = self.encode(crops)
        else:
            encoded = torch.cat([self.encode(crops[i : i + _ENCODE_CHUNK])
                                 for i in range(0, len(crops), _ENCODE_CHUNK)])
        return encoded[index], rest


def distinct_crops(crops: np.ndarray) -> tuple[np.ndarray, NDArrayI64]:
    """(U, S, S, 3) distinct crops of a (B, H, S, S, 3) array, and the (B, H) index of each
    frame's crop among them (exact byte equality)."""
    b, h = crops.shape[:2]
    flat = np.ascontiguousarray(crops).reshape(b * h, -1)
    rows = flat.view(np.dtype((np.void, flat.shape[1]))).ravel()
    _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
    return flat[first].reshape(-1, *crops.shape[2:]), inverse.reshape(b, h).astype(np.int64)


class GroupedCropBatches:
    """Training or validation batches of an image predictor, each with its distinct crops.

    Args:
        tensors: per-instance tensors (motion, optional views, target), row-aligned.
        crop_index: (N, H) crop row of each history frame.
        crops: (M, S, S, 3) uint8 crop array (a memory map is fine).
        batch_size: instances per batch.
        group: consecutive instances kept together (they share crops).
        shuffle: shuffle the groups per epoch from the seed.
    Yields ``(motion, crops (U, S, S, 3) uint8, index (B, H), *rest, target)``.
    """

    def __init__(self, tensors: tuple[Tensor, ...], crop_index: NDArrayI64, crops: np.ndarray,
                 *, batch_size: int, group: int, shuffle: bool) -> None:
        self.tensors, self.crop_index, self.crops = tensors, crop_index, crops
        self.group = max(1, min(group, batch_size))
        self.groups_per_batch = max(1, batch_size // self.group)
        self.rows = len(crop_index)
        self.shuffle = shuffle

    def __len__(self) -> int:
        return math.ceil(math.ceil(self.rows / self.group) / self.groups_per_batch)

    def __call__(self, seed: int = 0) -> Iterator[tuple[Tensor, ...]]:
        starts = np.arange(0, self.rows, self.group)
        if self.shuffle:
            starts = starts[np.random.default_rng(seed).permutation(len(starts))]
        device = self.tensors[0].device
        for first in range(0, len(starts), self.groups_per_batch):
            rows = np.concatenate([np.arange(s, min(s + self.group, self.rows))
                                   for s in starts[first : first + self.groups_per_batch]])
            unique, inverse = np.unique(self.crop_index[rows], return_inverse=True)
            crops = torch.from_numpy(np.take(self.crops, unique, axis=0)).to(device)
            index = torch.from_numpy(inverse.reshape(len(rows), -1)).to(device)
            picked = torch.from_numpy(rows).to(device)
            motion, *rest = (t[picked] for t in self.tensors)
            yield (motion, crops, index, *rest)


class AppNet(AppearancePredictor):
    """The ``app_net`` predictor (entry point ``predictors.app_net:AppNet``).

    Args:
        device: torch device; default CUDA when available, else CPU.
        threads: torch CPU threads (default: every core; the CNN's convolutions are large
            enough to use them).
        **options: fields of :class:`predictors.dipa.DiPAConfig` (defaults changed as in
            :data:`APP_NET_DEFAULTS`) and :class:`AppNetOptions`.
    """

    name = NAME
    appearance_input = "crops"
    options_type = AppNetOptions

    def __init__(self, *, device: str | None = None, threads: int | None = None,
                 **options: Any) -> None:
        super().__init__(device=device, threads=threads or os.cpu_count() or 1,
                         **{**APP_NET_DEFAULTS, **options})
        for name in ("image_crop", "warm_lr_scale"):
            if not 0.0 < getattr(self.options, name) <= 1.0:
                raise ConfigError(f"predictor {self.name!r}: option {name}="
                                  f"{getattr(self.options, name)!r} must be in (0, 1]")

    def build_network(self, grid: TimeGrid) -> AppearanceNetwork:
        o = self.options
        encoder = CropEncoder(o.image_crop, o.image_size, o.image_features, o.pretrained)
        return AppearanceNetwork(self.settings, grid, o.image_features, o, encoder)

    def frame_inputs(self, history: History, agent: AgentFrames) -> tuple[Tensor, ...]:
        require_input(history.crops, self.name, "crops")
        if self.options.views:
            require_input(history.views, self.name, "views")
        crops, index = distinct_crops(history.crops)
        return (torch.from_numpy(crops).to(self.device),
                torch.from_numpy(index).to(self.device), *self.view_tensor(history, agent))

    def _batches(self, split: TrainingSplit, *, shuffle: bool) -> GroupedCropBatches:
        inputs = frozenset({"positions", "views"} if self.options.views else {"positions"})
        parts: list[tuple[Tensor, ...]] = []
        for history, future in split.batches(_GATHER_BATCH, inputs=inputs):
            agent = AgentFrames.of(history.positions, history.timestamps, self.settings)
            views = (self._tensor(view_features(history.views, agent)),) \
                if self.options.views else ()
            parts.append((self._tensor(agent.motion), *views,
                          self._tensor(agent_future(future, agent))))
        tensors = tuple(torch.cat(column) for column in zip(*parts, strict=True))
        crop_index, crops = split.crop_table()
        return GroupedCropBatches(tensors, np.asarray(crop_index), crops,
                                  batch_size=self.settings.batch_size,
                                  group=self.options.windows_per_group, shuffle=shuffle)

    def fit(self, train: TrainingSplit, val: TrainingSplit, *, seed: int = 0,
            progress: bool = True, workdir: Path | None = None) -> None:
        """Train end to end on ``train``, stopping early on ``val``; resume from
        ``workdir``."""
        grid = self._check_splits(train, val)
        key = _key(self, grid, train, val)
        folder = None if workdir is None else Path(workdir)
        with seeded(seed, self.threads):
            train_batches = self._batches(train, shuffle=True)
            val_batches = self._batches(val, shuffle=False)
            network = self.build_network(grid).to(self.device)
            if self.options.warmup_epochs:
                self._warm_up(network, train_batches, val_batches, seed, key, folder, progress)
                network.dipa_lr_scale = self.options.warm_lr_scale
            objective = self.objective()
            if self.options.warmup_epochs:
                # The warm-up already ramped the likelihood term up; keep it at full weight.
                objective = MixtureObjective(replace(self.settings.schedule(), nll_ramp_epochs=0))
            summary = train_model(
                network, objective, train_batches, val_batches,
                self.settings.train_options(), seed=seed, key={**key, "stage": "end_to_end"},
                workdir=folder, progress=progress, desc=f"train {self.name}",
            )
        self.network, self.grid = network.eval(), grid
        self.record_training(seed, summary)

    def _warm_up(self, network: AppearanceNetwork, train: GroupedCropBatches,
                 val: GroupedCropBatches, seed: int, key: dict[str, Any],
                 workdir: Path | None, progress: bool) -> None:
        """Train the DiPA part alone (appearance input zero), then zero the decoder's
        weights on the appearance features, so end-to-end training starts from it."""
        trajectory = _TrajectoryOnly(network)
        first, last = train.tensors[0], train.tensors[-1]
        options = replace(self.settings.train_options(), epochs=self.options.warmup_epochs)
        train_model(trajectory, self.objective(),
                    TensorBatches(first, last, batch_size=self.settings.batch_size,
                                  shuffle=True),
                    TensorBatches(val.tensors[0], val.tensors[-1], batch_size=4096,
                                  shuffle=False),
                    options, seed=seed, key={**key, "stage": "warmup"},
                    workdir=None if workdir is None else workdir / "warmup",
                    progress=progress, desc=f"train {self.name} (trajectory warm-up)")
        with torch.no_grad():
            network.dipa.decoder.trunk[0].weight[:, -trajectory.extra:] = 0.0


class _TrajectoryOnly(nn.Module):
    """The DiPA part of an appearance network, with the appearance features held at zero."""

    def __init__(self, network: AppearanceNetwork) -> None:
        super().__init__()
        self.dipa = network.dipa
        self.extra = network.appearance.out_features

    def forward(self, motion: Tensor) -> Any:
        return self.dipa(motion, motion.new_zeros(len(motion), self.extra))

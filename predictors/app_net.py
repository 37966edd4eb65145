"""``app_net``: DiPA with a per-frame MobileNetV3-Small image encoder (DESIGN §7; the paper's
App-net).

Each history crop is encoded on its own by one CNN (shared weights; no 3-D or video
convolutions): RGB scaled to [0, 1], its centre ``image_crop`` fraction kept (a crop is twice
the person's box, so the person fills the middle half of it), resized to ``image_size``
(area averaging when shrinking), normalised with ImageNet's mean and standard deviation
(so a torchvision checkpoint given with ``pretrained=PATH`` sees what it was trained on),
MobileNetV3-Small's pooled 576 features. What the frame passes on (``image_input``):

- ``features`` (default): a learnt linear projection of the 576 features to
  ``image_features`` values with ReLU.
- ``keypoints``: the pose head's 40 predicted pose targets of stage 1 (17 keypoints and
  three cue offsets, standardised: :func:`pose_targets`), a bottleneck that carries the
  body's posture and which way it faces, but hardly who the person is.

Which is better was measured on the default world against ``dipa`` with the stage 3 of
the version before, in which DiPA kept learning (studies/app_net_stage3):
``features`` gained more on ``initiation``; the keypoint bottleneck, with or without
cross-fitting, kept ``full`` closer to DiPA but its NLL gain on ``initiation`` at 3 s was
not clear of zero.

Then temporal convolutions across the frames (with the viewing geometry by default),
concatenation with DiPA's trajectory encoding, DiPA's decoder and DiPA's loss: see
:mod:`predictors.models.appearance`.

Training has up to four stages, in one ``fit``, each resumable from its own subfolder:

1. **Pose pretraining** (``pose_epochs``, default 6; needs the dataset's keypoints): the CNN
   and a linear pose head regress every distinct training crop's pose targets (its 17
   keypoints and three offsets: nose − ears, ankles − hips, shoulders − hips), each
   standardised over the training crops (:func:`standardisation` says why), squared error
   where seen, validated on the val split's crops. No ImageNet weights can be loaded
   offline, and the mode loss alone gives the CNN too weak a signal to learn a body from
   scratch in a CPU budget (measured: without this stage ``app_net`` only matched DiPA);
   pose supervision teaches it where the joints are in a few epochs. At test time
   ``app_net`` still sees only the crops. With the keypoint bottleneck the stage is
   *cross-fitted* (``pose_folds``, default 2): the training pedestrians are split into
   folds by track, one estimator is trained per fold on the others' crops, and stage 3
   sees every training crop through an estimator that never saw it; the network keeps
   estimator 1 (trained without fold 1) for val and test crops. Without it stage 3 reads
   the estimator's poses on its own training crops, which are better than on new crops
   (measured: standardised error 0.22 on them against 0.40 on val), learns to trust them
   too much, and its forecasts are overconfident on the test split (NLL worse than
   DiPA's). The folds cost no extra steps: each estimator trains on a fold's share.
2. **Trajectory warm start** (``warm_start``, default on): the ``dipa`` predictor itself,
   fitted with the same options, seed and data (so its network is bit for bit the one
   ``pedbench run --predictor dipa`` trains, and ``app_net − dipa`` measures the appearance
   branch rather than the spread between two DiPA trainings), then copied into the network
   with the decoder's weights on the appearance features at zero, so the network starts as
   that DiPA (:func:`predictors.models.appearance.warm_start`). Measured without it on the
   default world:
   the appearance branch overfits the few hundred training pedestrians (train loss falling
   while val loss rises from epoch ~25: clothing and build identify the few hundred
   training pedestrians) before the trajectory part has converged, and early stopping
   returns a network whose modes are worse than DiPA's on every set. The predictor
   declares ``requires = {"dipa": <its DiPA options>}``, so the harness trains that
   ``dipa`` with the same seed first and hands over its checkpoint, which is loaded instead
   of training the same DiPA again; called without it, ``fit`` trains the DiPA itself.
3. **Appearance network on the frozen CNN** (DiPA's ``epochs`` and ``patience``): every
   distinct train and val crop is encoded once by the frozen CNN (eval mode); the temporal
   convolutions (and the projection, with ``image_input=features``) train on those cached
   encodings with DiPA's loss, as cheap per epoch as ``app_pose``. After a warm start the
   DiPA part learns at ``trajectory_lr_scale`` of the rate, by default 0: DiPA stays as
   ``dipa`` trained it and only the decoder's weights on the appearance features learn, so
   the appearance branch can add to DiPA's forecast but not unlearn it; everything learns
   at ``appearance_lr_scale`` (0.5) of ``learning_rate``, the likelihood term is at full
   weight from the first epoch, and the warm-started weights are kept unless an epoch
   beats them on val. The CNN and the pose head stay as stage 1 left them. Measured on the
   default world (studies/app_net_stage3): with the DiPA part learning at 0.1
   of the rate, stage 3 reshaped DiPA's short-horizon mixture and its NLL on the full test
   set at 1 s was worse than ``dipa``'s by about twice ``dipa``'s own interval. What is
   validated, kept and returned is a moving average of the weights (``appearance_average``,
   decay 0.998 per step, about three epochs): stage 3 overfits the few hundred training
   pedestrians within a few epochs, and without the average which early epoch won on val
   decided much of the result (studies/app_net_stage3: stage-3
   seeds alone moved the full-set NLL at 1 s from +0.015 to +0.055 against ``dipa``).
4. **End-to-end fine-tuning** (``finetune_epochs``, default 2): the CNN and the appearance
   branch together, with DiPA's loss, at ``finetune_lr_scale`` (0.6) of stage 3's learning
   rate, the CNN's BatchNorm statistics held at stage 1's (:attr:`CropEncoder.hold_batch_norm`);
   after a warm start the DiPA part keeps stage 3's ``trajectory_lr_scale`` (frozen by
   default), the moving average is validated and kept, and stage 3's weights stay unless
   an epoch beats them on val. The paper's App-net trains its CNN against the mode loss,
   and this stage does that, at about a minute per epoch on the default world. Measured
   (studies/app_net_stage3): at the full learning rate, without the average,
   without keeping stage 3's weights and with the BatchNorm statistics following stage 4's
   batches, one epoch undid most of stage 3's gain on val; with the statistics following,
   neither epoch beat stage 3 even at a tenth of its rate. The rate was chosen on val
   (studies/app_net_stage3): 0.6 over 0.3 and over a third
   epoch at 0.3.

**Several heads** (``appearance_heads`` = K, default 1, the single network of the paper):
stage 3 trains K appearance branches
(heads) on the one table of cached encodings, head h with seed ``seed + h``, each exactly as
the one-head network trains its own (head 0 *is* that network until stage 4); stage 4 then
fine-tunes the one CNN with all heads at once, on the mean of the heads' losses
(:class:`HeadsObjective`), validating their merge. Every head starts from the same DiPA,
whose weights stay frozen but for the decoder's on the appearance features, so mode k of
one head is mode k of another: the forecast merges the heads' mixtures mode by mode into
one mixture of ``modes`` modes (:func:`predictors.models.layers.merge_mixtures`), and the
mean mode's gain is fitted once on it. Stage 3's seed moves the cue-window NLL by up to 0.2
nats (studies/app_net_heads); the merge averages that out. Four heads were
chosen on val over one (studies/app_net_heads) on the condition that one
training fits 15 minutes; on the AVX2 machines since it did not, and the default went back
to one head by that round's rule.

With ``image_input=features pose_epochs=0`` stage 3 runs on a randomly initialised CNN and
stage 4 is the only one that teaches the CNN, as the paper describes; it needs no keypoints
in the dataset.

No augmentation where the forecast is learnt (stages 3 and 4): a mirrored crop faces the
other way in the world, so flipping would teach the wrong direction. Stage 1 may mirror
(``pose_mirror``): a crop mirrored left to right, with its keypoints mirrored and left and
right joints swapped (:func:`mirror_targets`), is a correct pose example, and the pose CNN
learns the same posture from either side.

Overlapping windows share crops: a stride-1 track gives consecutive windows nine crops in
common. Every forward pass therefore encodes each *distinct* crop of the batch once and
gathers the encodings per window. In training, batches are made of groups of
``windows_per_group`` consecutive instances (which share most of their crops), the groups
shuffled per epoch; at inference the distinct crops of a History are found by their bytes.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional

from benchmark.protocol import History, NDArrayI64, TrainingSplit
from predictors.app_pose import agent_future, resume_key
from predictors.dipa import NAME as DIPA
from predictors.dipa import AgentFrames, ConfigError, DiPA, MixtureObjective
from predictors.models.appearance import (
    AppearanceNetwork,
    AppearanceOptions,
    AppearancePredictor,
    require_input,
    view_features,
    warm_start,
)
from predictors.models.layers import MixtureOutput, merge_mixtures
from predictors.models.mobilenet import (
    FEATURES,
    IMAGENET_MEAN,
    IMAGENET_STD,
    MobileNetV3Small,
    load_torchvision_weights,
)
from predictors.models.modelfile import TimeGrid
from predictors.models.training import (
    TensorBatches,
    TrainingError,
    TrainingSummary,
    seeded,
    train_model,
)

NAME = "app_net"
#: Pose targets of stage 1 (:func:`pose_targets`) and per-frame channels of the keypoint
#: bottleneck: x, y of 17 joints and three relative offsets, each standardised.
KEYPOINT_CHANNELS = 17 * 2 + 3 * 2
IMAGE_INPUTS = ("keypoints", "features")
# Instances per History while the split's positions and views are gathered.
_GATHER_BATCH = 4096
# Most distinct crops encoded in one pass at inference (bounds activation memory).
_ENCODE_CHUNK = 1024
#: BatchNorm momentum of the CNN (torchvision's is 0.01; see :class:`CropEncoder`).
BATCH_NORM_MOMENTUM = 0.1
#: Defaults that differ from DiPA's (none: stages 2 and 3 train like DiPA).
APP_NET_DEFAULTS: dict[str, Any] = {}


@dataclass(frozen=True)
class AppNetOptions(AppearanceOptions):
    """``image_crop``: centre fraction of each crop's height the CNN sees; ``image_size``:
    the height it is resized to (pixels); ``image_crop_width``, ``image_width``: the same
    across (None: ``image_crop`` and ``image_size``, a square; a standing person is about
    half as wide as tall, so a narrower view gives the CNN more pixels of the body at the
    same cost); ``image_input``: what the temporal convolutions get per frame,
    ``features`` (a learnt projection of the CNN's 576 features, the default) or
    ``keypoints`` (the pose head's 40 standardised pose targets; needs ``pose_epochs`` ≥ 1);
    ``image_features``: per-frame encoding after that projection; ``pose_epochs``: epochs
    of pose pretraining of the CNN (0: none; see the module docstring); ``pose_folds``:
    cross-fitting of the pose stage with ``image_input=keypoints`` (1: none; with
    ``features`` one CNN is always used, as the folds' features would not be comparable);
    ``pose_batch_size``: crops per pose batch; ``pose_mirror``: in stage 1, mirror a seeded
    half of each batch's crops left to right, with their pose targets (:func:`mirror_targets`);
    ``warm_start``: train DiPA alone first and
    start the network from it; ``trajectory_lr_scale``: the DiPA part's learning rate after
    the warm start, as a fraction of the rest's (0, the default: DiPA stays frozen but for
    the decoder's weights on the appearance features); ``appearance_lr_scale``: stage 3's
    learning rate after the warm start, as a fraction of ``learning_rate``;
    ``appearance_average``: stages 3 and 4 validate and keep a moving average of their
    weights with this decay per step (0: the weights themselves); ``appearance_patience``:
    stage 3's early-stopping patience after a warm start (None: DiPA's ``patience``; without
    a warm start stage 3 trains DiPA too and always uses DiPA's);
    ``appearance_heads``: stage-3 heads trained on the one CNN, with seeds ``seed``,
    ``seed + 1``, …, fine-tuned together in stage 4 and merged mode by mode into one
    K-mode mixture (:class:`MergedHeads`; 1: one head, the network of the paper; more
    need ``warm_start``, which makes mode k of every head the same mode);
    ``finetune_epochs``: epochs of end-to-end
    training after the frozen-CNN stage (0: none); ``finetune_lr_scale``: its learning rate
    as a fraction of stage 3's; ``windows_per_group``: consecutive
    instances kept together in a fine-tuning batch; ``pretrained``: a local torchvision
    ``mobilenet_v3_small`` state-dict file (None: train from scratch)."""

    image_crop: float = 0.6
    image_size: int = 40
    image_crop_width: float | None = None
    image_width: int | None = None
    image_input: str = "features"
    image_features: int = 32
    pose_epochs: int = 6
    pose_folds: int = 2
    pose_batch_size: int = 128
    pose_mirror: bool = False
    warm_start: bool = True
    trajectory_lr_scale: float = 0.0
    appearance_lr_scale: float = 0.5
    appearance_average: float = 0.998
    appearance_patience: int | None = 8
    appearance_heads: int = 1
    finetune_epochs: int = 2
    finetune_lr_scale: float = 0.6
    windows_per_group: int = 16
    pretrained: str | None = None


class CropEncoder(nn.Module):
    """(U, S, S, 3) uint8 distinct crops and (B, H) indices into them -> (B, H, channels)
    per-frame features (the remaining inputs are passed through)."""

    def __init__(self, image_crop: float, image_size: int, features: int,
                 pretrained: str | None, image_input: str = "features",
                 image_crop_width: float | None = None, image_width: int | None = None
                 ) -> None:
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
        #: The pose head of stage 1: 576 features -> standardised pose targets.
        self.pose_head = nn.Linear(FEATURES, KEYPOINT_CHANNELS)
        self.keypoints = image_input == "keypoints"
        self.project = None if self.keypoints else nn.Linear(FEATURES, features)
        self.channels = KEYPOINT_CHANNELS if self.keypoints else features
        self.image_crop, self.image_size = image_crop, image_size
        self.image_crop_width = image_crop if image_crop_width is None else image_crop_width
        self.image_width = image_size if image_width is None else image_width
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1),
                             persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1),
                             persistent=False)

    #: Keep the CNN's BatchNorms in eval mode while the module trains (stage 4): their
    #: running statistics stay stage 1's, and batches of a few pedestrians' crops do not
    #: replace them.
    hold_batch_norm = False

    def train(self, mode: bool = True) -> CropEncoder:
        super().train(mode)
        if mode and self.hold_batch_norm:
            for module in self.cnn.modules():
                if isinstance(module, nn.BatchNorm2d):
                    module.eval()
        return self

    def encode(self, crops: Tensor) -> Tensor:
        """(U, S, S, 3) uint8 -> (U, F) features."""
        return self.project_features(self.cnn_features(crops))

    def project_features(self, features: Tensor) -> Tensor:
        """(..., 576) CNN features -> (..., channels) per-frame features: the predicted
        keypoints, or the ReLU of the learnt projection."""
        if self.project is None:
            return self.pose_head(features)
        return functional.relu(self.project(features))

    def cnn_features(self, crops: Tensor) -> Tensor:
        """(U, S, S, 3) uint8 -> (U, 576) pooled MobileNetV3-Small features."""
        return self.cnn.features_vector(self.view(crops))

    def view(self, crops: Tensor) -> Tensor:
        """(U, S, S, 3) uint8 -> (U, 3, image_size, image_width) what the CNN sees: the
        centre window, resized, normalised, channels last."""
        side = crops.shape[1]
        tall = max(1, round(side * self.image_crop))
        wide = max(1, round(side * self.image_crop_width))
        top, left = (side - tall) // 2, (side - wide) // 2
        crops = crops[:, top : top + tall, left : left + wide]
        x = crops.permute(0, 3, 1, 2).float().div_(255.0)
        size = (self.image_size, self.image_width)
        if x.shape[-2:] != size:
            shrink = x.shape[-2] >= size[0] and x.shape[-1] >= size[1]
            x = functional.interpolate(x, size=size, mode="area" if shrink else "bilinear")
        return ((x - self.mean) / self.std).contiguous(memory_format=torch.channels_last)

    def forward(self, crops: Tensor, index: Tensor, *rest: Tensor
                ) -> tuple[Tensor, tuple[Tensor, ...]]:
        return _chunked(self.encode, crops, self.training)[index], rest


def _chunked(encode: Callable[[Tensor], Tensor], crops: Tensor, training: bool) -> Tensor:
    """``encode(crops)``, in chunks of ``_ENCODE_CHUNK`` crops when not training (inference
    on a whole split would otherwise hold every crop's activations at once)."""
    if training or len(crops) <= _ENCODE_CHUNK:
        return encode(crops)
    return torch.cat([encode(crops[i : i + _ENCODE_CHUNK])
                      for i in range(0, len(crops), _ENCODE_CHUNK)])


class MergedHeads(nn.Module):
    """Several appearance networks (heads) on one CNN, their mixtures merged mode by mode
    (:func:`predictors.models.layers.merge_mixtures`).

    Head 0 owns the CNN and the pose head; every other head borrows them (they are plain
    attributes of its crop encoder, not registered modules), so the weights are saved,
    moved and trained once. Each head keeps its own projection, appearance branch and DiPA
    (after the warm start the same DiPA but for the decoder's weights on the appearance
    features). ``forward`` takes the inputs of one :class:`AppearanceNetwork` and returns
    the merged mixture; :meth:`head_outputs` the heads' own.
    """

    def __init__(self, heads: list[AppearanceNetwork]) -> None:
        super().__init__()
        self.heads = nn.ModuleList(heads)
        owner = heads[0].frame_encoder
        for head in heads[1:]:
            for name in ("cnn", "pose_head"):
                delattr(head.frame_encoder, name)
                object.__setattr__(head.frame_encoder, name, getattr(owner, name))

    @property
    def frame_encoder(self) -> CropEncoder:
        """Head 0's crop encoder: the CNN and pose head every head uses."""
        return self.heads[0].frame_encoder

    @property
    def dipa_lr_scale(self) -> float:
        return self.heads[0].dipa_lr_scale

    @dipa_lr_scale.setter
    def dipa_lr_scale(self, value: float) -> None:
        for head in self.heads:
            head.dipa_lr_scale = value

    def optimizer_groups(self) -> list[dict]:
        """Every head's groups, each shared parameter (the CNN) in the first one only."""
        seen: set[int] = set()
        groups = []
        for head in self.heads:
            for group in head.optimizer_groups():
                params = [p for p in group["params"] if id(p) not in seen]
                seen.update(id(p) for p in params)
                if params:
                    groups.append({**group, "params": params})
        return groups

    def head_outputs(self, motion: Tensor, crops: Tensor, index: Tensor, *rest: Tensor
                     ) -> list[MixtureOutput]:
        """Each head's mixture; the CNN encodes each distinct crop once for all of them."""
        features = _chunked(self.frame_encoder.cnn_features, crops, self.training)
        return [head.decode(motion, head.frame_encoder.project_features(features)[index],
                            *rest) for head in self.heads]

    def forward(self, motion: Tensor, crops: Tensor, index: Tensor, *rest: Tensor
                ) -> MixtureOutput:
        return merge_mixtures(self.head_outputs(motion, crops, index, *rest))


class HeadsObjective(MixtureObjective):
    """DiPA's loss for :class:`MergedHeads`: training minimises the mean of the heads' own
    losses (each head learns as it would alone; the shared CNN from all of them), and
    validation scores the merged mixture, which is what the predictor returns."""

    def loss(self, model: nn.Module, batch: tuple[Tensor, ...], epoch: int) -> Tensor:
        weights = self.schedule.weights(epoch)
        return torch.stack([self.schedule.combine(self._terms(output, batch[-1]), weights)
                            for output in model.head_outputs(*batch[:-1])]).mean()


#: Bytes of each crop compared first when grouping crops (:func:`distinct_crops`).
_SAMPLED_BYTES = 512


def distinct_crops(crops: np.ndarray) -> tuple[np.ndarray, NDArrayI64]:
    """(U, S, S, 3) distinct crops of a (B, H, S, S, 3) array, in the order of their bytes,
    and the (B, H) index of each frame's crop among them (exact byte equality).

    Sorting whole crops is slow where most are repeated (a stride-1 batch holds each crop up
    to H times, and equal crops compare to their last byte); with the sort below app_net
    predicts the stride-1 test split at 1,557 instances/s instead of 836 on an AVX2 machine
    (perf/RESULTS.md, ``perf/bench_app_net.py``). So the crops are grouped by an evenly
    spaced sample of their bytes, each group checked byte for byte against its first
    member, and only the groups' first members sorted whole; where a check fails the whole
    crops are sorted. Either way the result is that of sorting the whole crops."""
    b, h = crops.shape[:2]
    flat = np.ascontiguousarray(crops).reshape(b * h, math.prod(crops.shape[2:]))
    step = max(1, flat.shape[1] // _SAMPLED_BYTES)
    sample = np.ascontiguousarray(flat[:, ::step])
    _, first, inverse = np.unique(_rows(sample), return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    if step > 1 and not all(np.array_equal(flat[i], flat[first[g]])
                            for i, g in enumerate(inverse.tolist())):
        _, first, inverse = np.unique(_rows(flat), return_index=True, return_inverse=True)
        inverse = inverse.ravel()
    elif step > 1:  # the groups are exact: put them in the order of their whole bytes
        order = np.argsort(_rows(flat[first]).ravel(), kind="stable")
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        first, inverse = first[order], rank[inverse]
    return flat[first].reshape(-1, *crops.shape[2:]), inverse.reshape(b, h).astype(np.int64)


def _rows(flat: np.ndarray) -> np.ndarray:
    """(N, L) bytes -> (N,) items of L bytes each, which compare as byte strings."""
    return np.ascontiguousarray(flat).view(np.dtype((np.void, flat.shape[1]))).ravel()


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
    option_defaults = APP_NET_DEFAULTS
    # 2: the pose head and the standardised pose targets are part of the network.
    checkpoint_format = 2

    def __init__(self, *, device: str | None = None, threads: int | None = None,
                 **options: Any) -> None:
        super().__init__(device=device, threads=threads, **options)
        for name in ("image_crop", "image_crop_width", "finetune_lr_scale",
                     "appearance_lr_scale"):
            if getattr(self.options, name) is None:
                continue
            if not 0.0 < getattr(self.options, name) <= 1.0:
                raise ConfigError(f"predictor {self.name!r}: option {name}="
                                  f"{getattr(self.options, name)!r} must be in (0, 1]")
        if not 0.0 <= self.options.appearance_average < 1.0:
            raise ConfigError(f"predictor {self.name!r}: option appearance_average="
                              f"{self.options.appearance_average!r} must be in [0, 1)")
        if not 0.0 <= self.options.trajectory_lr_scale <= 1.0:
            raise ConfigError(f"predictor {self.name!r}: option trajectory_lr_scale="
                              f"{self.options.trajectory_lr_scale!r} must be in [0, 1]")
        if self.options.image_input not in IMAGE_INPUTS:
            raise ConfigError(f"predictor {self.name!r}: option image_input="
                              f"{self.options.image_input!r} must be one of "
                              f"{', '.join(IMAGE_INPUTS)}")
        if self.options.image_input == "keypoints" and not self.options.pose_epochs:
            raise ConfigError(f"predictor {self.name!r}: image_input=keypoints takes its "
                              "keypoints from the pose stage, so it needs pose_epochs of at "
                              "least 1; without keypoints in the dataset use "
                              "image_input=features pose_epochs=0")
        if self.options.appearance_heads > 1 and not self.options.warm_start:
            raise ConfigError(f"predictor {self.name!r}: appearance_heads="
                              f"{self.options.appearance_heads} merges the heads' modes one "
                              "by one, which needs warm_start=true (every head then starts "
                              "from the same DiPA, so mode k of each is the same mode)")
        if self.options.pose_epochs:
            # Training reads the keypoints (pose pretraining); predicting does not use them.
            self.inputs = self.inputs | {"keypoints"}

    def build_network(self, grid: TimeGrid, seed: int | None = None
                      ) -> AppearanceNetwork | MergedHeads:
        """One :class:`AppearanceNetwork`, or :class:`MergedHeads` of ``appearance_heads``;
        with ``seed`` head h > 0 is initialised under ``seed + h`` (as a one-head network
        of that seed would be) and torch's RNG is left as one head leaves it."""
        heads = [self._head(grid)]
        for h in range(1, self.options.appearance_heads):
            if seed is None:
                heads.append(self._head(grid))
                continue
            with seeded(seed + h):
                heads.append(self._head(grid))
        return heads[0] if len(heads) == 1 else MergedHeads(heads)

    def _head(self, grid: TimeGrid) -> AppearanceNetwork:
        o = self.options
        encoder = CropEncoder(o.image_crop, o.image_size, o.image_features, o.pretrained,
                              o.image_input, o.image_crop_width, o.image_width)
        return AppearanceNetwork(self.settings, grid, encoder.channels, o, encoder)

    def predict_threads(self, history: History) -> int:
        """One thread for a single instance: its few crops are too small a batch for more
        to pay (median 12.7 ms on one thread against 15.7 ms on two on an AVX2 machine,
        ``perf/bench_app_net.py``); ``threads`` otherwise."""
        return 1 if len(history.positions) <= 1 else self.threads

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

    @property
    def requires(self) -> dict[str, dict[str, Any]]:
        """With ``warm_start``: the ``dipa`` predictor with this predictor's DiPA options,
        whose finished checkpoint stage 2 starts from."""
        return {DIPA: asdict(self.settings)} if self.options.warm_start else {}

    def fit(self, train: TrainingSplit, val: TrainingSplit, *, seed: int = 0,
            progress: bool = True, workdir: Path | None = None,
            required: Mapping[str, Path] | None = None) -> None:
        """Train in the stages of the module docstring, stopping each early on ``val``;
        every stage resumes from its own subfolder of ``workdir``. ``required`` may hold the
        finished checkpoint folder of the ``dipa`` of :attr:`requires`, trained with the
        same seed; without it the warm start trains that DiPA here."""
        grid = self._check_splits(train, val)
        key = resume_key(self, grid, train, val)
        folder = None if workdir is None else Path(workdir)

        def stage(name: str) -> Path | None:
            return None if folder is None else folder / name

        summaries: dict[str, Any] = {}
        with seeded(seed, self.threads):
            train_batches = self._batches(train, shuffle=True)
            val_batches = self._batches(val, shuffle=False)
            network = self.build_network(grid, seed).to(self.device)
            encoder = network.frame_encoder
            # The pose estimator that encodes each distinct train crop for stage 3: the
            # network's own unless the pose stage is cross-fitted.
            estimators: tuple[NDArrayI64, NDArrayI64, list[CropEncoder]] | None = None
            if self.options.pose_epochs:
                estimators = self._pretrain_pose(encoder, train, val, seed, key, stage,
                                                 progress, summaries)
            if self.options.warm_start:
                summaries["trajectory"] = self._train_trajectory(
                    network, train, val, seed, stage("trajectory"), progress,
                    (required or {}).get(DIPA))
                network.dipa_lr_scale = self.options.trajectory_lr_scale
            encoded = self._encode_crops(network, train_batches, val_batches, estimators)
            heads = _heads(network)
            for h, head in enumerate(heads):
                name = "frozen" if len(heads) == 1 else f"frozen{h + 1}"
                summaries[name] = self._train_frozen(
                    head, encoded, train_batches, val_batches, seed + h, key, name,
                    stage(name), progress,
                    "" if len(heads) == 1 else f" (head {h + 1} of {len(heads)})")
            del encoded  # the table of every distinct crop's features
            summary = summaries["frozen" if len(heads) == 1 else "frozen1"]
            if self.options.finetune_epochs:
                summary = summaries["finetune"] = self._finetune(
                    network, train_batches, val_batches, seed, key, stage("finetune"),
                    progress)
        self.network, self.grid = network.eval(), grid
        self.record_training(seed, summary)
        self.training["stages"] = {name: {"epochs_run": s.epochs_run,
                                          "best_epoch": s.best_epoch + 1,
                                          "best_value": s.best_value}
                                   for name, s in summaries.items()}
        self.calibrate(val)

    def _finetune(self, network: AppearanceNetwork | MergedHeads, train: GroupedCropBatches,
                  val: GroupedCropBatches, seed: int, key: dict[str, Any],
                  workdir: Path | None, progress: bool) -> Any:
        """Stage 4: the whole network, CNN included, with DiPA's loss at full weight, at
        ``finetune_lr_scale`` of stage 3's learning rate; after a warm start the DiPA part
        keeps stage 3's ``trajectory_lr_scale`` (frozen by default), and, as in stage 3, the
        moving average is what is validated and the starting weights are kept unless an
        epoch beats them on val. Several heads train together (:class:`HeadsObjective`)."""
        o = self.options
        scale = o.finetune_lr_scale * (o.appearance_lr_scale if o.warm_start else 1.0)
        network.dipa_lr_scale = o.trajectory_lr_scale if o.warm_start else 1.0
        network.frame_encoder.hold_batch_norm = True
        # Stage 2 or 3 already ramped the likelihood term up; keep it at full weight.
        schedule = replace(self.settings.schedule(), nll_ramp_epochs=0)
        objective = HeadsObjective(schedule) if isinstance(network, MergedHeads) \
            else MixtureObjective(schedule)
        options = replace(self.settings.train_options(), epochs=o.finetune_epochs,
                          learning_rate=self.settings.learning_rate * scale)
        try:
            return train_model(network, objective, train, val, options, seed=seed,
                               key={**key, "stage": "finetune"}, workdir=workdir,
                               progress=progress, desc=f"train {self.name} (end to end)",
                               keep_start=o.warm_start, average_decay=o.appearance_average)
        finally:
            network.dipa_lr_scale = 1.0
            network.frame_encoder.hold_batch_norm = False

    def _pretrain_pose(self, encoder: CropEncoder, train: TrainingSplit, val: TrainingSplit,
                       seed: int, key: dict[str, Any], stage: Any, progress: bool,
                       summaries: dict[str, Any]
                       ) -> tuple[NDArrayI64, NDArrayI64, list[CropEncoder]]:
        """Stage 1: the CNN and the pose head regress each distinct crop's standardised
        pose targets (:func:`pose_targets`), cross-fitted over ``pose_folds`` folds of the
        training pedestrians with the keypoint bottleneck. Returns the distinct train
        crop rows and, per row, the fold whose estimator did not see it (its index into the
        returned estimators; estimator 0 is the network's own)."""
        rows, points = crop_keypoints(train)
        val_rows, val_points = crop_keypoints(val)
        targets, val_targets = pose_targets(points), pose_targets(val_points)
        val_rows, val_targets = val_rows[:_POSE_VAL_CROPS], val_targets[:_POSE_VAL_CROPS]
        mean, std = standardisation(targets)
        targets, val_targets = (standardise(t, mean, std) for t in (targets, val_targets))
        mirrored = standardise(pose_targets(mirror_targets(points)), mean, std) \
            if self.options.pose_mirror else None
        folds = self.options.pose_folds if encoder.keypoints else 1
        fold = track_folds(np.asarray(train.crop_table()[0]), rows, folds)
        crops = train.crop_table()[1]
        # Every epoch is kept if it improves at all: there are only a few.
        options = replace(self.settings.train_options(), epochs=self.options.pose_epochs,
                          patience=self.options.pose_epochs, monitor="pose_error",
                          min_delta=0.0)
        size, o = self.options.pose_batch_size, self.options
        estimators = []
        for f in range(folds):
            # Estimator f learns from the other folds' pedestrians and encodes fold f's.
            own = encoder if f == 0 else CropEncoder(o.image_crop, o.image_size,
                                                     o.image_features, o.pretrained,
                                                     o.image_input, o.image_crop_width,
                                                     o.image_width).to(self.device)
            keep = fold != f if folds > 1 else np.ones(len(rows), bool)
            name = "pose" if folds == 1 else f"pose{f + 1}"
            summaries[name] = train_model(
                _PoseModel(own), _PoseObjective(),
                CropRowBatches(rows[keep], targets[keep], crops, size, shuffle=True,
                               device=self.device,
                               mirrored=None if mirrored is None else mirrored[keep]),
                CropRowBatches(val_rows, val_targets, val.crop_table()[1], _ENCODE_CHUNK,
                               shuffle=False, device=self.device),
                options, seed=seed, key={**key, "stage": name}, workdir=stage(name),
                progress=progress, desc=f"train {self.name} (pose pretraining"
                + ("" if folds == 1 else f", fold {f + 1} of {folds}") + ")")
            estimators.append(own)
        return rows, fold, estimators

    def _train_trajectory(self, network: AppearanceNetwork | MergedHeads, train: TrainingSplit,
                          val: TrainingSplit, seed: int, workdir: Path | None,
                          progress: bool, checkpoint: Path | None) -> Any:
        """Stage 2, the warm start: the ``dipa`` predictor with the same options, seed and
        data, loaded from its finished ``checkpoint`` (the harness's, see :attr:`requires`)
        or, without one, fitted here (one thread, as ``dipa`` trains by default); either way
        the network starts from the very DiPA that ``pedbench run --predictor dipa`` gives,
        copied in by :func:`predictors.models.appearance.warm_start`."""
        dipa = DiPA(device=str(self.device), **asdict(self.settings))
        if checkpoint is None:
            dipa.fit(train, val, seed=seed, progress=progress, workdir=workdir)
            summary = dipa.summary
        else:
            dipa.load(Path(checkpoint))
            if dipa.training.get("seed") != seed:
                raise TrainingError(f"{self.name}: the dipa checkpoint in {checkpoint} was "
                                    f"trained with seed {dipa.training.get('seed')!r}, this "
                                    f"training has seed {seed}")
            done = dipa.training  # how that training went, as its checkpoint records it
            summary = TrainingSummary(done["epochs_run"], done["best_epoch"] - 1,
                                      done["best_val_loss"], stopped_early=False,
                                      resumed_from_epoch=done["epochs_run"])
        for head in _heads(network):
            warm_start(head, dipa.network)
        return summary

    def _encode_crops(self, network: AppearanceNetwork | MergedHeads,
                      train: GroupedCropBatches, val: GroupedCropBatches,
                      estimators: tuple[NDArrayI64, NDArrayI64, list[CropEncoder]] | None,
                      ) -> tuple[NDArrayI64, Tensor, bool]:
        """Stage 3's table: the sorted distinct train and val crop rows and each one's
        encoding, computed once (eval mode, as at inference) by the estimator that did not
        see the crop in stage 1, and by the network's own for val crops; and whether the
        table holds the final per-frame encodings (the keypoint bottleneck) rather than
        the CNN's features."""
        encoder = network.frame_encoder
        rows = np.unique(np.concatenate([train.crop_index.ravel(), val.crop_index.ravel()]))
        rows = rows[rows >= 0]
        which = np.zeros(len(rows), np.int64)
        models = [encoder]
        if estimators is not None:
            fitted_rows, fold, models = estimators
            at = np.searchsorted(rows, fitted_rows)
            which[at] = fold
        projected = encoder.keypoints
        for model in models:
            model.eval()
        table = None
        with torch.no_grad():
            for i, model in enumerate(models):
                picked = rows[which == i]
                parts = []
                for start in range(0, len(picked), _ENCODE_CHUNK):
                    crops = torch.from_numpy(np.take(
                        train.crops, picked[start : start + _ENCODE_CHUNK], axis=0))
                    out = model.cnn_features(crops.to(self.device))
                    parts.append(model.project_features(out) if projected else out)
                if not parts:
                    continue
                block = torch.cat(parts)
                if table is None:
                    table = block.new_zeros((len(rows), block.shape[1]))
                table[torch.from_numpy(np.flatnonzero(which == i)).to(self.device)] = block
        return rows, table, projected

    def _train_frozen(self, head: AppearanceNetwork, encoded: tuple[NDArrayI64, Tensor, bool],
                      train: GroupedCropBatches, val: GroupedCropBatches, seed: int,
                      key: dict[str, Any], name: str, workdir: Path | None, progress: bool,
                      label: str) -> Any:
        """Stage 3 of one head (its resume state and key named ``name``): everything but
        the CNN and its pose head, on the table of :meth:`_encode_crops`."""
        rows, table, projected = encoded
        model = _FrozenImages(head, table, projected)

        def cached(batches: GroupedCropBatches, shuffle: bool) -> TensorBatches:
            index = torch.from_numpy(np.searchsorted(rows, batches.crop_index)).to(self.device)
            motion, *rest = batches.tensors
            return TensorBatches(motion, index, *rest, batch_size=self.settings.batch_size
                                 if shuffle else 4096, shuffle=shuffle)

        objective, options = self.objective(), self.settings.train_options()
        if self.options.warm_start:
            # The warm start already ramped the likelihood term up; keep it at full weight,
            # keep the warm-started weights unless an epoch beats them on val, and learn
            # from the trained DiPA gently.
            objective = MixtureObjective(replace(self.settings.schedule(), nll_ramp_epochs=0))
            options = replace(options, learning_rate=options.learning_rate
                              * self.options.appearance_lr_scale)
            if self.options.appearance_patience is not None:
                options = replace(options, patience=self.options.appearance_patience)
        return train_model(model, objective, cached(train, True), cached(val, False),
                           options, seed=seed,
                           key={**key, "stage": name}, workdir=workdir,
                           progress=progress, desc=f"train {self.name}{label}",
                           keep_start=self.options.warm_start,
                           average_decay=self.options.appearance_average)


#: Val crops the pose stage is validated on (the first ones of the val split's distinct
#: crops: enough for a stable mean, cheap next to an epoch).
_POSE_VAL_CROPS = 4096


def crop_keypoints(split: TrainingSplit) -> tuple[NDArrayI64, np.ndarray]:
    """The sorted distinct crop rows of a split's history frames and (U, 17, 3) keypoints
    of each (read through the protocol: the split's batches with ``keypoints``)."""
    crop_index = np.asarray(split.crop_table()[0])
    points: dict[int, np.ndarray] = {}
    start = 0
    for history, _ in split.batches(_GATHER_BATCH,
                                    inputs=frozenset({"positions", "keypoints"})):
        require_input(history.keypoints, NAME, "keypoints")
        rows = crop_index[start : start + len(history.positions)]
        start += len(history.positions)
        flat_rows, flat_points = rows.ravel(), history.keypoints.reshape(-1, 17, 3)
        unique, first = np.unique(flat_rows, return_index=True)
        for row, at in zip(unique.tolist(), first.tolist(), strict=True):
            if row >= 0:
                points.setdefault(row, flat_points[at])
    rows = np.fromiter(sorted(points), dtype=np.int64, count=len(points))
    stacked = np.stack([points[r] for r in rows.tolist()]) if len(rows) else \
        np.zeros((0, 17, 3), np.float32)
    return rows, stacked.astype(np.float32)


def track_folds(crop_index: NDArrayI64, rows: NDArrayI64, folds: int) -> NDArrayI64:
    """(U,) fold of each of the sorted distinct crop ``rows``: the crops of one track (found
    as the crops linked by shared windows of ``crop_index`` (N, H)) share a fold, tracks
    alternating between the folds in the order of their first crop."""
    if folds == 1:
        return np.zeros(len(rows), np.int64)
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    index = np.searchsorted(rows, crop_index)
    seen = crop_index >= 0
    a, b = index[:, :-1][seen[:, :-1] & seen[:, 1:]], index[:, 1:][seen[:, :-1] & seen[:, 1:]]
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(len(rows), len(rows)))
    _, component = connected_components(graph, directed=False)
    return (component % folds).astype(np.int64)


def pose_targets(points: np.ndarray) -> np.ndarray:
    """(U, 40, 2) pose targets of (U, 17, 3) keypoints: value and weight (1 where seen).

    The 17 joints' x − 0.5 and y − 0.5, then three offsets that carry the cues with a small
    spread of their own: nose − mean of the ears (which way the head faces), mean of the
    ankles − mean of the hips (a step), mean of the shoulders − mean of the hips (a lean),
    each x and y; an offset is seen where all its joints are."""
    xy, seen = points[..., :2] - 0.5, points[..., 2] > 0

    def offset(a: list[int], b: list[int]) -> tuple[np.ndarray, np.ndarray]:
        return (xy[:, a].mean(1) - xy[:, b].mean(1),
                np.repeat(seen[:, a + b].all(1, keepdims=True), 2, axis=1))

    parts = [offset([0], [3, 4]), offset([15, 16], [11, 12]), offset([5, 6], [11, 12])]
    values = np.concatenate([xy.reshape(len(xy), 17 * 2), *(v for v, _ in parts)], axis=1)
    weights = np.concatenate([np.repeat(seen, 2, axis=1), *(w for _, w in parts)], axis=1)
    return np.stack([values, weights.astype(values.dtype)], axis=-1).astype(np.float32)


#: COCO-17 index of each joint's mirror image (left and right swap; nose stays).
COCO_MIRROR = (0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15)


def mirror_targets(points: np.ndarray) -> np.ndarray:
    """(U, 17, 3) keypoints of the left-right mirrored crops: x -> 1 − x, and each left joint
    becomes the right one (a mirrored left wrist is where a right wrist is seen)."""
    mirrored = points[:, list(COCO_MIRROR)].copy()
    mirrored[..., 0] = np.where(mirrored[..., 2] > 0, 1.0 - mirrored[..., 0], 0.0)
    return mirrored


def standardisation(targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation of each pose target over the crops where it is seen.

    Standardising matters: in crop units the swinging legs dominate a plain squared error
    (the nose's offset from the ears spreads by ~0.02 of the crop), and a CNN trained on it
    from scratch learns the mean pose only (``studies/probe_pose_targets`` on the default
    world, two epochs on 15,000 crops: pose-head R² on val −1.12 and a probe's facing
    accuracy on profile heads 59 % in crop units; 0.36 and 80 % standardised)."""
    values, weights = targets[..., 0], targets[..., 1]
    count = np.maximum(weights.sum(0), 1.0)
    mean = (values * weights).sum(0) / count
    var = (np.square(values - mean) * weights).sum(0) / count
    return mean.astype(np.float32), np.sqrt(var + 1e-8).astype(np.float32)


def standardise(targets: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    out = targets.copy()
    out[..., 0] = (targets[..., 0] - mean) / std * targets[..., 1]
    return out


class CropRowBatches:
    """Batches of (crops (U, S, S, 3) uint8, targets (U, C, 2)) for given crop rows,
    reshuffled per epoch from a seed; each batch's rows are read in ascending order (the
    crop array may be a memory map). With ``mirrored`` (the targets of the mirrored crops)
    a seeded half of each shuffled batch is mirrored left to right, with those targets."""

    def __init__(self, rows: NDArrayI64, targets: np.ndarray, crops: np.ndarray,
                 batch_size: int, *, shuffle: bool, device: torch.device,
                 mirrored: np.ndarray | None = None) -> None:
        self.rows, self.targets, self.crops = rows, torch.from_numpy(targets), crops
        self.mirrored = None if mirrored is None else torch.from_numpy(mirrored)
        self.batch_size, self.shuffle, self.device = batch_size, shuffle, device

    def __len__(self) -> int:
        return math.ceil(len(self.rows) / self.batch_size)

    def __call__(self, seed: int = 0) -> Iterator[tuple[Tensor, Tensor]]:
        rng = np.random.default_rng(seed)
        order = rng.permutation(len(self.rows)) if self.shuffle else np.arange(len(self.rows))
        flip = (rng.random(len(self.rows)) < 0.5) if self.mirrored is not None \
            and self.shuffle else None
        for start in range(0, len(order), self.batch_size):
            picked = np.sort(order[start : start + self.batch_size])
            crops = torch.from_numpy(np.take(self.crops, self.rows[picked], axis=0))
            targets = self.targets[picked]
            if flip is not None:
                turn = torch.from_numpy(flip[picked])
                crops[turn] = crops[turn].flip(2)  # (U, S, S, 3): the width axis
                targets[turn] = self.mirrored[picked][turn]
            yield crops.to(self.device), targets.to(self.device)


class _PoseModel(nn.Module):
    """The crop encoder's CNN and pose head: crops -> (U, 40) standardised pose targets."""

    def __init__(self, encoder: CropEncoder) -> None:
        super().__init__()
        self.encoder = encoder

    def forward(self, crops: Tensor) -> Tensor:
        return self.encoder.pose_head(self.encoder.cnn_features(crops))


class _PoseObjective:
    """Mean squared error of the standardised pose targets where they are seen (1.0: no
    better than the mean pose)."""

    @staticmethod
    def _error(model: nn.Module, batch: tuple[Tensor, Tensor]) -> tuple[Tensor, Tensor]:
        crops, targets = batch
        seen = targets[..., 1]
        squared = (model(crops) - targets[..., 0]).square()
        return (squared * seen).sum(), seen.sum()

    def loss(self, model: nn.Module, batch: Any, epoch: int) -> Tensor:
        total, count = self._error(model, batch)
        return total / count.clamp(min=1.0)

    def validate(self, model: nn.Module, batches: Any) -> dict[str, float]:
        total = count = 0.0
        for batch in batches:
            t, c = self._error(model, batch)
            total, count = total + float(t), count + float(c)
        return {"pose_error": total / max(count, 1.0)}


def _heads(network: AppearanceNetwork | MergedHeads) -> list[AppearanceNetwork]:
    return list(network.heads) if isinstance(network, MergedHeads) else [network]


class _FrozenImages(nn.Module):
    """An appearance network whose CNN is replaced by a table of its features: forward
    takes (motion, (B, H) rows of the table, *views) like the network takes crops. Only the
    parameters outside the CNN and its pose head train."""

    def __init__(self, network: AppearanceNetwork, table: Tensor, projected: bool) -> None:
        super().__init__()
        self.network = network
        self.table = table  # a plain attribute: not saved in the resume states
        self.projected = projected  # the table holds the frames' final encodings

    def optimizer_groups(self) -> list[dict]:
        """The network's groups (DiPA at its scale, the rest at 1) less the CNN and the
        pose head."""
        encoder = self.network.frame_encoder
        frozen = {id(p) for p in (*encoder.cnn.parameters(), *encoder.pose_head.parameters())}
        return [{**group, "params": [p for p in group["params"] if id(p) not in frozen]}
                for group in self.network.optimizer_groups()]

    def forward(self, motion: Tensor, index: Tensor, *rest: Tensor) -> Any:
        net = self.network
        per_frame = self.table[index]
        if not self.projected:
            per_frame = net.frame_encoder.project_features(per_frame)
        return net.decode(motion, per_frame, *rest)

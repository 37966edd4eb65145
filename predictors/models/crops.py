"""The image side of ``app_net``: MobileNetV3-Small over each distinct crop, several heads
on one CNN, and batches that keep the crops overlapping windows share together.

Overlapping windows share crops (a stride-1 track gives consecutive windows nine crops in
common), so every forward pass encodes each *distinct* crop of its batch once and gathers
the encodings per window: in training the batches are groups of consecutive instances whose
distinct crops are found by crop row (:class:`GroupedCropBatches`); at inference by their
bytes (:func:`distinct_crops`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional

from benchmark.protocol import NDArrayI64
from predictors.models.appearance import AppearanceNetwork
from predictors.models.backbone import MixtureObjective
from predictors.models.layers import MixtureOutput, merge_mixtures
from predictors.models.mobilenet import (
    FEATURES,
    IMAGENET_MEAN,
    IMAGENET_STD,
    MobileNetV3Small,
    load_torchvision_weights,
)
from predictors.models.pose_targets import KEYPOINT_CHANNELS

#: Most distinct crops encoded in one pass at inference (bounds activation memory).
ENCODE_CHUNK = 1024
#: BatchNorm momentum of the CNN (torchvision's is 0.01; see :class:`CropEncoder`).
BATCH_NORM_MOMENTUM = 0.1


class CropEncoder(nn.Module):
    """(U, S, S, 3) uint8 distinct crops and (B, H) indices into them -> (B, H, channels)
    per-frame features (the remaining inputs are passed through).

    What the CNN sees (:meth:`view`): RGB scaled to [0, 1], the centre ``image_crop``
    fraction of the crop (a crop is twice the person's box, so the person fills the middle
    half of it), resized to ``image_size`` (area averaging when shrinking) and normalised
    with ImageNet's mean and standard deviation, so a torchvision checkpoint given with
    ``pretrained=PATH`` sees what it was trained on. Then MobileNetV3-Small's pooled 576
    features, and either the pose head's standardised pose targets (``image_input=
    keypoints``) or a learnt projection to ``features`` values with ReLU.
    """

    def __init__(self, image_crop: float, image_size: int, features: int,
                 pretrained: str | None, image_input: str = "features",
                 image_crop_width: float | None = None, image_width: int | None = None
                 ) -> None:
        super().__init__()
        self.cnn = MobileNetV3Small(num_classes=None)
        if pretrained:
            load_torchvision_weights(self.cnn, pretrained, include_classifier=False)
        # channels_last: the memory layout MobileNet's convolutions run fastest in on a CPU.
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
    """``encode(crops)``, in chunks of ``ENCODE_CHUNK`` crops when not training (inference
    on a whole split would otherwise hold every crop's activations at once)."""
    if training or len(crops) <= ENCODE_CHUNK:
        return encode(crops)
    return torch.cat([encode(crops[i : i + ENCODE_CHUNK])
                      for i in range(0, len(crops), ENCODE_CHUNK)])


class MergedHeads(nn.Module):
    """Several appearance networks (heads) on one CNN, their mixtures merged mode by mode
    (:func:`predictors.models.layers.merge_mixtures`).

    Head 0 owns the CNN and the pose head; every other head borrows them (they are plain
    attributes of its crop encoder, not registered modules), so the weights are saved,
    moved and trained once. Each head keeps its own projection, appearance branch and DiPA
    (after the warm start the same DiPA but for the decoder's weights on the appearance
    features). ``forward`` takes the inputs of one :class:`AppearanceNetwork` and returns
    the merged mixture; :meth:`head_outputs` the heads' own.

    Stage 3 trains each head on the one table of cached encodings with seed ``seed + h``,
    exactly as a one-head network trains its own; stage 4 fine-tunes the CNN with all heads
    at once (:class:`HeadsObjective`). Every head starts from the same DiPA, whose weights
    stay frozen but for the decoder's on the appearance features, so mode k of one head is
    mode k of another and the mixtures can be merged mode by mode; the mean mode's gain is
    fitted once, on the merge. Stage 3's seed moves the cue-window NLL by up to 0.2 nats,
    and the merge averages that out (studies/app_net_heads).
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
    to H times, and equal crops compare to their last byte). So the crops are grouped by an
    evenly spaced sample of their bytes, each group checked byte for byte against its first
    member, and only the groups' first members sorted whole; where a check fails the whole
    crops are sorted. Either way the result is that of sorting the whole crops; the grouping
    makes ``app_net`` predict a stride-1 split about twice as fast
    (``perf/bench_app_net.py``)."""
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


class PoseModel(nn.Module):
    """The crop encoder's CNN and pose head: crops -> (U, 40) standardised pose targets."""

    def __init__(self, encoder: CropEncoder) -> None:
        super().__init__()
        self.encoder = encoder

    def forward(self, crops: Tensor) -> Tensor:
        return self.encoder.pose_head(self.encoder.cnn_features(crops))


def heads_of(network: AppearanceNetwork | MergedHeads) -> list[AppearanceNetwork]:
    return list(network.heads) if isinstance(network, MergedHeads) else [network]


class FrozenImages(nn.Module):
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

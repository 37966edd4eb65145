"""The pose targets ``app_net``'s CNN is pretrained on (stage 1), their standardisation,
the mirror image of a pose, the folds of the cross-fitted pose stage, and the batches and
loss of that stage.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from benchmark.protocol import NDArrayI64

#: Pose targets of stage 1 (:func:`pose_targets`) and per-frame channels of the keypoint
#: bottleneck: x, y of 17 joints and three relative offsets, each standardised.
KEYPOINT_CHANNELS = 17 * 2 + 3 * 2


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


class PoseObjective:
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

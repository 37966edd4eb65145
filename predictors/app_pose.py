"""``app_pose``: DiPA with pose keypoints (DESIGN §7; the paper's App-pose).

Per history frame the dataset's 17 COCO keypoints (from its pose backend: the synthetic
world's ``oracle`` or a real estimator) become 51 channels: x − 0.5 and y − 0.5 in crop
coordinates (zero where the score is zero, so an undetected joint carries no position) and
the score. With the viewing geometry (``views=true``, default) four more channels follow
(:func:`predictors.models.appearance.view_features`). Temporal convolutions across the frames,
concatenation with DiPA's trajectory encoding and DiPA's decoder and loss: see
:mod:`predictors.models.appearance`.

The whole split's features are small (N × H × 55 floats), so they are built once per fit
and kept in memory like DiPA's motion features.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from benchmark.protocol import History, NDArrayF32, TrainingSplit
from predictors.models.appearance import (
    AppearanceNetwork,
    AppearancePredictor,
    agent_future,
    require_input,
    resume_key,
)
from predictors.models.backbone import AgentFrames
from predictors.models.modelfile import TimeGrid
from predictors.models.training import TensorBatches, seeded, train_model

NAME = "app_pose"
#: Keypoint channels per frame: x, y and score of 17 joints.
POSE_CHANNELS = 17 * 3
#: Defaults that differ from DiPA's. ``patience`` 10, not 20: in the default world's training
#: no best epoch comes more than 7 epochs after the one before, so DiPA's last 10 epochs of
#: patience change nothing (the learning rate's schedule runs over ``epochs``, so the
#: network is the same).
APP_POSE_DEFAULTS: dict[str, Any] = {"patience": 10}
# Instances per History while the split's features are gathered.
_GATHER_BATCH = 4096


def pose_features(keypoints: NDArrayF32) -> NDArrayF32:
    """(B, H, 51) per-frame network inputs of (B, H, 17, 3) keypoints (x, y in [0, 1] crop
    coordinates, score): centred positions where the score is positive, and the scores."""
    keypoints = np.asarray(keypoints, dtype=np.float32)
    seen = keypoints[..., 2:3] > 0
    xy = np.where(seen, keypoints[..., :2] - 0.5, 0.0)
    features = np.concatenate([xy, keypoints[..., 2:3]], axis=-1)
    return features.reshape(*keypoints.shape[:2], POSE_CHANNELS)


class AppPose(AppearancePredictor):
    """The ``app_pose`` predictor (entry point ``predictors.app_pose:AppPose``).

    Args:
        device: torch device; default CUDA when available, else CPU.
        threads: torch CPU threads (default: torch's own setting, every core unless the
            process limited it; every core trains an epoch faster than one,
            ``perf/bench_epoch_threads.py``; pass 1 when another job shares the machine).
        **options: fields of :class:`predictors.models.backbone.DiPAConfig` (defaults
            changed as in :data:`APP_POSE_DEFAULTS`) and
            :class:`predictors.models.appearance.AppearanceOptions` (e.g. ``views=false``).
    """

    name = NAME
    appearance_input = "keypoints"

    option_defaults = APP_POSE_DEFAULTS

    def build_network(self, grid: TimeGrid) -> AppearanceNetwork:
        return AppearanceNetwork(self.settings, grid, POSE_CHANNELS, self.options)

    def frame_inputs(self, history: History, agent: AgentFrames) -> tuple[Tensor, ...]:
        require_input(history.keypoints, self.name, "keypoints")
        if self.options.views:
            require_input(history.views, self.name, "views")
        return (self._tensor(pose_features(history.keypoints)),
                *self.view_tensor(history, agent))

    def split_tensors(self, split: TrainingSplit) -> tuple[Tensor, ...]:
        """Motion, appearance inputs and agent-frame futures of a whole split."""
        parts: list[tuple[Tensor, ...]] = []
        for history, future in split.batches(_GATHER_BATCH, inputs=self.inputs):
            agent = AgentFrames.of(history.positions, history.timestamps, self.settings)
            target = agent_future(future, agent)
            parts.append((self._tensor(agent.motion), *self.frame_inputs(history, agent),
                          self._tensor(target)))
        return tuple(torch.cat(column) for column in zip(*parts, strict=True))

    def fit(self, train: TrainingSplit, val: TrainingSplit, *, seed: int = 0,
            progress: bool = True, workdir: Path | None = None) -> None:
        """Train on ``train``, stopping early on ``val``; resume from ``workdir``."""
        grid = self._check_splits(train, val)
        with seeded(seed, self.threads):
            train_data, val_data = self.split_tensors(train), self.split_tensors(val)
            network = self.build_network(grid).to(self.device)
            summary = train_model(
                network, self.objective(),
                TensorBatches(*train_data, batch_size=self.settings.batch_size, shuffle=True),
                TensorBatches(*val_data, batch_size=4096, shuffle=False),
                self.settings.train_options(), seed=seed,
                key=resume_key(self, grid, train, val),
                workdir=None if workdir is None else Path(workdir),
                progress=progress, desc=f"train {self.name}",
            )
        self.network, self.grid = network.eval(), grid
        self.record_training(seed, summary)
        self.calibrate(val)

"""``app_net``: DiPA with a per-frame MobileNetV3-Small image encoder (DESIGN §7; the paper's
App-net).

One CNN encodes each history crop on its own (shared weights, no 3-D or video convolutions;
:class:`predictors.models.crops.CropEncoder`). A frame passes on (``image_input``) a learnt
projection of the CNN's 576 features (``features``, the default: it gains more on the
``initiation`` set, studies/app_net_stage3) or the pose head's 40 standardised pose targets
(``keypoints``: a bottleneck that keeps posture and facing but hardly who the person is).
Temporal convolutions across the frames, with the viewing geometry, then join DiPA's
encoding, decoder and loss (:mod:`predictors.models.appearance`).

Training has up to four stages in one ``fit``, each resumable from its own subfolder; each
stage's method says what it trains and why:

1. pose pretraining of the CNN on the dataset's keypoints (:meth:`AppNet._pretrain_pose`);
2. the warm start from the ``dipa`` predictor (:meth:`AppNet._train_trajectory`);
3. the appearance branch on the frozen CNN's cached encodings (:meth:`AppNet._train_frozen`);
4. end-to-end fine-tuning, CNN included (:meth:`AppNet._finetune`).

With ``image_input=features pose_epochs=0`` stage 4 alone teaches the CNN, as the paper
describes, and the dataset needs no keypoints. No augmentation where the forecast is learnt:
a mirrored crop faces the other way in the world, so flipping would teach the wrong
direction; stage 1 may mirror (``pose_mirror``), as a mirrored crop with mirrored keypoints
is a correct pose example.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from benchmark.protocol import History, NDArrayI64, TrainingSplit
from predictors.dipa import NAME as DIPA
from predictors.dipa import DiPA
from predictors.models.appearance import (
    AppearanceNetwork,
    AppearanceOptions,
    AppearancePredictor,
    agent_future,
    require_input,
    resume_key,
    view_features,
    warm_start,
)
from predictors.models.backbone import AgentFrames, ConfigError, MixtureObjective
from predictors.models.crops import (
    ENCODE_CHUNK,
    CropEncoder,
    FrozenImages,
    GroupedCropBatches,
    HeadsObjective,
    MergedHeads,
    PoseModel,
    distinct_crops,
    heads_of,
)
from predictors.models.modelfile import TimeGrid
from predictors.models.pose_targets import (
    CropRowBatches,
    PoseObjective,
    mirror_targets,
    pose_targets,
    standardisation,
    standardise,
    track_folds,
)
from predictors.models.training import (
    TensorBatches,
    TrainingError,
    TrainingSummary,
    seeded,
    train_model,
)

NAME = "app_net"
IMAGE_INPUTS = ("keypoints", "features")
# Instances per History while the split's positions and views are gathered.
_GATHER_BATCH = 4096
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
    K-mode mixture (:class:`MergedHeads`; more need ``warm_start``, which makes mode k of
    every head the same mode; 1, the network of the paper, is the default: four heads beat
    one on val, studies/app_net_heads, but their training does not fit the 15 minutes one
    training is given);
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


class AppNet(AppearancePredictor):
    """The ``app_net`` predictor (entry point ``predictors.app_net:AppNet``).

    Args:
        device: torch device; default CUDA when available, else CPU.
        threads: torch CPU threads (default: torch's own setting, every core unless the
            process limited it; the CNN's convolutions are large enough to use them).
        **options: fields of :class:`predictors.models.backbone.DiPAConfig` (defaults
            changed as in :data:`APP_NET_DEFAULTS`) and :class:`AppNetOptions`.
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
        """One thread for a single instance, whose few crops are too small a batch for a
        second thread to pay (``perf/bench_app_net.py`` measures it); ``threads``
        otherwise."""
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
            heads = heads_of(network)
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
        ``finetune_lr_scale`` (0.6, chosen on val over 0.3: studies/app_net_stage3) of stage
        3's learning rate, as the paper's App-net trains its CNN against the mode loss.

        After a warm start the DiPA part keeps stage 3's ``trajectory_lr_scale`` (frozen by
        default). As in stage 3 the moving average is what is validated and the starting
        weights are kept unless an epoch beats them on val, and the CNN's BatchNorm
        statistics stay stage 1's (:attr:`CropEncoder.hold_batch_norm`): without these, one
        epoch at the full rate undoes most of stage 3's gain on val, and with the statistics
        following stage 4's batches no epoch beats stage 3 even at a tenth of the rate
        (studies/app_net_stage3). Several heads train together (:class:`HeadsObjective`)."""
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
        """Stage 1: the CNN and a linear pose head regress each distinct training crop's
        standardised pose targets (:func:`pose_targets`), squared error where seen,
        validated on the val split's crops.

        No ImageNet weights can be loaded offline, and the mode loss alone is too weak a
        signal to learn a body from scratch in a CPU budget (without this stage ``app_net``
        only matches DiPA); pose supervision teaches the CNN where the joints are in a few
        epochs. At test time ``app_net`` still sees only the crops.

        With the keypoint bottleneck the stage is cross-fitted over ``pose_folds`` folds of
        the training pedestrians (by track): estimator f trains on the other folds' crops
        and encodes fold f's for stage 3, and the network keeps estimator 1 for val and test
        crops. An estimator's poses of its own training crops are better than of new ones
        (standardised error 0.22 against 0.40 on val), so without cross-fitting stage 3
        learns to trust them too much and its test forecasts are overconfident (NLL worse
        than DiPA's). The folds cost no extra steps: each trains on a fold's share.

        Returns the distinct train crop rows and, per row, the fold whose estimator did not
        see it (its index into the returned estimators; estimator 0 is the network's own)."""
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
                PoseModel(own), PoseObjective(),
                CropRowBatches(rows[keep], targets[keep], crops, size, shuffle=True,
                               device=self.device,
                               mirrored=None if mirrored is None else mirrored[keep]),
                CropRowBatches(val_rows, val_targets, val.crop_table()[1], ENCODE_CHUNK,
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
        copied in by :func:`predictors.models.appearance.warm_start`, so ``app_net − dipa``
        measures the appearance branch rather than the spread between two DiPA trainings.

        Without the warm start the appearance branch overfits the few hundred training
        pedestrians (clothing and build identify them) before the trajectory part has
        converged, and early stopping returns modes worse than DiPA's on every set."""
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
        for head in heads_of(network):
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
                for start in range(0, len(picked), ENCODE_CHUNK):
                    crops = torch.from_numpy(np.take(
                        train.crops, picked[start : start + ENCODE_CHUNK], axis=0))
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
        the CNN and its pose head, with DiPA's loss and ``epochs``, on the table of
        :meth:`_encode_crops` (as cheap per epoch as ``app_pose``).

        After a warm start the likelihood term is at full weight from the first epoch, the
        rest learns at ``appearance_lr_scale`` of ``learning_rate``, the warm-started weights
        are kept unless an epoch beats them on val, and the DiPA part learns at
        ``trajectory_lr_scale`` (0: only the decoder's weights on the appearance features
        learn, so the branch can add to DiPA's forecast but not unlearn it; at 0.1 stage 3
        reshapes DiPA's short-horizon mixture and its NLL on the full test set at 1 s is
        worse than ``dipa``'s by about twice ``dipa``'s own interval). What is validated,
        kept and returned is a moving average of the weights (``appearance_average``):
        stage 3 overfits the training pedestrians within a few epochs, and without the
        average which early epoch wins on val decides much of the result
        (studies/app_net_stage3)."""
        rows, table, projected = encoded
        model = FrozenImages(head, table, projected)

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

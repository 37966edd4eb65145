"""What the appearance predictors (``app_pose``, ``app_net``) share: options, the viewing
geometry features, the network that joins per-frame appearance to DiPA, and the predictor
skeleton (fit, predict, save, load).

Architecture (DESIGN §7; the paper's App-net/App-pose): per history frame an appearance
vector (pose keypoints, or a CNN encoding of the crop) and, by default, the frame's viewing
geometry; temporal convolutions across the H frames (:class:`TrajectoryEncoder`, the same
block DiPA uses for positions) flatten them into ``appearance_features`` values, which are
concatenated with DiPA's trajectory encoding and decoded by DiPA's mixture decoder. Training
is DiPA's: the same loss (:class:`predictors.models.backbone.MixtureObjective`) and loop.

Viewing geometry (``views=true``, the default): a crop shows which way a person faces in the
image; the camera's bearing turns that into a world direction. Each frame gets four
channels, all in the instance's agent frame (so they rotate with the trajectory input):
cos and sin of the bearing of the camera's ray through the crop centre, and the camera's
position relative to the pedestrian at t0 divided by :data:`VIEW_DISTANCE_SCALE_M`.
``views=false`` drops them (and the ``views`` input), so their effect can be measured.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from benchmark.protocol import Forecast, History, NDArrayF64, TrainingSplit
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
from predictors.models.layers import MixtureOutput, TrajectoryEncoder
from predictors.models.mean_gain import with_gain
from predictors.models.modelfile import CheckpointedModel, TimeGrid
from predictors.models.training import TrainingError, torch_threads

#: Camera positions are given to the network in units of this many metres.
VIEW_DISTANCE_SCALE_M = 20.0
#: Channels of :func:`view_features`.
VIEW_CHANNELS = 4
CHECKPOINT_FORMAT = 1


@dataclass(frozen=True)
class AppearanceOptions:
    """The options an appearance predictor adds to :class:`DiPAConfig`.

    ``views``: use the viewing geometry (see the module docstring). ``appearance_dropout``:
    in training, each per-frame appearance value (not the geometry) is zeroed with this
    probability (and the rest scaled up), so the network cannot lean on any one of them.
    The appearance branch:
    ``appearance_layers`` temporal convolutions of ``appearance_channels`` channels (kernel 3)
    over the H frames, flattened into ``appearance_features`` values.
    """

    views: bool = True
    appearance_dropout: float = 0.0
    appearance_channels: int = 64
    appearance_layers: int = 2
    appearance_features: int = 64


def split_options(options: Mapping[str, Any], extra: type, predictor: str
                  ) -> tuple[DiPAConfig, Any]:
    """(DiPA config, ``extra`` dataclass) from one option mapping; unknown names and bad
    values raise :class:`ConfigError` naming them."""
    dipa_names = {f.name for f in fields(DiPAConfig)}
    extra_fields = {f.name: f for f in fields(extra)}
    unknown = sorted(set(options) - dipa_names - set(extra_fields))
    if unknown:
        raise ConfigError(f"predictor {predictor!r} has no option {', '.join(unknown)}; its "
                          f"options are {', '.join([*extra_fields, *sorted(dipa_names)])}")
    dipa = DiPAConfig.from_options({k: v for k, v in options.items() if k in dipa_names},
                                   predictor)
    values = {}
    for name, value in options.items():
        if name in extra_fields:
            values[name] = _coerce_any(predictor, name, value, extra_fields[name].type)
    own = extra(**values)
    for name, field in extra_fields.items():
        value = getattr(own, name)
        # Counts of epochs may be 0 (a stage left out); sizes must be positive.
        lowest = 0 if name.endswith("_epochs") else 1
        if field.type in ("int", "int | None") and value is not None and value < lowest:
            raise ConfigError(f"predictor {predictor!r}: option {name}={value!r} must be at "
                              f"least {lowest}")
    return dipa, own


def _coerce_any(predictor: str, name: str, value: Any, kind: str) -> Any:
    if kind in ("str", "str | None"):
        if value is None or isinstance(value, str):
            return value
        raise ConfigError(f"predictor {predictor!r}: option {name} needs a string")
    if kind.endswith(" | None"):  # an optional number: None (or "none") keeps the default
        if value is None or (isinstance(value, str) and value.lower() == "none"):
            return None
        kind = kind.removesuffix(" | None")
    return coerce_option(predictor, name, value, kind)


def view_features(views: NDArrayF64, agent: AgentFrames) -> NDArrayF64:
    """(B, H, 4) per-frame viewing geometry in each agent frame: cos and sin of the ray's
    bearing, and the camera's x, y relative to the t0 position / VIEW_DISTANCE_SCALE_M.

    Args:
        views: (B, H, 3) camera x, y (world m) and world bearing (rad) per frame.
        agent: the instances' agent frames.
    """
    theta = np.arctan2(agent.rotation[:, 1, 0], agent.rotation[:, 0, 0])
    relative = views[..., 2] - theta[:, None]
    camera = frames.to_agent(np.asarray(views[..., :2], dtype=np.float64), agent.origin,
                             agent.rotation) / VIEW_DISTANCE_SCALE_M
    return np.concatenate([np.cos(relative)[..., None], np.sin(relative)[..., None], camera],
                          axis=-1)


class AppearanceNetwork(nn.Module):
    """DiPA with a per-frame appearance branch.

    Args:
        dipa: DiPA's sizes.
        grid: the time grid.
        frame_channels: channels of the per-frame appearance input (after any image encoder).
        options: the appearance branch's sizes.
        frame_encoder: turns the raw per-frame inputs into (B, H, frame_channels) features
            (None: the inputs already are those features).
    """

    def __init__(self, dipa: DiPAConfig, grid: TimeGrid, frame_channels: int,
                 options: AppearanceOptions, frame_encoder: nn.Module | None = None) -> None:
        super().__init__()
        channels = frame_channels + (VIEW_CHANNELS if options.views else 0)
        self.frame_encoder = frame_encoder
        # Identity at 0: no random numbers are drawn, so torch's RNG stream, and with it the
        # training, is that of the network without dropout.
        self.dropout = nn.Dropout(options.appearance_dropout) if options.appearance_dropout \
            else nn.Identity()
        self.appearance = TrajectoryEncoder(grid.history_steps, channels,
                                            options.appearance_channels,
                                            options.appearance_layers,
                                            options.appearance_features)
        self.dipa = DiPANetwork(dipa, grid, extra_features=options.appearance_features)
        #: Learning-rate scale of the DiPA part while training (see :meth:`optimizer_groups`).
        self.dipa_lr_scale = 1.0
        self.dipa.decoder.trunk[0].weight.register_hook(self._hold_trajectory_columns)

    def optimizer_groups(self) -> list[dict]:
        """Parameter groups for the optimiser: the DiPA part at ``dipa_lr_scale`` of the
        learning rate, the appearance branch (and any frame encoder) at the full rate.

        At ``dipa_lr_scale`` 0 DiPA is frozen but for the decoder's weights on the
        appearance features (the columns :func:`warm_start` leaves at zero), which learn
        with the appearance branch: they share one tensor with the decoder's weights on
        the trajectory features, whose gradient is then held at zero, so Adam's step on
        them is exactly zero too."""
        dipa = list(self.dipa.parameters())
        own = {id(p) for p in dipa}
        rest = [p for p in self.parameters() if id(p) not in own]
        if self.dipa_lr_scale == 0.0:
            return [{"params": [*rest, self.dipa.decoder.trunk[0].weight], "lr_scale": 1.0}]
        return [{"params": dipa, "lr_scale": self.dipa_lr_scale},
                {"params": rest, "lr_scale": 1.0}]

    def _hold_trajectory_columns(self, grad: Tensor) -> Tensor:
        if self.dipa_lr_scale != 0.0:
            return grad
        held = grad.clone()
        held[:, : self.dipa.encoder.out_features] = 0.0
        return held

    def forward(self, motion: Tensor, *appearance: Tensor) -> MixtureOutput:
        """Mixture in the agent frame from (B, H, 4) motion features and the appearance
        inputs: the frame encoder's inputs, then (B, H, 4) view features when used."""
        if self.frame_encoder is None:
            per_frame = appearance[0]
            rest = appearance[1:]
        else:
            per_frame, rest = self.frame_encoder(*appearance)
        return self.decode(motion, per_frame, *rest)

    def decode(self, motion: Tensor, per_frame: Tensor, *views: Tensor) -> MixtureOutput:
        """The mixture from motion, (B, H, C) per-frame appearance and optional views."""
        per_frame = self.dropout(per_frame)
        if views:
            per_frame = torch.cat([per_frame, views[0]], dim=-1)
        return self.dipa(motion, self.appearance(per_frame))


class AppearancePredictor(CheckpointedModel):
    """Fit, predict and checkpoints of an appearance predictor; subclasses say which inputs
    they read and how per-frame features are made (:meth:`frame_inputs`)."""

    name = "appearance"
    #: The appearance input besides positions and views.
    appearance_input = ""
    #: Dataclass of the predictor's own options.
    options_type: type = AppearanceOptions
    #: DiPA options whose defaults the predictor changes (given options override them).
    option_defaults: dict[str, Any] = {}
    checkpoint_format = CHECKPOINT_FORMAT

    def __init__(self, *, device: str | None = None, threads: int | None = None,
                 **options: Any) -> None:
        """``threads``: torch CPU threads (default: torch's setting when the predictor is
        made, which is every core unless the process limited it, as a worker of a pool that
        runs one job per core does: taking every core there oversubscribes them)."""
        options = {**self.option_defaults, **options}
        threads = threads or torch.get_num_threads()
        self.settings, self.options = split_options(options, self.options_type, self.name)
        self.config: dict[str, Any] = {**asdict(self.settings), **asdict(self.options)}
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        self.threads = coerce_option(self.name, "threads", threads, "int")
        if self.threads < 1:
            raise ConfigError(f"predictor {self.name!r}: threads must be at least 1")
        if not 0.0 <= self.options.appearance_dropout < 1.0:
            raise ConfigError(f"predictor {self.name!r}: option appearance_dropout="
                              f"{self.options.appearance_dropout!r} must be in [0, 1)")
        wanted = {"positions", self.appearance_input}
        if self.options.views:
            wanted.add("views")
        self.inputs = frozenset(wanted)
        self.network: AppearanceNetwork | None = None
        self.grid: TimeGrid | None = None
        self.training: dict[str, Any] = {}

    # --- what subclasses provide ----------------------------------------------------------
    def build_network(self, grid: TimeGrid) -> AppearanceNetwork:
        raise NotImplementedError

    def frame_inputs(self, history: History, agent: AgentFrames) -> tuple[Tensor, ...]:
        """The appearance inputs of the network (after motion) for one batch."""
        raise NotImplementedError

    # --- shared pieces --------------------------------------------------------------------
    def view_tensor(self, history: History, agent: AgentFrames) -> tuple[Tensor, ...]:
        if not self.options.views:
            return ()
        return (self._tensor(view_features(history.views, agent)),)

    def _tensor(self, array: np.ndarray) -> Tensor:
        return torch.as_tensor(np.asarray(array, dtype=np.float32), device=self.device)

    def _check_splits(self, train: TrainingSplit, val: TrainingSplit) -> TimeGrid:
        return check_splits(self.name, train, val)  # the rules DiPA trains by

    def objective(self) -> MixtureObjective:
        return MixtureObjective(self.settings.schedule())

    def predict(self, history: History) -> Forecast:
        """K-mode Gaussian-mixture forecast of every instance in ``history``."""
        network, grid = self._require_trained()
        grid.check(history, self.name)
        agent = AgentFrames.of(history.positions, history.timestamps, self.settings)
        with torch_threads(self.predict_threads(history)), torch.inference_mode():
            output = network(self._tensor(agent.motion), *self.frame_inputs(history, agent))
        return with_gain(agent.forecast(output), history, self.mean_gain)

    def predict_threads(self, history: History) -> int:
        """Torch threads for predicting ``history`` (``threads`` unless a subclass says)."""
        return self.threads

    def record_training(self, seed: int, summary: Any) -> None:
        self.training = {"seed": seed, "epochs_run": summary.epochs_run,
                         "best_epoch": summary.best_epoch + 1,
                         "best_val_loss": summary.best_value}


def warm_start(network: AppearanceNetwork, trajectory: DiPANetwork) -> None:
    """Give ``network`` a trained DiPA's weights so that it starts as that DiPA: every DiPA
    weight is copied, and the decoder's weights on the appearance features start at zero
    (the appearance branch then adds to DiPA's forecast only what training teaches it)."""
    own = network.dipa.state_dict()
    for name, value in trajectory.state_dict().items():
        if own[name].shape == value.shape:
            own[name] = value.clone()
        else:  # the decoder's first layer: trajectory columns first, then appearance
            widened = torch.zeros_like(own[name])
            widened[:, : value.shape[1]] = value
            own[name] = widened
    network.dipa.load_state_dict(own)


def require_input(history_value: object, predictor: str, name: str) -> None:
    if history_value is None:
        raise TrainingError(f"predictor {predictor!r} needs {name!r} in the history; the "
                            "harness loads it when the dataset has it")


def split_digest(*splits: TrainingSplit) -> str:
    """SHA-256 of the splits' positions and crop rows: ties a resume state to the data."""
    digest = hashlib.sha256()
    for split in splits:
        for array in (split.history, split.future, split.crop_index):
            digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def agent_future(future: np.ndarray, agent: AgentFrames) -> np.ndarray:
    """(B, T, 2) world futures in each instance's agent frame."""
    return frames.to_agent(np.asarray(future, dtype=np.float64), agent.origin, agent.rotation)


def resume_key(predictor: AppearancePredictor, grid: TimeGrid, *splits: TrainingSplit
               ) -> dict[str, Any]:
    """The key a training's resume state is stored under: the predictor's name and options,
    the time grid and the digest of the splits' data (:func:`split_digest`)."""
    return {"predictor": predictor.name, "config": predictor.config, "grid": grid.to_json(),
            "data": split_digest(*splits)}

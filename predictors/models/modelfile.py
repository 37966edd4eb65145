"""Checkpoint folders of learned predictors: ``model.pt`` (a state_dict) and
``config.json``, and the time grid a model was trained on.

Weights are read with ``torch.load(..., weights_only=True)``, so a checkpoint can hold
tensors only, never code.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from benchmark.protocol import History, NDArrayF64, PredictorError
from predictors.models.mean_gain import GAIN_RANGE, fit_gain
from predictors.models.training import atomic_json_save, atomic_torch_save

MODEL_FILE = "model.pt"
CONFIG_FILE = "config.json"
# Timestamps are compared with this tolerance, seconds (they come from rate arithmetic).
_TIME_TOLERANCE_S = 1e-6


class CheckpointError(PredictorError):
    """A checkpoint folder is missing files, unreadable, or made for another config."""


class HistoryMismatchError(PredictorError, ValueError):
    """A History does not have the time grid the predictor was trained on."""


@dataclass(frozen=True)
class TimeGrid:
    """History and future timestamps a model was trained on.

    Attributes:
        timestamps: (H,) history seconds relative to t0.
        future_timestamps: (T,) future seconds after t0.
    """

    timestamps: NDArrayF64
    future_timestamps: NDArrayF64

    @classmethod
    def of(cls, split: Any) -> TimeGrid:
        """The grid of a TrainingSplit (or anything with the two timestamp arrays)."""
        return cls(np.asarray(split.timestamps, dtype=np.float64),
                   np.asarray(split.future_timestamps, dtype=np.float64))

    @classmethod
    def from_json(cls, payload: Mapping[str, Any]) -> TimeGrid:
        return cls(np.asarray(payload["timestamps"], dtype=np.float64),
                   np.asarray(payload["future_timestamps"], dtype=np.float64))

    def to_json(self) -> dict[str, list[float]]:
        return {"timestamps": self.timestamps.tolist(),
                "future_timestamps": self.future_timestamps.tolist()}

    @property
    def history_steps(self) -> int:
        return len(self.timestamps)

    @property
    def future_steps(self) -> int:
        return len(self.future_timestamps)

    def matches(self, other: TimeGrid) -> bool:
        return (self.timestamps.shape == other.timestamps.shape
                and self.future_timestamps.shape == other.future_timestamps.shape
                and np.allclose(self.timestamps, other.timestamps, atol=_TIME_TOLERANCE_S)
                and np.allclose(self.future_timestamps, other.future_timestamps,
                                atol=_TIME_TOLERANCE_S))

    def check(self, history: History, predictor: str) -> None:
        """Raise :class:`HistoryMismatchError` unless ``history`` is on this grid."""
        given = TimeGrid(np.asarray(history.timestamps, dtype=np.float64),
                         np.asarray(history.future_timestamps, dtype=np.float64))
        shape = tuple(history.positions.shape)
        if shape[1:] == (self.history_steps, 2) and self.matches(given):
            return
        raise HistoryMismatchError(
            f"predictor {predictor!r} was trained on {self.history_steps} history steps and "
            f"{self.future_steps} future steps at {_describe(self)}, got positions of shape "
            f"{shape} and {given.future_steps} future steps at {_describe(given)}; "
            "train it on this dataset"
        )


def _describe(grid: TimeGrid) -> str:
    times = grid.timestamps
    step = float(times[-1] - times[-2]) if len(times) > 1 else float("nan")
    future = grid.future_timestamps
    last = float(future[-1]) if len(future) else float("nan")
    return f"{step:g} s steps up to {last:g} s ahead"


def save_checkpoint(directory: Path, model: nn.Module, config: Mapping[str, Any]) -> None:
    """Write ``model.pt`` (the state_dict, on the CPU) and ``config.json`` into
    ``directory``, each through a temporary file and a rename."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    state = {name: value.detach().cpu() for name, value in model.state_dict().items()}
    atomic_torch_save(state, directory / MODEL_FILE)
    atomic_json_save(dict(config), directory / CONFIG_FILE)


def saved_config(directory: Path) -> dict[str, Any]:
    """The ``config.json`` payload of a checkpoint folder (predictor, format, options under
    ``"config"``, grid, training, calibration), without reading the weights."""
    config_path = Path(directory) / CONFIG_FILE
    if not config_path.is_file():
        raise CheckpointError(f"{config_path} is missing; train the predictor again")
    try:
        config = json.loads(config_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{config_path}: not valid JSON ({exc}); train again") from None
    if not isinstance(config, dict):
        raise CheckpointError(f"{directory}: not a pedbench checkpoint; train again")
    return config


def load_checkpoint(directory: Path) -> tuple[dict[str, Tensor], dict[str, Any]]:
    """(state_dict, config) read from a folder written by :func:`save_checkpoint`; the
    weights are loaded with ``weights_only=True``, on the CPU."""
    directory = Path(directory)
    model_path = directory / MODEL_FILE
    config = saved_config(directory)
    if not model_path.is_file():
        raise CheckpointError(f"{model_path} is missing; train the predictor again")
    try:
        state = torch.load(model_path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for a damaged file
        raise CheckpointError(f"{model_path}: unreadable ({exc}); train again") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"{directory}: not a pedbench checkpoint; train again")
    return state, config


def config_differences(saved: Mapping[str, Any], wanted: Mapping[str, Any]) -> list[str]:
    """'key: saved -> wanted' for every config entry that differs or is only on one side."""
    return [f"{key}: {saved.get(key, '(absent)')!r} -> {wanted.get(key, '(absent)')!r}"
            for key in sorted(set(saved) | set(wanted))
            if key not in saved or key not in wanted or saved[key] != wanted[key]]


class CheckpointedModel:
    """``save``/``load`` of a learned predictor whose weights are one ``nn.Module``.

    The class provides ``name``, ``checkpoint_format``, ``config`` (its effective options),
    ``device``, ``network``, ``grid``, ``training`` and ``build_network(grid)``; a checkpoint
    is read back only by the same predictor, format and config.
    """

    name: str
    checkpoint_format: int = 1
    config: dict[str, Any]
    device: Any
    network: nn.Module | None
    grid: TimeGrid | None
    training: dict[str, Any]
    #: Gain of the mean mode's correction to constant velocity, fitted on val after
    #: training (:mod:`predictors.models.mean_gain`); 1 keeps the network's forecast.
    mean_gain: float = 1.0

    def build_network(self, grid: TimeGrid) -> nn.Module:
        raise NotImplementedError

    @property
    def parameter_count(self) -> int | None:
        """Learned parameters of the network (None before ``fit`` or ``load``); a
        submission's provenance states it."""
        if self.network is None:
            return None
        return sum(p.numel() for p in self.network.parameters())

    def _require_trained(self) -> tuple[nn.Module, TimeGrid]:
        if self.network is None or self.grid is None:
            raise CheckpointError(f"predictor {self.name!r} has no weights yet; call fit() or "
                                  "load() first (pedbench train does this)")
        return self.network, self.grid

    def save(self, directory: Path) -> None:
        """Write ``model.pt`` (state_dict) and ``config.json`` into ``directory``."""
        network, grid = self._require_trained()
        save_checkpoint(Path(directory), network, {
            "predictor": self.name, "format": self.checkpoint_format, "config": self.config,
            "grid": grid.to_json(), "training": self.training,
            "calibration": {"mean_gain": self.mean_gain},
        })

    def load(self, directory: Path) -> None:
        """Read a checkpoint written by :meth:`save` with the same :attr:`config`."""
        state, payload = load_checkpoint(Path(directory))
        fmt = self.checkpoint_format
        if payload.get("predictor") != self.name or payload.get("format") != fmt:
            raise CheckpointError(f"{directory} holds no {self.name!r} checkpoint of format "
                                  f"{fmt}; train the predictor again")
        differences = config_differences(payload.get("config", {}), self.config)
        if differences:
            raise CheckpointError(f"{directory} was trained with another config "
                                  f"({'; '.join(differences)}); train again with this config")
        grid = TimeGrid.from_json(payload["grid"])
        network = self.build_network(grid)
        try:
            network.load_state_dict(state)
        except RuntimeError as exc:
            raise CheckpointError(f"{directory}: weights do not fit the network ({exc}); "
                                  "train again") from None
        self.network, self.grid = network.to(self.device).eval(), grid
        self.training = dict(payload.get("training", {}))
        gain = payload.get("calibration", {}).get("mean_gain", 1.0)
        if not isinstance(gain, int | float) or not GAIN_RANGE[0] <= gain <= GAIN_RANGE[1]:
            raise CheckpointError(f"{directory}: calibration.mean_gain {gain!r} is not a number "
                                  f"in {list(GAIN_RANGE)}; train again")
        self.mean_gain = float(gain)

    def calibrate(self, val: Any) -> None:
        """Fit :attr:`mean_gain` on ``val`` when the config asks for it and there is a mean
        mode (``mean_weight`` > 0); otherwise keep 1."""
        self.mean_gain = 1.0
        settings = getattr(self, "settings", None)
        if settings is None or not settings.calibrate_mean_mode or settings.mean_weight <= 0:
            return
        self.mean_gain = fit_gain(self.predict, val, frozenset(self.inputs))
        self.training["mean_gain"] = self.mean_gain

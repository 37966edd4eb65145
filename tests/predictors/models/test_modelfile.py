"""Checkpoint folders: state_dict + config JSON, safe loading, time-grid checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from benchmark.protocol import History
from predictors.models.modelfile import (
    CONFIG_FILE,
    MODEL_FILE,
    CheckpointError,
    HistoryMismatchError,
    TimeGrid,
    config_differences,
    load_checkpoint,
    save_checkpoint,
)

GRID = TimeGrid(np.arange(-9, 1) * 0.1, np.arange(1, 31) * 0.1)


def test_round_trip_keeps_weights_and_config(tmp_path: Path) -> None:
    model = nn.Linear(3, 2)
    save_checkpoint(tmp_path, model, {"predictor": "toy", "grid": GRID.to_json()})
    state, config = load_checkpoint(tmp_path)
    assert config["predictor"] == "toy"
    assert TimeGrid.from_json(config["grid"]).matches(GRID)
    for name, value in model.state_dict().items():
        assert torch.equal(state[name], value)
    assert sorted(p.name for p in tmp_path.iterdir()) == [CONFIG_FILE, MODEL_FILE]


@pytest.mark.parametrize("damage", ["missing-model", "missing-config", "bad-json", "bad-model"])
def test_damaged_checkpoints_name_the_file(tmp_path: Path, damage: str) -> None:
    save_checkpoint(tmp_path, nn.Linear(1, 1), {"predictor": "toy"})
    target = tmp_path / (CONFIG_FILE if "config" in damage or "json" in damage else MODEL_FILE)
    if damage.startswith("missing"):
        target.unlink()
    else:
        target.write_bytes(b"\x00garbage")
    with pytest.raises(CheckpointError, match=target.name):
        load_checkpoint(tmp_path)


class _NotATensor:
    pass


def test_weights_are_loaded_without_unpickling_code(tmp_path: Path) -> None:
    save_checkpoint(tmp_path, nn.Linear(1, 1), {"predictor": "toy"})
    torch.save({"weight": _NotATensor()}, tmp_path / MODEL_FILE)
    with pytest.raises(CheckpointError, match="unreadable"):
        load_checkpoint(tmp_path)


def test_config_differences_list_changed_and_one_sided_keys() -> None:
    assert config_differences({"a": 1, "b": 2}, {"a": 1, "b": 2}) == []
    assert config_differences({"a": 1, "b": 2}, {"a": 3, "c": 4}) == [
        "a: 1 -> 3", "b: 2 -> '(absent)'", "c: '(absent)' -> 4"]


def _history(steps: int, dt: float, future: int = 30) -> History:
    times = (np.arange(steps) - steps + 1) * dt
    return History(np.zeros((2, steps, 2)), times, np.arange(1, future + 1) * dt, None, None,
                   np.arange(2))


def test_time_grid_accepts_its_own_history_and_names_a_mismatch() -> None:
    GRID.check(_history(10, 0.1), "dipa")
    with pytest.raises(HistoryMismatchError, match=r"10 history steps and 30 future steps at "
                                                   r"0\.1 s steps.*shape \(2, 8, 2\)"):
        GRID.check(_history(8, 0.4, future=12), "dipa")
    with pytest.raises(HistoryMismatchError, match="0.2 s steps"):
        GRID.check(_history(10, 0.2), "dipa")

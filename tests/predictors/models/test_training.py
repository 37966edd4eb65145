"""The shared training loop on a toy regression: convergence, early stopping, logs,
bit-identical resume, refusal to reuse foreign state, and divergence handling."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from predictors.models.training import (
    LOG_FILE,
    RESUME_FILE,
    TensorBatches,
    TrainingError,
    TrainOptions,
    epoch_seed,
    seeded,
    train_model,
)

TRUE_WEIGHTS = torch.tensor([[2.0, -1.0, 0.5]])


def _data(rows: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    x = torch.randn(rows, 3, generator=generator)
    return x, x @ TRUE_WEIGHTS.T + 0.01 * torch.randn(rows, 1, generator=generator)


class Regression:
    """Mean squared error; validation reports it as ``loss`` plus the weight error."""

    def loss(self, model: nn.Module, batch, epoch: int) -> torch.Tensor:
        x, y = batch
        return (model(x) - y).square().mean()

    def validate(self, model: nn.Module, batches) -> dict[str, float]:
        errors = [(model(x) - y).square().mean().item() for x, y in batches]
        distance = (model.weight - TRUE_WEIGHTS).norm().item()
        return {"loss": float(np.mean(errors)), "weight_error": distance}


def _options(**changes) -> TrainOptions:
    values = {"epochs": 6, "learning_rate": 0.1, "patience": 100, "min_delta": 1e-4,
              "grad_clip_norm": 5.0, "weight_decay": 0.0, "final_lr_fraction": 0.05}
    return TrainOptions(**{**values, **changes})


def _train(workdir: Path | None, *, seed: int = 0, epochs: int = 6, objective=None,
           on_epoch_end=None, learning_rate: float = 0.1, patience: int = 100,
           average_decay: float = 0.0):
    with seeded(seed, threads=1):
        model = nn.Linear(3, 1, bias=False)
        train = TensorBatches(*_data(256, 1), batch_size=32, shuffle=True)
        val = TensorBatches(*_data(64, 2), batch_size=64, shuffle=False)
        options = _options(epochs=epochs, learning_rate=learning_rate, patience=patience)
        summary = train_model(model, objective or Regression(), train, val, options, seed=seed,
                              key={"toy": 1}, workdir=workdir, on_epoch_end=on_epoch_end,
                              average_decay=average_decay)
    return model, summary


def test_converges_and_keeps_the_best_epoch(tmp_path: Path) -> None:
    model, summary = _train(tmp_path, epochs=8, learning_rate=0.3)
    assert (model.weight - TRUE_WEIGHTS).norm().item() < 0.05
    assert summary.epochs_run == 8 and not summary.stopped_early
    rows = list(csv.DictReader((tmp_path / LOG_FILE).open()))
    assert [int(r["epoch"]) for r in rows] == list(range(1, 9))
    assert set(rows[0]) == {"epoch", "lr", "train_loss", "val_loss", "val_weight_error", "best"}
    losses = [float(r["val_loss"]) for r in rows]
    assert summary.best_epoch == int(np.argmin(losses))
    assert summary.best_value == pytest.approx(min(losses))
    assert losses[-1] < 0.01 * losses[0]


def test_same_seed_same_weights_other_seed_other_weights() -> None:
    a, _ = _train(None, seed=3)
    b, _ = _train(None, seed=3)
    c, _ = _train(None, seed=4)
    assert torch.equal(a.weight, b.weight)
    assert not torch.equal(a.weight, c.weight)


class _Interrupt(Exception):
    pass


def _interrupt_after(epoch: int):
    def hook(done: int, row) -> None:
        if done == epoch:
            raise _Interrupt

    return hook


def test_resume_after_an_interruption_gives_identical_weights(tmp_path: Path) -> None:
    reference, _ = _train(None, epochs=7)
    with pytest.raises(_Interrupt):
        _train(tmp_path, epochs=7, on_epoch_end=_interrupt_after(2))
    assert len(list(csv.DictReader((tmp_path / LOG_FILE).open()))) == 3
    resumed, summary = _train(tmp_path, epochs=7)
    assert summary.resumed_from_epoch == 3 and summary.epochs_run == 7
    assert torch.equal(resumed.weight, reference.weight)
    assert len(list(csv.DictReader((tmp_path / LOG_FILE).open()))) == 7
    # A finished run resumes to the same result without training again.
    again, summary = _train(tmp_path, epochs=7)
    assert summary.resumed_from_epoch == 7 and torch.equal(again.weight, reference.weight)


def test_the_weight_average_is_validated_kept_and_resumed(tmp_path: Path) -> None:
    """With average_decay the loop returns the moving average of the weights after each
    step (recomputed here from the raw weights), not the raw weights; an interrupted run
    resumes to the same average; and a run without it is untouched."""
    decay, steps = 0.9, []

    class Recording(Regression):
        def loss(self, model, batch, epoch):
            steps.append(model.weight.detach().clone())  # weights before this step
            return super().loss(model, batch, epoch)

    averaged, _ = _train(None, epochs=1, objective=Recording(), average_decay=decay)
    raw, _ = _train(None, epochs=1)
    after = [*steps[1:], raw.weight.detach()]  # the weights after each step
    expected = after[0].clone()
    for weights in after[1:]:
        expected = decay * expected + (1 - decay) * weights
    torch.testing.assert_close(averaged.weight, expected)
    assert not torch.allclose(averaged.weight, raw.weight)

    reference, _ = _train(None, epochs=4, average_decay=decay)
    with pytest.raises(_Interrupt):
        _train(tmp_path, epochs=4, average_decay=decay, on_epoch_end=_interrupt_after(1))
    resumed, summary = _train(tmp_path, epochs=4, average_decay=decay)
    assert summary.resumed_from_epoch == 2
    assert torch.equal(resumed.weight, reference.weight)
    with pytest.raises(ValueError, match="average_decay"):
        _train(None, average_decay=1.0)


def test_a_resume_state_of_another_run_is_not_reused(tmp_path: Path) -> None:
    with pytest.raises(_Interrupt):
        _train(tmp_path, seed=0, on_epoch_end=_interrupt_after(1))
    fresh, summary = _train(tmp_path, seed=5)
    assert summary.resumed_from_epoch == 0
    assert torch.equal(fresh.weight, _train(None, seed=5)[0].weight)


class Plateau(Regression):
    """Validation loss improves for three epochs, then stays flat."""

    def __init__(self) -> None:
        self.calls = 0

    def validate(self, model: nn.Module, batches) -> dict[str, float]:
        self.calls += 1
        return {"loss": max(4.0 - self.calls, 1.0)}


def test_early_stopping_waits_patience_epochs() -> None:
    objective = Plateau()
    _, summary = _train(None, epochs=50, objective=objective, patience=4)
    # Epochs 1-3 improve (best at index 2); 4 more without improvement, then stop.
    assert summary.best_epoch == 2 and summary.epochs_run == 7 and summary.stopped_early


class ExplodesAt(Regression):
    """A NaN loss from the given epoch (0-based) on."""

    def __init__(self, epoch: int) -> None:
        self.bad_epoch = epoch

    def loss(self, model: nn.Module, batch, epoch: int) -> torch.Tensor:
        loss = super().loss(model, batch, epoch)
        return loss * math.nan if epoch >= self.bad_epoch else loss


def test_a_nan_loss_stops_with_a_clear_error_and_keeps_the_last_good_state(
    tmp_path: Path,
) -> None:
    with pytest.raises(TrainingError, match=r"loss is nan at epoch 3, batch 1.*after epoch 2.*"
                                            r"lower learning_rate"):
        _train(tmp_path, objective=ExplodesAt(2))
    state = torch.load(tmp_path / RESUME_FILE, weights_only=True)
    assert state["epoch"] == 2
    assert all(torch.isfinite(v).all() for v in state["model"].values())


def test_a_diverging_learning_rate_is_caught() -> None:
    with pytest.raises(TrainingError, match="diverged"):
        _train(None, learning_rate=1e30, epochs=3)


def test_tensor_batches_cover_every_row_once_in_a_seeded_order() -> None:
    x = torch.arange(10)
    source = TensorBatches(x, batch_size=4, shuffle=True)
    first = torch.cat([b[0] for b in source(7)])
    assert sorted(first.tolist()) == list(range(10)) and len(source) == 3
    assert torch.equal(first, torch.cat([b[0] for b in source(7)]))
    assert not torch.equal(first, torch.cat([b[0] for b in source(8)]))
    ordered = TensorBatches(x, batch_size=4, shuffle=False)
    assert [b[0].tolist() for b in ordered()] == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9]]


def test_learning_rate_follows_a_cosine_to_the_final_fraction() -> None:
    options = _options(epochs=11, learning_rate=1.0, final_lr_fraction=0.1)
    assert options.learning_rate_at(0) == pytest.approx(1.0)
    assert options.learning_rate_at(5) == pytest.approx(0.55)
    assert options.learning_rate_at(10) == pytest.approx(0.1)


def test_seeded_restores_the_global_torch_state() -> None:
    torch.manual_seed(123)
    expected = torch.rand(1)
    torch.manual_seed(123)
    with seeded(9):
        torch.rand(5)
        assert torch.are_deterministic_algorithms_enabled()
    assert torch.equal(torch.rand(1), expected)
    assert epoch_seed(0, 1) != epoch_seed(0, 2) and epoch_seed(0, 1) == epoch_seed(0, 1)


def test_keep_start_keeps_starting_weights_no_epoch_beats() -> None:
    """A warm start that training cannot improve on (here: a zero learning rate after the
    exact weights) comes back unchanged, with best_epoch -1."""
    with seeded(0, threads=1):
        model = nn.Linear(3, 1, bias=False)
        with torch.no_grad():
            model.weight.copy_(TRUE_WEIGHTS)
        start = model.weight.detach().clone()
        train = TensorBatches(*_data(256, 1), batch_size=32, shuffle=True)
        val = TensorBatches(*_data(64, 2), batch_size=64, shuffle=False)
        summary = train_model(model, Regression(), train, val,
                              _options(epochs=3, learning_rate=0.5), seed=0, key={},
                              keep_start=True)
    assert summary.best_epoch == -1
    torch.testing.assert_close(model.weight, start, rtol=0, atol=0)

"""What DiPA's loss does with the mode weights on an ambiguous future: a fork that the
history cannot tell apart (half the walkers veer left, half right). The closest modes must
find both branches; the most probable mode must be the conditional mean (straight ahead),
the forecast with the smallest expected squared error, which is what predRMS scores."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from predictors.models.backbone import DiPAConfig, DiPANetwork, MixtureObjective
from predictors.models.losses import MEAN_MODE
from predictors.models.modelfile import TimeGrid
from predictors.models.training import TensorBatches, seeded, train_model

GRID = TimeGrid(np.arange(-3, 1) * 0.5, np.arange(1, 7) * 0.5)
SPEED_MPS, VEER_M = 1.0, 2.0  # the branches end 2 m either side of straight ahead
SMALL = {"channels": 8, "features": 32, "hidden": 32, "epochs": 25, "patience": 25,
         "batch_size": 128, "learning_rate": 3e-3}


def _fork(rows: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(rows, 4, 4) agent-frame motion of straight walks and (rows, 6, 2) futures."""
    rng = np.random.default_rng(seed)
    x = SPEED_MPS * GRID.timestamps + rng.normal(0, 0.01, (rows, GRID.history_steps))
    motion = np.stack([x, np.zeros_like(x), np.full_like(x, SPEED_MPS), np.zeros_like(x)], -1)
    side = rng.choice([-1.0, 1.0], size=rows)
    progress = GRID.future_timestamps / GRID.future_timestamps[-1]
    future = np.stack([np.broadcast_to(SPEED_MPS * GRID.future_timestamps, (rows, 6)),
                       side[:, None] * VEER_M * progress**2], -1)
    return (torch.as_tensor(motion, dtype=torch.float32),
            torch.as_tensor(future, dtype=torch.float32))


def _train(**options) -> tuple[DiPANetwork, DiPAConfig]:
    config = DiPAConfig(**{**SMALL, **options})
    with seeded(0, threads=1):
        network = DiPANetwork(config, GRID)
        train_model(network, MixtureObjective(config.schedule()),
                    TensorBatches(*_fork(2048, 1), batch_size=config.batch_size, shuffle=True),
                    TensorBatches(*_fork(256, 2), batch_size=256, shuffle=False),
                    config.train_options(), seed=0, key={"test": "fork"})
    return network.eval(), config


def _scores(network: DiPANetwork) -> dict[str, float]:
    motion, future = _fork(512, 3)
    with torch.no_grad():
        output = network(motion)
    final = output.means[:, :, -1]
    errors = (final - future[:, None, -1]).norm(dim=-1)  # (B, K), metres
    top = output.logits.argmax(dim=1)
    straight = torch.tensor([SPEED_MPS * GRID.future_timestamps[-1], 0.0])
    rows = torch.arange(len(top))
    return {"minFDE": errors.min(dim=1).values.mean().item(),
            "predRMS": errors[rows, top].square().mean().sqrt().item(),
            "top_off_straight": (final[rows, top] - straight).norm(dim=-1).mean().item(),
            "top_is_mean_mode": (top == MEAN_MODE).float().mean().item()}


@pytest.fixture(scope="module")
def default_loss() -> dict[str, float]:
    return _scores(_train()[0])


def test_the_closest_modes_find_both_branches(default_loss) -> None:
    assert default_loss["minFDE"] < 0.3  # against 2 m from straight ahead


def test_the_most_probable_mode_is_the_conditional_mean(default_loss) -> None:
    assert default_loss["top_is_mean_mode"] > 0.95
    assert default_loss["top_off_straight"] < 0.3
    # Straight ahead is 2 m from either branch; a branch is 0 or 4 m off (RMS 2.83 m).
    assert default_loss["predRMS"] == pytest.approx(VEER_M, abs=0.2)


def test_without_the_mean_mode_terms_the_top_mode_is_a_branch() -> None:
    scores = _scores(_train(mean_weight=0.0, expected_weight=0.0)[0])
    assert scores["minFDE"] < 0.3
    assert scores["top_off_straight"] > 1.5
    assert scores["predRMS"] > 2.5

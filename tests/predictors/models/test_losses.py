"""DiPA's network modules and losses: shapes, the covariance floor, closed-form densities,
winner-takes-all, the mean mode, the expected-error term on the weights, and the loss
schedule."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from predictors.models.backbone import DiPAConfig, MixtureObjective
from predictors.models.layers import (
    MixtureDecoder,
    MixtureOutput,
    TrajectoryEncoder,
    covariances_from_tril,
)
from predictors.models.losses import (
    MEAN_MODE,
    LossSchedule,
    gaussian_log_density,
    mixture_loss_terms,
    mixture_nll,
    mode_ade,
)

FLOOR = 0.01


def _output(b: int = 4, k: int = 3, t: int = 5, seed: int = 0) -> MixtureOutput:
    generator = torch.Generator().manual_seed(seed)
    means = torch.randn(b, k, t, 2, generator=generator, dtype=torch.float64)
    tril = torch.randn(b, k, t, 3, generator=generator, dtype=torch.float64)
    tril[..., 0] = tril[..., 0].abs() + 0.05
    tril[..., 2] = tril[..., 2].abs() + 0.05
    logits = torch.randn(b, k, generator=generator, dtype=torch.float64)
    return MixtureOutput(means, tril, logits, FLOOR)


def test_modules_produce_the_documented_shapes() -> None:
    encoder = TrajectoryEncoder(10, 4, channels=8, layers=2, out_features=16)
    decoder = MixtureDecoder(16 + 3, modes=5, steps=30, hidden=32)
    features = torch.cat([encoder(torch.randn(7, 10, 4)), torch.randn(7, 3)], dim=-1)
    output = decoder(features, torch.arange(1, 31) * 0.1, base_velocity=torch.randn(7, 2))
    assert output.means.shape == (7, 5, 30, 2)
    assert output.scale_tril.shape == (7, 5, 30, 3)
    assert output.logits.shape == (7, 5)
    assert (output.scale_tril[..., 0] > 0).all() and (output.scale_tril[..., 2] > 0).all()


def test_means_start_from_the_constant_velocity_anchor() -> None:
    decoder = MixtureDecoder(4, modes=2, steps=3)
    times = torch.tensor([0.1, 0.2, 0.3])
    velocity = torch.tensor([[1.0, -2.0]])
    features = torch.zeros(1, 4)
    free = decoder(features, times).means
    anchored = decoder(features, times, base_velocity=velocity).means
    expected = velocity[:, None, None, :] * times[None, None, :, None]
    torch.testing.assert_close(anchored - free, expected.expand_as(free))


@pytest.mark.parametrize("a, c, b", [(1e-9, 0.0, 1e-9), (1e-9, 1e4, 1e-9), (3.0, -2.0, 0.5)])
def test_covariances_are_positive_definite_above_the_floor(a: float, c: float, b: float) -> None:
    cov = covariances_from_tril(np.array([[a, c, b]]), FLOOR)
    assert np.array_equal(cov[..., 0, 1], cov[..., 1, 0])
    assert np.linalg.eigvalsh(cov).min() >= FLOOR**2 * (1 - 1e-6)


def test_world_covariances_are_r_sigma_rt_exactly_symmetric_and_floored() -> None:
    rng = np.random.default_rng(2)
    tril = rng.normal(size=(6, 5, 30, 3))
    theta = rng.uniform(-3, 3, size=6)
    rotation = np.stack([np.stack([np.cos(theta), -np.sin(theta)], -1),
                         np.stack([np.sin(theta), np.cos(theta)], -1)], -2)
    agent = covariances_from_tril(tril, FLOOR)
    world = covariances_from_tril(tril, FLOOR, rotation)
    expected = np.einsum("bij,bktjl,bml->bktim", rotation, agent, rotation)
    np.testing.assert_allclose(world, expected, atol=1e-12)
    assert np.array_equal(world[..., 0, 1], world[..., 1, 0])
    assert np.linalg.eigvalsh(world).min() >= FLOOR**2 * (1 - 1e-9)


def test_log_density_matches_torch_multivariate_normal() -> None:
    output = _output()
    target = torch.randn(4, 5, 2, dtype=torch.float64)
    covariance = torch.from_numpy(covariances_from_tril(output.scale_tril.numpy(), FLOOR))
    reference = torch.distributions.MultivariateNormal(output.means, covariance_matrix=covariance)
    expected = reference.log_prob(target[:, None])
    torch.testing.assert_close(gaussian_log_density(output, target), expected)


def test_log_density_stays_finite_for_near_singular_factors_in_float32() -> None:
    output = _output()
    tril = torch.zeros_like(output.scale_tril, dtype=torch.float32)
    tril[..., 1] = 1e3  # L L^T is rank one and huge; only the floor keeps Σ invertible
    near = MixtureOutput(output.means.float(), tril, output.logits.float(), FLOOR)
    values = gaussian_log_density(near, torch.zeros(4, 5, 2))
    assert torch.isfinite(values).all()


def test_mixture_nll_is_logsumexp_over_weighted_modes() -> None:
    output = _output()
    target = torch.randn(4, 5, 2, dtype=torch.float64)
    weights = torch.softmax(output.logits, -1)
    density = gaussian_log_density(output, target).exp()
    expected = -torch.log((weights[:, :, None] * density).sum(1))
    torch.testing.assert_close(mixture_nll(output, target), expected)


def test_winner_takes_all_regresses_only_the_closest_mode() -> None:
    target = torch.zeros(1, 4, 2)
    means = torch.stack([torch.full((4, 2), 1.0), torch.full((4, 2), 0.1)])[None]
    means.requires_grad_(True)
    output = MixtureOutput(means, torch.ones(1, 2, 4, 3), torch.zeros(1, 2), FLOOR)
    terms = mixture_loss_terms(output, target)
    assert terms["wta"].item() == pytest.approx(0.1 * math.sqrt(2), rel=1e-5)
    assert terms["mode"].item() == pytest.approx(math.log(2))
    terms["wta"].backward()
    assert means.grad[0, 0].abs().max() == 0 and means.grad[0, 1].abs().max() > 0
    torch.testing.assert_close(mode_ade(means.detach(), target)[0],
                               torch.tensor([math.sqrt(2), 0.1 * math.sqrt(2)]))


def _two_modes(mean_mode_m: float, free_mode_m: float, logits: tuple[float, float] = (0.0, 0.0)
               ) -> tuple[MixtureOutput, torch.Tensor, torch.Tensor]:
    """Two constant modes at (x, 0) for every step of a target at the origin."""
    means = torch.zeros(1, 2, 4, 2)
    means[0, MEAN_MODE, :, 0], means[0, 1, :, 0] = mean_mode_m, free_mode_m
    means.requires_grad_(True)
    logit = torch.tensor([logits], requires_grad=True)
    return MixtureOutput(means, torch.ones(1, 2, 4, 3), logit, FLOOR), means, logit


def test_winner_takes_all_never_moves_the_mean_mode() -> None:
    output, means, _ = _two_modes(0.1, 1.0)
    terms = mixture_loss_terms(output, torch.zeros(1, 4, 2))
    assert terms["wta"].item() == pytest.approx(0.1)  # the mean mode is the winner ...
    assert terms["mode"].item() == pytest.approx(math.log(2))  # ... and the label
    terms["wta"].backward()
    assert means.grad.abs().max() == 0  # ... but WTA moves no mode


def test_without_a_mean_mode_winner_takes_all_regresses_mode_zero_too() -> None:
    output, means, _ = _two_modes(0.1, 1.0)
    terms = mixture_loss_terms(output, torch.zeros(1, 4, 2), mean_mode=False)
    assert terms["wta"].item() == pytest.approx(0.1)
    terms["wta"].backward()
    assert means.grad[0, MEAN_MODE, :, 0].min() > 0 and means.grad[0, 1].abs().max() == 0


@pytest.mark.parametrize(("mean", "gradient"), [(2.0, 0.5), (0.0, 0.25)])
def test_the_objective_keeps_wta_off_mode_zero_only_when_the_mean_term_counts(
    mean: float, gradient: float
) -> None:
    # Mode 0 wins, 0.1 m off at each of 4 steps: WTA's ADE and the mean term's RMS each pull
    # it with 0.25 per step and unit weight; with the mean term weighted 2, WTA must not add.
    output, means, _ = _two_modes(0.1, 1.0)
    schedule = LossSchedule(mean=mean, expected=0.0, mode=0.0, nll_start=0.0, nll_end=0.0)
    MixtureObjective(schedule).loss(lambda _: output, (None, torch.zeros(1, 4, 2)), 0).backward()
    torch.testing.assert_close(means.grad[0, MEAN_MODE, :, 0], torch.full((4,), gradient))


def test_the_mean_term_is_the_rms_error_of_the_mean_mode() -> None:
    output, means, _ = _two_modes(0.3, 0.0)
    target = torch.zeros(2, 4, 2)
    target[1, :, 1] = 0.4  # a second instance, 0.5 m from the mean mode
    output = MixtureOutput(means.expand(2, -1, -1, -1), output.scale_tril.expand(2, -1, -1, -1),
                           output.logits.expand(2, -1), FLOOR)
    terms = mixture_loss_terms(output, target)
    assert terms["mean"].item() == pytest.approx(math.sqrt((0.3**2 + 0.5**2) / 2), rel=1e-6)
    terms["mean"].backward()
    assert means.grad[0, 1].abs().max() == 0 and means.grad[0, MEAN_MODE, :, 0].min() > 0


def test_the_expected_term_moves_weight_to_the_low_error_mode_and_not_the_means() -> None:
    output, means, logits = _two_modes(0.5, 2.0, logits=(0.0, math.log(3.0)))
    terms = mixture_loss_terms(output, torch.zeros(1, 4, 2))
    # weights 1/4 and 3/4 on squared errors 0.25 and 4 m²
    assert terms["expected"].item() == pytest.approx(math.sqrt(0.25 / 4 + 3 * 4 / 4), rel=1e-6)
    terms["expected"].backward()
    assert means.grad is None or means.grad.abs().max() == 0
    assert logits.grad[0, MEAN_MODE] < 0 < logits.grad[0, 1]  # descent raises the mean mode


def test_schedule_ramps_the_nll_weight_then_holds_it() -> None:
    schedule = LossSchedule(wta=1.0, mode=0.5, nll_start=0.1, nll_end=1.0, nll_ramp_epochs=10,
                            mean=2.0, expected=5.0)
    assert schedule.weights(0) == {"wta": 1.0, "mode": 0.5, "nll": pytest.approx(0.1),
                                   "mean": 2.0, "expected": 5.0}
    assert schedule.weights(5)["nll"] == pytest.approx(0.55)
    assert schedule.weights(10)["nll"] == schedule.weights(99)["nll"] == pytest.approx(1.0)
    assert schedule.final_weights() == schedule.weights(99)
    terms = {"wta": torch.tensor(2.0), "mode": torch.tensor(1.0), "nll": torch.tensor(-3.0),
             "mean": torch.tensor(0.5), "expected": torch.tensor(0.2)}
    assert LossSchedule.combine(terms, schedule.weights(0)).item() == pytest.approx(4.2)


def test_dipa_config_defaults_are_the_schedule_defaults() -> None:
    assert DiPAConfig().schedule() == LossSchedule()

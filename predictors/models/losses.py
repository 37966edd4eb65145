"""Training losses of Gaussian-mixture trajectory predictors (torch, differentiable).

Notation as in DESIGN §6: instance i, mode k, step t, target y_it, mean μ_ikt, mode weights
π_ik = softmax_k(logits_ik), and D_ik = (1/T) Σ_t ‖μ_ikt − y_it‖² (m²). Mode
:data:`MEAN_MODE` (0) is the *mean mode*; the other K − 1 modes are free.

- ``wta``, winner-takes-all: the closest mode k*_i = argmin_k (1/T) Σ_t ‖μ_ikt − y_it‖ is
  regressed with its ADE. Any mode can win, but the gradient never reaches the mean mode:
  the futures it is closest to move no free mode, so the free modes specialise on the
  behaviours that the mean mode does not cover.
- ``mode``, closest-mode classification: −log π_{i k*_i}. On its own it makes π_ik the
  probability that mode k is the closest.
- ``nll``, mixture NLL: per step, −log Σ_k π_ik 𝒩(y_it; μ_ikt, Σ_ikt), averaged over steps —
  the NLL metric, at every step instead of only the reported horizons.
- ``mean``: sqrt(mean_i D_i0), the RMS error of the mean mode. Its minimiser is the
  conditional mean E[y | history], the forecast with the smallest expected squared error.
- ``expected``: sqrt(mean_i Σ_k π_ik D_ik) with D detached — the RMS error expected under the
  weights (expRMS over every step). Only the weights learn from it.

Why the last two: :func:`mixture_loss_terms`.

The determinant and quadratic form of Σ = L Lᵀ + ε I (:mod:`predictors.models.layers`) are
written as sums of squares, so neither can cancel to zero or below in float32.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor
from torch.nn import functional

from predictors.models.layers import MixtureOutput

_LOG_2PI = math.log(2.0 * math.pi)
# Keeps the gradient of ‖d‖ finite when a mode hits the target exactly (1e-3 mm).
_DISTANCE_EPS_M2 = 1e-12


def mode_ade(means: Tensor, target: Tensor) -> Tensor:
    """(B, K) average displacement error of every mode, metres.

    Args:
        means: (B, K, T, 2) predicted positions, metres.
        target: (B, T, 2) true positions, metres.
    """
    squared = (means - target[:, None]).square().sum(-1)
    return torch.sqrt(squared + _DISTANCE_EPS_M2).mean(-1)


def gaussian_log_density(output: MixtureOutput, target: Tensor) -> Tensor:
    """(B, K, T) log 𝒩(y_it; μ_ikt, Σ_ikt) of every mode and step, natural log.

    Args:
        output: the decoded mixture (means in the same frame as ``target``).
        target: (B, T, 2) true positions, metres.
    """
    d = target[:, None] - output.means
    dx, dy = d[..., 0], d[..., 1]
    a, c, b = output.scale_tril.unbind(-1)
    eps = output.sigma_floor**2
    # det(LLᵀ + εI) and dᵀ adj(LLᵀ + εI) d, expanded into non-negative terms.
    det = (a * b).square() + eps * (a.square() + b.square() + c.square()) + eps * eps
    quad = (c * dx - a * dy).square() + (b * dx).square() + eps * (dx.square() + dy.square())
    return -_LOG_2PI - 0.5 * torch.log(det) - 0.5 * quad / det


def mixture_nll(output: MixtureOutput, target: Tensor) -> Tensor:
    """(B, T) negative log-likelihood of the mixture at every future step, natural log.

    Args:
        output: the decoded mixture.
        target: (B, T, 2) true positions, metres.
    """
    log_weights = functional.log_softmax(output.logits, dim=-1)
    log_joint = gaussian_log_density(output, target) + log_weights[:, :, None]
    return -torch.logsumexp(log_joint, dim=1)


#: The mean mode: its means regress E[y | history] (the ``mean`` term) instead of taking
#: part in winner-takes-all.
MEAN_MODE = 0


def mixture_loss_terms(output: MixtureOutput, target: Tensor, *, mean_mode: bool = True
                       ) -> dict[str, Tensor]:
    """The per-batch loss terms, each a scalar averaged over instances (module docstring).

    Returns ``wta`` (closest-mode ADE, metres), ``mode`` (cross-entropy of the closest mode,
    nats), ``nll`` (mixture NLL averaged over steps, nats), ``mean`` (RMS error of the mean
    mode, metres) and ``expected`` (RMS error expected under the mode weights, metres).

    Args:
        output: the decoded mixture; :data:`MEAN_MODE` is its mean mode.
        target: (B, T, 2) true positions, metres.
        mean_mode: keep WTA off the mean mode; False lets WTA regress every mode (the loss
            without a mean mode, when the ``mean`` term has no weight).

    Why ``mean`` and ``expected``: predRMS is the RMS error of the most probable mode and expRMS the
    weight-averaged one, and both are smallest when the weight sits on the mode nearest the
    conditional mean. The cross-entropy alone never puts it there when the future is
    ambiguous: in a left/right fork, straight ahead is never the closest mode, so it gets no
    weight and the top mode is a branch, √2 times worse in RMS
    (``tests/predictors/models/test_losses_modes.py``). With both terms, for one history, the
    weights minimise mode · E[−log π_k*] + λ · Σ_k π_k e_k, where e_k = E[D_k | history] and
    λ = expected / (2 E), E being the batch's expected RMS (the gradient of the square root).
    The solution reweights the closest-mode probabilities p_k towards low expected error:
    π_k = p_k / (ν + λ e_k / mode), with ν normalising, and the mean mode takes weight even
    where it is seldom the closest once λ (e_k − e_0) is large. When the future is clear, the
    modes' e_k are alike and the weights follow p_k. When it is uncertain, a wrong specialist's
    e_k is large and weight moves to the mean mode. The price is calibration: the mean mode is
    more probable than how often it is the closest. The NLL also trains the weights, towards
    the mixture's responsibilities.
    """
    means = output.means
    ade = mode_ade(means, target)
    winner = ade.detach().argmin(dim=1)
    wta_ade = ade
    if mean_mode:  # the mean mode can win (and be the cross-entropy's label); WTA never moves it
        held = torch.cat([means[:, : MEAN_MODE + 1].detach(), means[:, MEAN_MODE + 1 :]], dim=1)
        wta_ade = mode_ade(held, target)
    squared = (means - target[:, None]).square().sum(-1).mean(-1)  # (B, K) m², over steps
    weights = functional.softmax(output.logits, dim=-1)
    return {
        "wta": wta_ade.gather(1, winner[:, None]).mean(),
        "mode": functional.cross_entropy(output.logits, winner),
        "nll": mixture_nll(output, target).mean(),
        "mean": torch.sqrt(squared[:, MEAN_MODE].mean() + _DISTANCE_EPS_M2),
        "expected": torch.sqrt((weights * squared.detach()).sum(-1).mean() + _DISTANCE_EPS_M2),
    }


@dataclass(frozen=True)
class LossSchedule:
    """Weights of the loss terms by epoch — the benchmark's DiPA "training regime".

    loss(e) = wta · WTA + mode · CE + w_nll(e) · NLL + mean · RMS₀ + expected · RMS_π (terms
    in the module docstring), where w_nll ramps linearly from ``nll_start`` at epoch 0 to
    ``nll_end`` at epoch ``nll_ramp_epochs`` and stays there. Early epochs are WTA-heavy, so
    the free modes spread out over distinct behaviours before the likelihood starts to shape
    their spreads and weights; a strong NLL term from the start tends to collapse modes onto
    the average path. ``mean`` and ``expected`` hold from the first epoch: ramping
    ``expected`` in lets the cross-entropy first drive the weight of a mean mode that is
    seldom the closest to almost zero, where its gradient (proportional to that weight)
    cannot bring it back. Defaults are DiPA's (:class:`predictors.models.backbone.DiPAConfig`).
    """

    wta: float = 1.0
    mode: float = 0.5
    nll_start: float = 0.1
    nll_end: float = 1.0
    nll_ramp_epochs: int = 10
    mean: float = 1.0
    expected: float = 5.0

    def weights(self, epoch: int) -> dict[str, float]:
        """Weight of each loss term at 0-based ``epoch``."""
        ramp = 1.0 if self.nll_ramp_epochs <= 0 else min(1.0, epoch / self.nll_ramp_epochs)
        nll = self.nll_start + (self.nll_end - self.nll_start) * ramp
        return {"wta": self.wta, "mode": self.mode, "nll": nll, "mean": self.mean,
                "expected": self.expected}

    def final_weights(self) -> dict[str, float]:
        """The weights once the ramp is over; used to compare epochs on validation."""
        return self.weights(max(self.nll_ramp_epochs, 0))

    @staticmethod
    def combine(terms: dict[str, Tensor], weights: dict[str, float]) -> Tensor:
        """Scalar weighted sum of the loss terms."""
        return sum(weights[name] * value for name, value in terms.items())

"""Reusable network modules of the DiPA backbone: a temporal-convolution trajectory encoder
and a Gaussian-mixture trajectory decoder.

Appearance predictors plug in between them: they concatenate their own feature vector to
the encoder's output and give the decoder ``in_features = encoder.out_features + theirs``.

Covariance parametrisation (positive definite by construction, with a floor): per mode and
step the decoder emits a lower-triangular factor L = [[a, 0], [c, b]] with a, b > 0
(softplus) and any c, and the covariance is Σ = L Lᵀ + σ_floor² I. Every eigenvalue of Σ is
at least σ_floor², so no prediction is ever more certain than σ_floor (default 0.01 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn
from torch.nn import functional

from benchmark.protocol import NDArrayF64
from predictors.models.frames import rotation_cos_sin

#: Default smallest standard deviation of every predicted position, metres.
SIGMA_FLOOR_M = 0.01
# softplus(-2.25) ~ 0.1 m: modes start with decimetre-scale spreads rather than ~0.7 m.
_SIGMA_BIAS_INIT = -2.25


class TrajectoryEncoder(nn.Module):
    """Temporal convolutions over the history, flattened into one feature vector.

    Args:
        history_steps: H, the number of history rows (fixed: the features are flattened).
        in_channels: per-step input channels (4 for x, y, vx, vy).
        channels: convolution channels.
        layers: number of convolution layers (kernel 3, 'same' padding, ReLU).
        out_features: size of the output feature vector.
    """

    def __init__(
        self,
        history_steps: int,
        in_channels: int = 4,
        channels: int = 32,
        layers: int = 3,
        out_features: int = 128,
    ) -> None:
        super().__init__()
        convs: list[nn.Module] = []
        for i in range(layers):
            convs += [nn.Conv1d(in_channels if i == 0 else channels, channels, 3, padding=1),
                      nn.ReLU()]
        self.convs = nn.Sequential(*convs)
        self.project = nn.Linear(channels * history_steps, out_features)
        self.history_steps = history_steps
        self.out_features = out_features

    def forward(self, motion: Tensor) -> Tensor:
        """(B, out_features) encoding of (B, H, in_channels) per-step inputs."""
        hidden = self.convs(motion.transpose(1, 2))
        return functional.relu(self.project(hidden.flatten(1)))


@dataclass(frozen=True)
class MixtureOutput:
    """A decoded Gaussian mixture per instance and future step, in the agent frame.

    Attributes:
        means: (B, K, T, 2) positions relative to t0, metres.
        scale_tril: (B, K, T, 3) factor entries a, c, b of L = [[a, 0], [c, b]], metres.
        logits: (B, K) unnormalised log mode weights.
        sigma_floor: σ_floor, metres; Σ = L Lᵀ + σ_floor² I.
    """

    means: Tensor
    scale_tril: Tensor
    logits: Tensor
    sigma_floor: float


def merge_mixtures(outputs: list[MixtureOutput]) -> MixtureOutput:
    """One K-mode mixture from several mixtures whose mode k is the same mode (heads trained
    from one decoder): mode k's weight is the heads' mean weight of mode k, its mean and
    covariance the moment-matched Gaussian of their k-th modes, each weighted by its weight:

        w_k = mean_h π_hk,   μ_k = Σ_h s_hk μ_hk,
        Σ_k = Σ_h s_hk (Σ_hk + (μ_hk − μ_k)(μ_hk − μ_k)ᵀ),   s_hk = π_hk / Σ_h π_hk.

    Every Σ_hk is L Lᵀ + σ_floor² I with the same floor, so Σ_k − σ_floor² I is positive
    semi-definite and Σ_k is returned exactly as a factor with the same floor. The heads
    must share ``sigma_floor``, the number of modes and the steps."""
    if len(outputs) == 1:
        return outputs[0]
    floor = outputs[0].sigma_floor
    if any(o.sigma_floor != floor for o in outputs):
        raise ValueError("mixtures with different sigma_floor cannot be merged")
    log_pi = torch.stack([functional.log_softmax(o.logits, dim=-1) for o in outputs])
    share = torch.softmax(log_pi, dim=0)[..., None, None]  # (Hd, B, K, 1, 1)
    mu = torch.stack([o.means for o in outputs])  # (Hd, B, K, T, 2)
    means = (share * mu).sum(0)
    a, c, b = torch.stack([o.scale_tril for o in outputs]).unbind(-1)  # (Hd, B, K, T)
    d = mu - means
    s = share[..., 0]
    xx = (s * (a * a + d[..., 0] * d[..., 0])).sum(0)
    xy = (s * (a * c + d[..., 0] * d[..., 1])).sum(0)
    yy = (s * (c * c + b * b + d[..., 1] * d[..., 1])).sum(0)
    first = xx.clamp_min(1e-12).sqrt()
    cross = xy / first
    second = (yy - cross * cross).clamp_min(0.0).sqrt()
    logits = torch.logsumexp(log_pi, dim=0) - math.log(len(outputs))
    return MixtureOutput(means, torch.stack([first, cross, second], -1), logits, floor)


def covariances_from_tril(
    scale_tril: NDArray[np.floating], sigma_floor: float, rotation: NDArrayF64 | None = None
) -> NDArrayF64:
    """(B, ..., 2, 2) covariances Σ = (R L)(R L)ᵀ + σ_floor² I, m², in float64.

    With a rotation R this is R Σ_agent Rᵀ (R σ² I Rᵀ = σ² I), computed as the Gram matrix
    of the rotated factor, so the result is exactly symmetric and keeps the floor whatever
    the rounding.

    Args:
        scale_tril: (B, ..., 3) factor entries a, c, b of L = [[a, 0], [c, b]], metres.
        sigma_floor: σ_floor, metres.
        rotation: (B, 2, 2) agent-to-world rotations, or None for the agent frame.
    """
    a, c, b = np.moveaxis(np.asarray(scale_tril, dtype=np.float64), -1, 0)
    if rotation is None:
        m00, m01, m10, m11 = a, 0.0, c, b
    else:
        cos, sin = rotation_cos_sin(rotation, a.ndim)
        m00, m01, m10, m11 = cos * a - sin * c, -sin * b, sin * a + cos * c, cos * b
    floor = sigma_floor**2
    covariances = np.empty((*a.shape, 2, 2))
    covariances[..., 0, 0] = m00 * m00 + m01 * m01 + floor
    covariances[..., 0, 1] = covariances[..., 1, 0] = m00 * m10 + m01 * m11
    covariances[..., 1, 1] = m10 * m10 + m11 * m11 + floor
    return covariances


class MixtureDecoder(nn.Module):
    """MLP from a feature vector to K modes × T steps of means, covariances and weights.

    Means are cumulative sums of per-step displacements (a smooth-path prior), optionally
    added to a constant-velocity anchor (``base_velocity`` in :meth:`forward`).

    Args:
        in_features: size of the input feature vector.
        modes: K, the number of mixture components.
        steps: T, the number of future steps.
        hidden: width of the two hidden layers.
        sigma_floor: σ_floor, metres (see the module docstring).
    """

    def __init__(
        self,
        in_features: int,
        modes: int,
        steps: int,
        hidden: int = 128,
        sigma_floor: float = SIGMA_FLOOR_M,
    ) -> None:
        super().__init__()
        self.modes, self.steps, self.sigma_floor = modes, steps, sigma_floor
        self.trunk = nn.Sequential(
            nn.Linear(in_features, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU()
        )
        self.trajectories = nn.Linear(hidden, modes * steps * 5)
        self.mode_logits = nn.Linear(hidden, modes)
        with torch.no_grad():
            bias = self.trajectories.bias.view(modes, steps, 5)
            bias[..., 2:4] = _SIGMA_BIAS_INIT

    def forward(
        self, features: Tensor, step_times: Tensor, base_velocity: Tensor | None = None
    ) -> MixtureOutput:
        """Decode (B, in_features) features.

        Args:
            features: (B, in_features) encoding.
            step_times: (T,) future timestamps after t0, seconds.
            base_velocity: (B, 2) velocity the means start from, m/s, or None for zero.
        """
        hidden = self.trunk(features)
        raw = self.trajectories(hidden).view(-1, self.modes, self.steps, 5)
        means = torch.cumsum(raw[..., :2], dim=2)
        if base_velocity is not None:
            means = means + base_velocity[:, None, None, :] * step_times[None, None, :, None]
        diagonal = functional.softplus(raw[..., 2:4])
        scale_tril = torch.stack([diagonal[..., 0], raw[..., 4], diagonal[..., 1]], -1)
        return MixtureOutput(means, scale_tril, self.mode_logits(hidden), self.sigma_floor)

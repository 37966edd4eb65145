"""The mean mode's gain: how much of its learned correction to constant velocity to keep.

Mode 0 of DiPA's decoder (and of the appearance predictors, which share it) regresses the
conditional mean of the future as constant velocity plus a learned correction
(:mod:`predictors.dipa`). Trained on one set of pedestrians, that correction can be too
strong or too weak for others: on every ETH/UCY fold the val split (other time stretches
of the training recordings) prefers a different size of it, and a held-out scene may share
even less of it. After training, the predictor fits one number on the val split, the
least-squares gain of the correction,

    g = clip( Σ ⟨c, r⟩ / Σ ⟨c, c⟩ , 0, 2 ),   c = m₀ − a,   r = y − a,

summed over val instances and future steps, where m₀ is mode 0's mean, a the constant-velocity
path from the last observed displacement and y the true future (world metres; the ratio
does not depend on the frame). Mode 0's means are then a + g (m₀ − a); the other modes, the
covariances and the weights are left as trained. g = 1 keeps the network's forecast; g = 0
would be constant velocity. The clip keeps a degenerate val split from inverting or
tripling the correction. Measured per dataset in ``studies/mean_gain``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from benchmark.protocol import Forecast, History, TrainingSplit
from predictors.cv import velocities

GAIN_RANGE = (0.0, 2.0)
#: Instances per predict call while fitting: positions are small; a batch that reads crops
#: holds H crops per instance (4096 × 10 crops of 96² would be 1.1 GB), so it stays small.
_BATCH, _CROP_BATCH = 4096, 256


def batch_size(inputs: frozenset[str]) -> int:
    """Instances per predict call for a predictor reading ``inputs`` (see ``_CROP_BATCH``)."""
    return _CROP_BATCH if inputs & {"crops", "keypoints"} else _BATCH


def cv_path(history: History) -> np.ndarray:
    """(B, T, 2) constant-velocity path from the last observed displacement (``cv``'s
    velocity), world metres."""
    positions = history.positions
    velocity = velocities(positions[:, -2:], history.timestamps[-2:])[:, 0]
    return positions[:, -1, None, :] + velocity[:, None, :] * history.future_timestamps[None, :,
                                                                                        None]


def fit_gain(predict: Callable[[History], Forecast], val: TrainingSplit,
             inputs: frozenset[str], *, clip: bool = True) -> float:
    """The least-squares gain of mode 0's correction on ``val`` (module docstring), from
    ``predict`` run without a gain; ``clip=False`` returns it unclipped (for reports)."""
    num = den = 0.0
    for history, future in val.batches(batch_size(inputs), inputs=inputs):
        anchor = cv_path(history)
        correction = predict(history).means[:, 0] - anchor
        num += float(np.sum(correction * (future - anchor)))
        den += float(np.sum(correction * correction))
    if den == 0.0:  # the network adds nothing to constant velocity: nothing to scale
        return 1.0
    return float(np.clip(num / den, *GAIN_RANGE)) if clip else num / den


def with_gain(forecast: Forecast, history: History, gain: float) -> Forecast:
    """``forecast`` with mode 0's correction to constant velocity scaled by ``gain``."""
    if gain == 1.0:
        return forecast
    means = np.array(forecast.means, dtype=np.float64)
    anchor = cv_path(history)
    means[:, 0] = anchor + gain * (means[:, 0] - anchor)
    return Forecast(means=means, covariances=forecast.covariances, weights=forecast.weights)

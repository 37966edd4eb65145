"""Trajectory-forecast metrics (DESIGN §6): pure, vectorised functions of arrays.

Notation: instance i, mode k, future step t, horizon step h (1-based: h = 10 is the 10th
future step, array index 9); mu_ikt the predicted mean, y_it the true position,
Sigma_ikh the predicted 2x2 covariance, pi_ik the mode weights,
d_ikt = ||mu_ikt - y_it||_2, k*_i = argmax_k pi_ik and k°_i = argmin_k d_ikh (the first
index on ties for both).

Per instance i at horizon h, each metric contributes

    minADE   min_k (1/h) sum_{t<=h} d_ikt        (the minimum is re-taken at each horizon)
    minFDE   min_k d_ikh
    predRMS  d_{i k*_i h}^2                       (a squared distance)
    predADE  (1/h) sum_{t<=h} d_{i k*_i t}        (the most probable mode's ADE)
    predFDE  d_{i k*_i h}                          (the most probable mode's FDE)
    expRMS   sum_k pi_ik d_ikh^2                  (a squared distance)
    NLL      -log sum_k pi_ik N(y_ih; mu_ikh, Sigma_ikh)
    brier-minFDE  d_{i k°_i h} + (1 - pi_{i k°_i})^2   (Argoverse 2's brier-minFDE)
    MR       [d_{i k°_i h} > 2 m]                 (a miss of the closest mode, 0 or 1)
    RMS      d_i1h^2                              (unimodal, K = 1; a squared distance)
    ADE      (1/h) sum_{t<=h} d_i1t               (unimodal)
    FDE      d_i1h                                (unimodal)

and the metric over a set of instances is the mean of the contributions, or the square
root of that mean for the three RMS metrics ("rms" aggregation).

NLL uses the full 2-D density, natural log:
log N(y; mu, Sigma) = -log(2 pi) - (1/2) log det Sigma - (1/2) e^T Sigma^-1 e, e = y - mu,
in closed form for Sigma = [[a, b], [c, d]] (b = c for a valid forecast):
det = a d - b c (the expression the forecast validator checks, so it is positive for every
valid forecast) and, through the Cholesky factor of Sigma,
e^T Sigma^-1 e = e_x^2 / a + (a e_y - s e_x)^2 / (a det), with s = (b + c) / 2,
a sum of squares that stays non-negative and finite for near-singular covariances and
far-tail errors. The mixture is combined with logsumexp over modes, so a zero weight
(log 0 = -inf) drops its mode without producing NaN.

brier-minFDE and MR follow Argoverse 2 (the closest mode by final error; a miss when that
error exceeds :data:`MISS_THRESHOLD_M`); docs/metrics.md says why this miss and not
nuScenes' or Waymo's.

Mode-weight calibration (K > 1, at one horizon step h): each (instance, mode) pair predicts
"mode k is the closest one" with confidence pi_ik; the pairs go into B equal-width weight
bins, and per bin b with n_b of the N pairs, conf_b is the mean weight, acc_b how often the
mode is the closest, and ECE = sum_b (n_b / N) |acc_b - conf_b| (0: a mode given weight 0.3
is the closest one 30 % of the time).

The intervals here resample instances independently (percentile bootstrap, a seeded numpy
Generator; paired comparisons draw the same instances for both sides); the verdicts'
two-level bootstrap over seeds and pedestrians is :mod:`benchmark.bootstrap`.
"""

from __future__ import annotations

import difflib
import functools
import operator
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from benchmark.errors import PedbenchError
from benchmark.protocol import Forecast, NDArrayF64

_LOG_2PI = float(np.log(2.0 * np.pi))
#: A forecast misses (MR) when its closest mode ends farther than this from the truth, metres.
MISS_THRESHOLD_M = 2.0
#: Instances handled together by `per_instance`: big enough for numpy to run at full speed,
#: small enough that the (n, K, T, 2) working arrays stay in cache and are reused.
_CHUNK_VALUES = 300_000
#: Resamples handled together by the bootstrap: (r, N) blocks of about 2 MB of counts.
_RESAMPLE_CHUNK_VALUES = 262_144
#: Largest (R, N) uint8 count matrix kept between bootstrap calls (two are kept), bytes.
_CACHED_COUNTS_BYTES = 128 * 2**20


class MetricInputError(PedbenchError, ValueError):
    """Arrays given to a metric do not fit together; the message says which and how."""


@dataclass(frozen=True)
class MetricInfo:
    """What renderers and comparisons need to know about one metric.

    Attributes:
        name: as in DESIGN §6 and result records, e.g. "minADE".
        unit: "m", "nats", or "" for a dimensionless number.
        lower_is_better: True for every metric here.
        decimals: digits shown in tables (2, like the paper).
        aggregate: "mean", or "rms" (square root of the mean of squared distances); "binned"
            for :data:`ECE`, computed from bins of (instance, mode) pairs.
        multimodal: True for the metrics of multimodal forecasts.
        stand_in: the metric of the other kind that a comparison puts beside this one, as
            the paper's table does: for a multimodal metric, the unimodal one it equals when
            K = 1 (RMS for predRMS, FDE for brier-minFDE); for a unimodal metric, the
            multimodal one it is compared with (predRMS for RMS). None: nothing stands in
            (NLL; MR, whose K = 1 value, the share of FDE over 2 m, no unimodal record
            stores).
        table: a row block of the leaderboard (the paper's Table I, then the field's
            brier-minFDE and MR).
    """

    name: str
    unit: str
    lower_is_better: bool
    decimals: int
    aggregate: str
    multimodal: bool
    stand_in: str | None = None
    table: bool = False


#: Every per-instance metric, in display order: report rows, figure panels and leaderboard
#: blocks follow it.
METRICS: dict[str, MetricInfo] = {
    info.name: info
    for info in (
        MetricInfo("RMS", "m", True, 2, "rms", False, stand_in="predRMS", table=True),
        MetricInfo("ADE", "m", True, 2, "mean", False, stand_in="minADE"),
        MetricInfo("FDE", "m", True, 2, "mean", False, stand_in="minFDE"),
        MetricInfo("predRMS", "m", True, 2, "rms", True, stand_in="RMS", table=True),
        MetricInfo("predADE", "m", True, 2, "mean", True, stand_in="ADE"),
        MetricInfo("predFDE", "m", True, 2, "mean", True, stand_in="FDE"),
        MetricInfo("minADE", "m", True, 2, "mean", True, stand_in="ADE", table=True),
        MetricInfo("minFDE", "m", True, 2, "mean", True, stand_in="FDE", table=True),
        MetricInfo("expRMS", "m", True, 2, "rms", True, stand_in="RMS", table=True),
        MetricInfo("NLL", "nats", True, 2, "mean", True, table=True),
        # with one mode pi = 1, so brier-minFDE is FDE
        MetricInfo("brier-minFDE", "m", True, 2, "mean", True, stand_in="FDE", table=True),
        # a unimodal miss rate is no metric of unimodal records, so MR has no stand-in;
        # a fraction of instances, shown to 0.1 %
        MetricInfo("MR", "", True, 3, "mean", True, table=True),
    )
}  # fmt: skip
#: Expected calibration error of the mode weights (:func:`mode_calibration`): not a mean of
#: per-instance values, so it is not in :data:`METRICS`; its interval comes from
#: :func:`benchmark.bootstrap.ece_interval`.
ECE = MetricInfo("ECE", "", True, 3, "binned", True)
#: Equal-width weight bins over [0, 1] of the reliability table.
CALIBRATION_BINS = 10
UNIMODAL_METRICS: tuple[str, ...] = tuple(m for m, i in METRICS.items() if not i.multimodal)
MULTIMODAL_METRICS: tuple[str, ...] = tuple(m for m, i in METRICS.items() if i.multimodal)
#: The unimodal metric that stands for a multimodal one against a unimodal predictor.
UNIMODAL_STAND_INS: dict[str, str] = {
    m: i.stand_in for m, i in METRICS.items() if i.multimodal and i.stand_in is not None}
#: The metrics of the leaderboard's row blocks, in display order: the paper's Table I, then
#: the field's brier-minFDE and MR.
TABLE_METRICS: tuple[str, ...] = tuple(m for m, i in METRICS.items() if i.table)


# --- primitives --------------------------------------------------------------------------


def shown_number(value: float | None, decimals: int) -> str:
    """``value`` with ``decimals`` decimals as every table prints it; "—" for a value that
    is missing or not finite (None in a record)."""
    return "—" if value is None else f"{value:.{decimals}f}"


def distances(means: NDArray, future: NDArray) -> NDArrayF64:
    """Euclidean distance of every predicted mean to the true position.

    Args:
        means: (N, K, T, 2) predicted positions, metres.
        future: (N, T, 2) true positions, metres.

    Returns:
        (N, K, T) distances d_ikt, metres.
    """
    diff = np.subtract(means, future[:, None], dtype=np.float64)
    np.square(diff, out=diff)
    out = np.add(diff[..., 0], diff[..., 1])
    return np.sqrt(out, out=out)


def min_ade(dists: NDArray, horizon_step: int) -> NDArrayF64:
    """(N,) min over modes of the mean distance over steps 1..h, metres.

    Args:
        dists: (N, K, T) distances, metres.
        horizon_step: h, 1-based.
    """
    return dists[:, :, :horizon_step].mean(axis=2).min(axis=1)


def min_fde(dists: NDArray, horizon_step: int) -> NDArrayF64:
    """(N,) min over modes of the distance at step h, metres.

    Args:
        dists: (N, K, T) distances, metres.
        horizon_step: h, 1-based.
    """
    return dists[:, :, horizon_step - 1].min(axis=1)


def pred_rms_sq(dists: NDArray, weights: NDArray, horizon_step: int) -> NDArrayF64:
    """(N,) squared distance at step h of the most probable mode (first on ties), m².

    Args:
        dists: (N, K, T) distances, metres.
        weights: (N, K) mode weights.
        horizon_step: h, 1-based.
    """
    best = np.argmax(weights, axis=1)
    chosen = np.take_along_axis(dists[:, :, horizon_step - 1], best[:, None], axis=1)[:, 0]
    return chosen * chosen


def _most_probable(dists: NDArray, weights: NDArray) -> NDArray:
    """(N, T) distances of each instance's most probable mode (first on ties), metres."""
    best = np.argmax(weights, axis=1)
    return np.take_along_axis(dists, best[:, None, None], axis=1)[:, 0]


def pred_ade(dists: NDArray, weights: NDArray, horizon_step: int) -> NDArrayF64:
    """(N,) mean distance over steps 1..h of the most probable mode, metres.

    Args:
        dists: (N, K, T) distances, metres.
        weights: (N, K) mode weights.
        horizon_step: h, 1-based.
    """
    return _most_probable(dists[:, :, :horizon_step], weights).mean(axis=1)


def pred_fde(dists: NDArray, weights: NDArray, horizon_step: int) -> NDArrayF64:
    """(N,) distance at step h of the most probable mode, metres.

    Args:
        dists: (N, K, T) distances, metres.
        weights: (N, K) mode weights.
        horizon_step: h, 1-based.
    """
    return _most_probable(dists[:, :, horizon_step - 1:horizon_step], weights)[:, 0]


def exp_rms_sq(dists: NDArray, weights: NDArray, horizon_step: int) -> NDArrayF64:
    """(N,) weight-expected squared distance at step h, sum_k pi_k d_kh², m².

    Args:
        dists: (N, K, T) distances, metres.
        weights: (N, K) mode weights summing to 1.
        horizon_step: h, 1-based.
    """
    at_h = dists[:, :, horizon_step - 1]
    return np.einsum("nk,nk,nk->n", weights, at_h, at_h)


def brier_min_fde(dists: NDArray, weights: NDArray, horizon_step: int) -> NDArrayF64:
    """(N,) distance at step h of the closest mode k°_i plus (1 - pi_{i k°_i})², the
    brier-minFDE of Argoverse 2: a closest mode given a low weight costs up to 1 (unitless,
    added to metres as Argoverse 2 does).

    Args:
        dists: (N, K, T) distances, metres.
        weights: (N, K) mode weights.
        horizon_step: h, 1-based.
    """
    at_h = dists[:, :, horizon_step - 1]
    closest = np.argmin(at_h, axis=1)[:, None]
    weight = np.take_along_axis(weights, closest, axis=1)[:, 0]
    return np.take_along_axis(at_h, closest, axis=1)[:, 0] + (1.0 - weight) ** 2


def miss(dists: NDArray, horizon_step: int, threshold_m: float = MISS_THRESHOLD_M) -> NDArrayF64:
    """(N,) 1.0 where the closest mode at step h is farther than ``threshold_m`` from the
    truth, else 0.0 (Argoverse 2's miss; its mean is the miss rate MR).

    Args:
        dists: (N, K, T) distances, metres.
        horizon_step: h, 1-based.
        threshold_m: miss distance, metres; a distance equal to it is not a miss.
    """
    return (min_fde(dists, horizon_step) > threshold_m).astype(np.float64)


def gaussian_log_density(errors: NDArray, covariances: NDArray) -> NDArrayF64:
    """(...) log density of 2-D Gaussians at the given errors, natural log of 1/m².

    Args:
        errors: (..., 2) true minus mean position, metres.
        covariances: (..., 2, 2) positive-definite covariances, m².
    """
    a, d = covariances[..., 0, 0], covariances[..., 1, 1]
    b, c = covariances[..., 0, 1], covariances[..., 1, 0]
    det = a * d - b * c
    ex, ey = errors[..., 0], errors[..., 1]
    along = a * ey - 0.5 * (b + c) * ex
    mahalanobis_sq = ex * ex / a + along * along / (a * det)
    return -_LOG_2PI - 0.5 * np.log(det) - 0.5 * mahalanobis_sq


def mixture_nll(
    means_h: NDArray, covariances_h: NDArray, weights: NDArray, future_h: NDArray
) -> NDArrayF64:
    """(N,) negative log-likelihood of the true position under a Gaussian mixture, nats.

    Args:
        means_h: (N, K, 2) mode means at one step, metres.
        covariances_h: (N, K, 2, 2) mode covariances at that step, m².
        weights: (N, K) non-negative mode weights summing to 1; zeros are allowed.
        future_h: (N, 2) true positions at that step, metres.
    """
    with np.errstate(divide="ignore"):
        log_terms = np.log(weights) + gaussian_log_density(
            future_h[:, None] - means_h, covariances_h
        )
    peak = log_terms.max(axis=1)
    # An all -inf row would give -inf - -inf = NaN; its likelihood is 0, so NLL = +inf.
    shift = np.where(np.isfinite(peak), peak, 0.0)
    total = np.exp(log_terms - shift[:, None]).sum(axis=1)
    with np.errstate(divide="ignore"):
        return -(shift + np.log(total))


def _single_mode(dists: NDArray) -> NDArray:
    if dists.shape[1] != 1:
        raise MetricInputError(
            f"unimodal metrics need distances with K = 1 mode, got shape {dists.shape}; "
            "use the multimodal metrics (minADE, minFDE, predRMS, expRMS) instead"
        )
    return dists


def ade(dists: NDArray, horizon_step: int) -> NDArrayF64:
    """(N,) mean distance over steps 1..h of a single prediction, metres.

    Args:
        dists: (N, 1, T) distances, metres.
        horizon_step: h, 1-based.
    """
    return min_ade(_single_mode(dists), horizon_step)


def fde(dists: NDArray, horizon_step: int) -> NDArrayF64:
    """(N,) distance at step h of a single prediction, metres.

    Args:
        dists: (N, 1, T) distances, metres.
        horizon_step: h, 1-based.
    """
    return min_fde(_single_mode(dists), horizon_step)


def rms_sq(dists: NDArray, horizon_step: int) -> NDArrayF64:
    """(N,) squared distance at step h of a single prediction, m².

    Args:
        dists: (N, 1, T) distances, metres.
        horizon_step: h, 1-based.
    """
    at_h = fde(dists, horizon_step)
    return at_h * at_h


def closest_mode(means_h: NDArray, future_h: NDArray) -> NDArray[np.int64]:
    """(N,) index k°_i of the mode closest to the true position (the first on ties).

    Args:
        means_h: (N, K, 2) mode means at one step, metres.
        future_h: (N, 2) true positions at that step, metres.
    """
    diff = np.subtract(means_h, future_h[:, None], dtype=np.float64)
    return np.argmin(np.einsum("nkc,nkc->nk", diff, diff), axis=1).astype(np.int64)


@dataclass(frozen=True)
class ReliabilityTable:
    """Reliability table of mode weights; see :func:`mode_calibration`.

    Attributes:
        count: (B,) int64 number of (instance, mode) pairs per weight bin.
        confidence: (B,) mean weight of the pairs of each bin, NaN for an empty bin.
        accuracy: (B,) fraction of the pairs of each bin whose mode is the closest one, NaN
            for an empty bin.
        ece: sum_b (n_b / N) |accuracy_b - confidence_b|; NaN without any pair.
    """

    count: NDArray[np.int64]
    confidence: NDArrayF64
    accuracy: NDArrayF64
    ece: float


def calibration_bins(
    weights: NDArray, closest: NDArray, bins: int = CALIBRATION_BINS
) -> tuple[NDArray[np.int64], NDArrayF64]:
    """The binning of :func:`mode_calibration`, for callers that sum the pairs themselves
    (per pedestrian, in the bootstrap).

    Args:
        weights: (N, K) mode weights in [0, 1], each row summing to 1.
        closest: (N,) index k°_i in 0..K-1 of the closest mode (see :func:`closest_mode`).
        bins: number of equal-width bins; bin b holds b/B <= pi < (b+1)/B, the last one
            also pi = 1.

    Returns:
        (N, K) int64 bin of every (instance, mode) pair, and (N, K) float64 1.0 where mode
        k is the instance's closest one, else 0.0.
    """
    weights = np.asarray(weights, dtype=np.float64)
    closest = np.asarray(closest)
    if weights.ndim != 2 or np.shape(closest) != weights.shape[:1]:
        raise MetricInputError(
            f"calibration needs (N, K) weights and (N,) closest-mode indices, got shapes "
            f"{weights.shape} and {np.shape(closest)}"
        )
    if closest.size and (closest.min() < 0 or closest.max() >= weights.shape[1]):
        raise MetricInputError(
            f"closest-mode indices must lie in 0..{weights.shape[1] - 1}, got "
            f"{closest.min()}..{closest.max()}"
        )
    index = np.clip(np.floor(weights * bins).astype(np.int64), 0, bins - 1)
    hit = (np.arange(weights.shape[1]) == closest[:, None]).astype(np.float64)
    return index, hit


def binned_ece(count: NDArray, weight_sum: NDArray, hit_sum: NDArray) -> NDArrayF64:
    """(...) ECE = sum_b |hit_sum_b - weight_sum_b| / sum_b count_b from per-bin sums, which
    is sum_b (n_b / N) |acc_b - conf_b|; NaN where there are no pairs.

    Args:
        count, weight_sum, hit_sum: (..., B) pairs, summed weights and summed hits per bin
            (any leading shape, e.g. one row per resample).
    """
    total = np.sum(count, axis=-1, dtype=np.float64)
    gap = np.abs(np.subtract(hit_sum, weight_sum, dtype=np.float64)).sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(total > 0, gap / np.where(total > 0, total, 1.0), np.nan)


def mode_calibration(
    weights: NDArray, closest: NDArray, bins: int = CALIBRATION_BINS
) -> ReliabilityTable:
    """Reliability of mode weights: every (instance, mode) pair binned by its weight pi_ik
    into ``bins`` equal-width bins over [0, 1], and per bin the mean weight (confidence)
    against the fraction of pairs whose mode is the closest one k°_i (accuracy);
    ECE = sum_b (n_b / N) |acc_b - conf_b| over the N = (instances) x K pairs.

    Args:
        weights: (N, K) mode weights in [0, 1], each row summing to 1.
        closest: (N,) index k°_i in 0..K-1 of the closest mode (see :func:`closest_mode`).
        bins: number of equal-width bins; bin b holds b/B <= pi < (b+1)/B, the last one
            also pi = 1.
    """
    index, hit = calibration_bins(weights, closest, bins)
    index = index.ravel()
    count = np.bincount(index, minlength=bins)
    weight_sum = np.bincount(
        index, weights=np.asarray(weights, dtype=np.float64).ravel(), minlength=bins)
    hit_sum = np.bincount(index, weights=hit.ravel(), minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        confidence, accuracy = weight_sum / count, hit_sum / count
    return ReliabilityTable(count, confidence, accuracy,
                            float(binned_ece(count, weight_sum, hit_sum)))


# --- metrics of a forecast ---------------------------------------------------------------


@dataclass(frozen=True)
class _Block:
    """One block of instances with their distances computed once."""

    dists: NDArrayF64
    means: NDArray
    covariances: NDArray | None
    weights: NDArray
    future: NDArray


_PER_INSTANCE = {
    "RMS": lambda blk, h: rms_sq(blk.dists, h),
    "ADE": lambda blk, h: ade(blk.dists, h),
    "FDE": lambda blk, h: fde(blk.dists, h),
    "predRMS": lambda blk, h: pred_rms_sq(blk.dists, blk.weights, h),
    "predADE": lambda blk, h: pred_ade(blk.dists, blk.weights, h),
    "predFDE": lambda blk, h: pred_fde(blk.dists, blk.weights, h),
    "minADE": lambda blk, h: min_ade(blk.dists, h),
    "minFDE": lambda blk, h: min_fde(blk.dists, h),
    "expRMS": lambda blk, h: exp_rms_sq(blk.dists, blk.weights, h),
    "NLL": lambda blk, h: mixture_nll(
        blk.means[:, :, h - 1], blk.covariances[:, :, h - 1], blk.weights, blk.future[:, h - 1]
    ),
    "brier-minFDE": lambda blk, h: brier_min_fde(blk.dists, blk.weights, h),
    "MR": lambda blk, h: miss(blk.dists, h),
}


def metric_names(forecast: Forecast) -> tuple[str, ...]:
    """The metrics that apply to ``forecast``, in :data:`METRICS` order: RMS, ADE and FDE for
    a unimodal forecast (K = 1, no covariances); otherwise predRMS, predADE, predFDE,
    minADE, minFDE, expRMS, NLL when it has covariances, brier-minFDE and MR."""
    if forecast.is_unimodal:
        return UNIMODAL_METRICS
    if forecast.covariances is None:
        return tuple(name for name in MULTIMODAL_METRICS if name != "NLL")
    return MULTIMODAL_METRICS


def per_instance(
    forecast: Forecast, future: NDArray, horizon_steps: Sequence[int]
) -> dict[str, dict[int, NDArrayF64]]:
    """Per-instance contributions of every applicable metric at every horizon step.

    Args:
        forecast: means (N, K, T, 2) metres, covariances (N, K, T, 2, 2) m² or None,
            weights (N, K).
        future: (N, T, 2) true positions, metres.
        horizon_steps: 1-based future steps, each in 1..T.

    Returns:
        metric -> horizon step -> (N,) values: squared distances (m²) for "rms" metrics,
        the per-instance value itself for "mean" metrics; see the module docstring.
    """
    steps = _checked_steps(forecast, future, horizon_steps)
    names = metric_names(forecast)
    count, modes, length = forecast.means.shape[:3]
    out = {name: {h: np.empty(count) for h in steps} for name in names}
    chunk = max(1, _CHUNK_VALUES // (2 * modes * length))
    for start in range(0, count, chunk):
        rows = slice(start, start + chunk)
        # Scores are float64 whatever the forecast's floating dtype; float64 is not copied.
        means, fut, weights = (
            np.asarray(a[rows], dtype=np.float64)
            for a in (forecast.means, future, forecast.weights)
        )
        cov = forecast.covariances
        cov = None if cov is None else np.asarray(cov[rows], dtype=np.float64)
        block = _Block(distances(means, fut), means, cov, weights, fut)
        for name in names:
            for h in steps:
                out[name][h][rows] = _PER_INSTANCE[name](block, h)
    return out


def aggregate(metric: str, values: NDArray) -> float:
    """Combine (N,) per-instance contributions into the metric: their mean, or the square
    root of their mean for "rms" metrics (whose contributions are squared distances, m²)."""
    info = _info(metric)
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1 or values.size == 0:
        raise MetricInputError(
            f"{metric}: expected a non-empty (N,) array of per-instance values, "
            f"got shape {values.shape}"
        )
    mean = float(values.mean())
    return float(np.sqrt(mean)) if info.aggregate == "rms" else mean


def summarize(
    forecast: Forecast, future: NDArray, horizon_steps: Sequence[int]
) -> dict[str, dict[int, float]]:
    """Every applicable metric at every horizon step, e.g. ``summarize(...)["NLL"][30]``.

    Args:
        forecast: means (N, K, T, 2) metres, covariances (N, K, T, 2, 2) m² or None,
            weights (N, K); N >= 1.
        future: (N, T, 2) true positions, metres.
        horizon_steps: 1-based future steps, each in 1..T.

    Returns:
        metric -> horizon step -> value (metres; nats for NLL; a fraction for MR), see
        :data:`METRICS`.
    """
    values = per_instance(forecast, future, horizon_steps)
    return {
        name: {h: aggregate(name, v) for h, v in by_step.items()}
        for name, by_step in values.items()
    }


def _info(metric: str) -> MetricInfo:
    try:
        return METRICS[metric]
    except KeyError:
        close = difflib.get_close_matches(metric, METRICS, n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        raise MetricInputError(
            f"unknown metric {metric!r}; {hint}available: {', '.join(METRICS)}"
        ) from None


def _checked_steps(
    forecast: Forecast, future: NDArray, horizon_steps: Sequence[int]
) -> tuple[int, ...]:
    """Check that the arrays fit together; return the horizon steps as distinct ints."""
    length = _check_shapes(forecast, future)
    if len(horizon_steps) == 0:
        raise MetricInputError("no horizon steps given; pass 1-based future steps such as 10")
    steps = []
    for h in horizon_steps:
        try:
            step = None if isinstance(h, bool) else operator.index(h)
        except TypeError:
            step = None
        if step is None or not 1 <= step <= length:
            raise MetricInputError(
                f"horizon step {h!r} is out of range: expected an integer future step "
                f"in 1..{length} (1-based)"
            )
        if step not in steps:
            steps.append(step)
    return tuple(steps)


def _check_shapes(forecast: Forecast, future: NDArray) -> int:
    """Raise unless means, weights, covariances and future agree; return T."""
    means = np.asarray(forecast.means)
    if means.ndim != 4 or means.shape[3] != 2 or means.shape[1] == 0:
        raise MetricInputError(
            f"forecast means must be (N, K, T, 2) with K >= 1, got shape {means.shape}"
        )
    count, modes, length = means.shape[:3]
    if np.shape(future) != (count, length, 2):
        raise MetricInputError(
            f"future must be (N, T, 2) = ({count}, {length}, 2) to match the forecast means "
            f"{means.shape}, got shape {np.shape(future)}"
        )
    if np.shape(forecast.weights) != (count, modes):
        raise MetricInputError(
            f"forecast weights must be (N, K) = ({count}, {modes}), "
            f"got shape {np.shape(forecast.weights)}"
        )
    cov = forecast.covariances
    if cov is not None and np.shape(cov) != (count, modes, length, 2, 2):
        raise MetricInputError(
            f"forecast covariances must be (N, K, T, 2, 2) = ({count}, {modes}, {length}, 2, 2), "
            f"got shape {np.shape(cov)}"
        )
    return length


# --- bootstrap intervals and paired comparison -------------------------------------------


def bootstrap_ci(
    metric: str,
    values: NDArray,
    *,
    resamples: int = 1000,
    seed: int = 0,
    level: float = 0.95,
) -> tuple[float, float]:
    """Percentile bootstrap interval of ``metric`` over instances.

    Calls with the same N, resamples and seed use the same resampled instances (for every
    metric and horizon), drawn once and kept for the next call while they are small
    (:data:`_CACHED_COUNTS_BYTES`), so scoring many metrics costs little more than one.

    Args:
        metric: a name in :data:`METRICS`.
        values: (N,) per-instance contributions from :func:`per_instance`.
        resamples: number of resamples of the N instances, drawn with replacement.
        seed: seed of the numpy Generator; the same seed gives the same resamples.
        level: coverage of the interval, in (0, 1).

    Returns:
        (low, high) in the metric's unit.
    """
    stats = _resampled_stats(metric, [values], resamples, seed)
    return percentile_interval(stats[0], level)


def paired_bootstrap(
    metric: str,
    values_a: NDArray,
    values_b: NDArray,
    *,
    resamples: int = 1000,
    seed: int = 0,
    level: float = 0.95,
) -> tuple[float, float, float]:
    """Difference of ``metric`` between predictors A and B on the same instances, with a
    paired percentile bootstrap interval (the same resampled instances for A and B).

    Args:
        metric: a name in :data:`METRICS`; for a stand-in pair (e.g. expRMS of A against
            RMS of B) either name, as both aggregate the same way.
        values_a: (N,) per-instance contributions of A.
        values_b: (N,) per-instance contributions of B, instance for instance.
        resamples, seed, level: as in :func:`bootstrap_ci`.

    Returns:
        (aggregate(A) - aggregate(B), low, high) in the metric's unit.
    """
    if np.shape(values_a) != np.shape(values_b):
        raise MetricInputError(
            f"{metric}: paired values must cover the same instances, got shapes "
            f"{np.shape(values_a)} and {np.shape(values_b)}"
        )
    stats_a, stats_b = _resampled_stats(metric, [values_a, values_b], resamples, seed)
    low, high = percentile_interval(stats_a - stats_b, level)
    return aggregate(metric, values_a) - aggregate(metric, values_b), low, high


def _resampled_stats(
    metric: str, columns: Sequence[NDArray], resamples: int, seed: int
) -> list[NDArrayF64]:
    """(R,) statistic of ``metric`` on each of R resamples of the N instances, per (N,)
    column, the same resamples for every column."""
    info = _info(metric)
    arrays = [np.ascontiguousarray(v, dtype=np.float64) for v in columns]
    count = len(arrays[0])
    if count == 0 or any(a.shape != (count,) for a in arrays):
        raise MetricInputError(
            f"{metric}: bootstrap needs non-empty (N,) per-instance values, "
            f"got shape {', '.join(str(a.shape) for a in arrays)}"
        )
    if resamples < 1:
        raise MetricInputError(f"resamples must be at least 1, got {resamples}")
    means = [np.empty(resamples) for _ in arrays]
    for start, block in _count_blocks(count, resamples, seed):
        # One matrix-vector product per column, so equal columns give equal means exactly.
        for out, array in zip(means, arrays, strict=True):
            out[start : start + len(block)] = block @ array
    for out in means:
        out /= count
        if info.aggregate == "rms":
            np.sqrt(out, out=out)
    return means


def _count_blocks(count: int, resamples: int, seed: int) -> Iterator[tuple[int, NDArrayF64]]:
    """(first resample, (r, N) float64 block) of how often each instance is drawn in each
    resample; blocks are small enough to stay in cache while each column is multiplied."""
    cached = _cached_counts(count, resamples, seed)
    blocks = _drawn_blocks(count, resamples, seed) if cached is None else cached
    start = 0
    for block in blocks:
        yield start, block.astype(np.float64)
        start += len(block)


@functools.lru_cache(maxsize=2)
def _cached_counts(count: int, resamples: int, seed: int) -> tuple[NDArray[np.uint8], ...] | None:
    """The blocks of `_drawn_blocks` as read-only uint8, or None when they would take more
    than :data:`_CACHED_COUNTS_BYTES` (or, never seen, a count passes 255)."""
    if resamples * count > _CACHED_COUNTS_BYTES:
        return None
    blocks = []
    for drawn in _drawn_blocks(count, resamples, seed):
        if drawn.max() > np.iinfo(np.uint8).max:
            return None
        block = drawn.astype(np.uint8)
        block.flags.writeable = False
        blocks.append(block)
    return tuple(blocks)


def _drawn_blocks(count: int, resamples: int, seed: int) -> Iterator[NDArray[np.int64]]:
    """(r, N) blocks of resamples: how often each of N instances is drawn, uniformly with
    replacement, in each resample; the seeded stream gives the same draws every time."""
    rng = np.random.default_rng(seed)
    rows = max(1, _RESAMPLE_CHUNK_VALUES // count)
    for start in range(0, resamples, rows):
        r = min(rows, resamples - start)
        picks = rng.integers(0, count, size=(r, count))
        picks += np.arange(r)[:, None] * count
        yield np.bincount(picks.ravel(), minlength=r * count).reshape(r, count)


def percentile_interval(stats: NDArray, level: float) -> tuple[float, float]:
    """(low, high): the (1 - level)/2 and (1 + level)/2 quantiles of (R,) resampled
    statistics, the percentile interval every bootstrap here reports."""
    if not 0.0 < level < 1.0:
        raise MetricInputError(f"confidence level must be in (0, 1), got {level}")
    tail = (1.0 - level) / 2.0
    low, high = np.quantile(stats, [tail, 1.0 - tail])
    return float(low), float(high)

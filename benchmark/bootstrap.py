"""Two-level paired bootstrap of DESIGN §6: intervals and verdicts over training seeds and
pedestrians, computed through per-pedestrian sums.

Stride-1 windows of one pedestrian overlap and their errors are correlated, and two
trainings of one predictor differ; an interval that resamples instances independently
from one training leaves out both. Here each of R resamples draws

- the evaluation set's P pedestrians with replacement (each drawn pedestrian brings all its
  instances, as often as it is drawn): the (R, P) count matrix W, and
- a side's S training seeds with replacement: the (R, S) count matrix C (rows sum to S).

For per-instance contributions v_si of seed s and instance i (metrics.per_instance), with
g_sp = sum of v_si over pedestrian p's instances and n_p its instance count, resample r has

    mean_rs = sum_p W_rp g_sp / sum_p W_rp n_p          (rms: its square root)
    stat_r  = (1/S) sum_s C_rs mean_rs                  (the drawn seeds' average)

so a resample costs one (R, P) x (P, S) matrix product, whatever N is. The point value is
the seeds' mean of the metric over all instances. The interval is the percentile interval
of stat_r (metrics.percentile_interval).

One :class:`Draws` holds W for one evaluation set and is shared by every cell (metric x
horizon) and both sides of a comparison: the same resampled pedestrians on both sides is
the paired part. Seed draws belong to a side: sides paired by seed index (one predictor
requires the other, equal seed counts) share one C; other sides take their own
(:meth:`Draws.with_seeds`). A side with one seed (or a deterministic predictor, whose one
record counts as every seed) has no training variance in its interval.

``draw(np.arange(N), 1)`` (one pedestrian per instance) gives the older iid interval over
instances (``--resample instances``); it draws the same resamples as
metrics.bootstrap_ci with the same seed.

Verdicts: the p-value of a paired difference d is two-sided from the bootstrap standard
error se of d (the standard deviation of the R resampled differences), p = erfc(|d| / (se
sqrt 2)), a normal approximation. A percentile p-value (the share of resampled differences
on the other side of 0) is never below 2 / (R + 1), about 0.001 for R = 2,000, so it could
never pass Holm's smallest threshold 0.05 / m once m > 50 (a compare prints about 81
cells); the SE-based p-value has no such floor. Verdicts over the m cells of one
comparison are Holm-adjusted (:func:`holm`).

ECE is no mean of per-instance values; it is resampled through per-pedestrian per-bin sums
(pairs, summed weights, summed hits) with the binning of metrics.mode_calibration.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

from benchmark.metrics import (
    CALIBRATION_BINS,
    MetricInputError,
    binned_ece,
    calibration_bins,
    mode_calibration,
    percentile_interval,
)
from benchmark.protocol import NDArrayF64

Aggregate = Literal["mean", "rms"]

#: Resamples of a comparison, a record's interval and the leaderboard (DESIGN §6).
RESAMPLES = 2000
#: Below this many pedestrians a cell is shown but never called better or worse (DESIGN §6).
MIN_PEDESTRIANS = 20
#: Significance level of a Holm-adjusted verdict.
ALPHA = 0.05
#: Pedestrian counts converted to float64 at a time: (r, P) blocks of about 2 MB.
_BLOCK_VALUES = 262_144
#: Largest (R, P) float64 copy of the pedestrian counts a Draws keeps for its products,
#: bytes (2,000 x 600 pedestrians: 9.6 MB); larger ones (iid over instances) use blocks.
_DENSE_BYTES = 64 * 2**20


@dataclass(frozen=True)
class Draws:
    """Resampled pedestrians of one evaluation set and resampled seeds of one side.

    Attributes:
        group: (N,) int64 pedestrian index 0..P-1 of each instance (ids in sorted order).
        sizes: (P,) int64 instances of each pedestrian.
        pedestrian_counts: (R, P) unsigned ints, read-only: times pedestrian p is drawn in
            resample r (W; each row sums to P).
        totals: (R,) float64 instances in each resample, W @ sizes.
        seed_counts: (R, S) int64, read-only: times seed s is drawn in resample r (C; each
            row sums to S).
        seed: seed of the generators the draws came from.
    """

    group: NDArray[np.int64]
    sizes: NDArray[np.int64]
    pedestrian_counts: NDArray[np.unsignedinteger]
    totals: NDArrayF64
    seed_counts: NDArray[np.int64]
    seed: int

    @property
    def instances(self) -> int:
        """N, the instances of the evaluation set."""
        return len(self.group)

    @property
    def pedestrians(self) -> int:
        """P, the pedestrians of the evaluation set."""
        return len(self.sizes)

    @property
    def seeds(self) -> int:
        """S, the seeds of the side these seed draws belong to."""
        return self.seed_counts.shape[1]

    @property
    def resamples(self) -> int:
        """R."""
        return len(self.totals)

    def with_seeds(self, seeds: int, stream: int = 1) -> Draws:
        """The same pedestrian draws with seed draws of their own for a side of ``seeds``
        seeds; ``stream`` (>= 1, one per side) keeps the sides' seed draws independent of
        each other and of :func:`draw`'s (stream 0)."""
        if stream < 1:
            raise MetricInputError(f"seed stream must be at least 1 (0 is draw's), got {stream}")
        return replace(self, seed_counts=_seed_counts(seeds, self.resamples, self.seed, stream))

    @functools.cached_property
    def _dense_counts(self) -> NDArrayF64 | None:
        """(R, P) float64 pedestrian counts, or None above :data:`_DENSE_BYTES`."""
        if self.pedestrian_counts.size * 8 > _DENSE_BYTES:
            return None
        return self.pedestrian_counts.astype(np.float64)


class Interval(NamedTuple):
    """A statistic and its percentile interval, in the metric's unit."""

    value: float
    low: float
    high: float


class Paired(NamedTuple):
    """A paired comparison of sides A and B on the same resampled pedestrians.

    Attributes:
        value_a, value_b: each side's point value (mean over its seeds).
        difference: value_a - value_b.
        low, high: percentile interval of the resampled differences.
        p: two-sided p-value of difference = 0 from the bootstrap standard error.
        se: bootstrap standard error of the difference.
    """

    value_a: float
    value_b: float
    difference: float
    low: float
    high: float
    p: float
    se: float


def draw(groups: NDArray, seeds: int = 1, resamples: int = RESAMPLES, seed: int = 0) -> Draws:
    """Draw R resamples of the pedestrians of one evaluation set, and of one side's seeds.

    Args:
        groups: (N,) pedestrian id of each instance, any sortable dtype (nuScenes
            instance tokens, ETH/UCY ids); ``np.arange(N)`` resamples instances (iid).
        seeds: S, the seeds of the side (1 for one record or a deterministic predictor).
        resamples: R, at least 2 (the standard error needs two).
        seed: seed of the numpy Generators; the same arguments give the same draws.
    """
    groups = np.asarray(groups)
    if groups.ndim != 1 or groups.size == 0:
        raise MetricInputError(
            f"draw needs a non-empty (N,) array of pedestrian ids, got shape {groups.shape}")
    if resamples < 2:
        raise MetricInputError(f"resamples must be at least 2, got {resamples}")
    ids, group = np.unique(groups, return_inverse=True)
    count = len(ids)
    sizes = np.bincount(group, minlength=count).astype(np.int64)
    rng = np.random.default_rng(seed)
    blocks, totals = [], []
    rows = max(1, _BLOCK_VALUES // count)
    for start in range(0, resamples, rows):
        r = min(rows, resamples - start)
        picks = rng.integers(0, count, size=(r, count))
        picks += np.arange(r)[:, None] * count
        drawn = np.bincount(picks.ravel(), minlength=r * count).reshape(r, count)
        totals.append(drawn @ sizes)
        # counts of one pedestrian in one resample are small: kept compact, as uint8 nearly always
        blocks.append(drawn.astype(np.min_scalar_type(int(drawn.max()))))
    counts = np.concatenate(blocks)
    group = group.astype(np.int64)
    total = np.concatenate(totals).astype(np.float64)
    for array in (counts, group, sizes, total):
        array.flags.writeable = False
    return Draws(group, sizes, counts, total, _seed_counts(seeds, resamples, seed, 0), seed)


def interval(
    aggregate: Aggregate, values: NDArray, draws: Draws, *, level: float = 0.95
) -> Interval:
    """The metric over seeds and pedestrians with its two-level percentile interval.

    Args:
        aggregate: "mean", or "rms" for contributions that are squared distances (m²);
            metrics.METRICS[name].aggregate.
        values: (S, N) per-seed per-instance contributions (metrics.per_instance), rows
            in the seed order of ``draws.seed_counts``; (N,) for one seed.
        draws: this evaluation set's draws with this side's seed draws.
        level: coverage of the interval, in (0, 1).

    Returns:
        (value, low, high): value is the seeds' mean of the metric over all N instances.
    """
    return intervals([aggregate], [values], draws, level=level)[0]


def intervals(
    aggregates: Sequence[Aggregate], values: Sequence[NDArray], draws: Draws, *,
    level: float = 0.95,
) -> list[Interval]:
    """:func:`interval` for many cells (metric x horizon) of one evaluation set at once:
    one matrix product for all of them, which is what makes a whole table cheap.

    Args:
        aggregates: C aggregations, one per cell.
        values: C arrays (S, N), one per cell, as in :func:`interval`.
        draws, level: as in :func:`interval`.
    """
    stats = _statistics([(a, v, draws) for a, v in zip(aggregates, values, strict=True)])
    return [Interval(value, *percentile_interval(resampled, level)) for value, resampled in stats]


def paired(
    aggregate: Aggregate, a: NDArray, b: NDArray, draws: Draws, draws_b: Draws | None = None,
    *, level: float = 0.95,
) -> Paired:
    """A - B on the same resampled pedestrians, with its interval and p-value.

    Args:
        aggregate: as in :func:`interval`; for a stand-in pair (expRMS against RMS) either
            side's, as they aggregate alike.
        a: (Sa, N) per-seed per-instance contributions of A, instance for instance with b.
        b: (Sb, N) the same for B.
        draws: the evaluation set's draws with A's seed draws.
        draws_b: B's seed draws on the same pedestrian draws (``draws.with_seeds(Sb)``);
            None: B is paired with A by seed index (Sa = Sb) and shares A's seed draws.
        level: coverage of the interval, in (0, 1).
    """
    return paired_cells([aggregate], [a], [b], draws, draws_b, level=level)[0]


def paired_cells(
    aggregates: Sequence[Aggregate], a: Sequence[NDArray], b: Sequence[NDArray],
    draws: Draws, draws_b: Draws | None = None, *, level: float = 0.95,
) -> list[Paired]:
    """:func:`paired` for many cells (metric x horizon) of one evaluation set at once, in
    one matrix product.

    Args:
        aggregates: C aggregations, one per cell.
        a, b: C arrays (Sa, N) and C arrays (Sb, N), one per cell, as in :func:`paired`.
        draws, draws_b, level: as in :func:`paired`.
    """
    draws_b = _side_b(draws, draws_b)
    columns = []
    for aggregate, va, vb in zip(aggregates, a, b, strict=True):
        columns += [(aggregate, va, draws), (aggregate, vb, draws_b)]
    stats = _statistics(columns)
    return [_paired(*stats[2 * c], *stats[2 * c + 1], level) for c in range(len(aggregates))]


def ece_interval(
    weights: Sequence[NDArray], closest: NDArray, draws: Draws, *,
    bins: int = CALIBRATION_BINS, level: float = 0.95,
) -> Interval:
    """ECE of the mode weights (metrics.mode_calibration) over seeds and pedestrians, with
    its two-level percentile interval; each resample bins the drawn pedestrians' pairs.

    Args:
        weights: S arrays (N, K) of mode weights, one per seed (K may differ by seed).
        closest: (S, N) int index of each instance's closest mode per seed
            (metrics.closest_mode at the calibration horizon).
        draws: this evaluation set's draws with this side's seed draws.
        bins: equal-width weight bins over [0, 1].
        level: coverage of the interval, in (0, 1).

    Returns:
        (value, low, high): value is the seeds' mean ECE, mode_calibration's ECE for one seed.
    """
    value, stats = _ece_statistics(weights, closest, draws, bins)
    return Interval(value, *percentile_interval(stats, level))


def paired_ece(
    weights_a: Sequence[NDArray], closest_a: NDArray, weights_b: Sequence[NDArray],
    closest_b: NDArray, draws: Draws, draws_b: Draws | None = None, *,
    bins: int = CALIBRATION_BINS, level: float = 0.95,
) -> Paired:
    """ECE of A - ECE of B on the same resampled pedestrians; arguments as in
    :func:`ece_interval` per side and ``draws_b`` as in :func:`paired`."""
    draws_b = _side_b(draws, draws_b)
    value_a, stats_a = _ece_statistics(weights_a, closest_a, draws, bins)
    value_b, stats_b = _ece_statistics(weights_b, closest_b, draws_b, bins)
    return _paired(value_a, stats_a, value_b, stats_b, level)


def holm(p: NDArray) -> NDArrayF64:
    """(m,) Holm–Bonferroni step-down adjusted p-values, in the order given.

    With p sorted ascending, p_(1) <= ... <= p_(m), adjusted_(i) = max_{j<=i} min(1,
    (m - j + 1) p_(j)); a cell is significant at level alpha when its adjusted p-value is
    at most alpha, which controls the chance of any false verdict among the m at alpha.

    Args:
        p: (m,) p-values in [0, 1], one per cell of one comparison.
    """
    p = np.asarray(p, dtype=np.float64)
    if p.ndim != 1 or not np.all((p >= 0.0) & (p <= 1.0)):
        raise MetricInputError(
            f"holm needs an (m,) array of p-values in [0, 1], got shape {p.shape}"
            + ("" if p.ndim != 1 else f" with values {p.min()}..{p.max()}"))
    m = len(p)
    order = np.argsort(p, kind="stable")
    scaled = np.minimum(1.0, (m - np.arange(m)) * p[order])
    out = np.empty(m)
    out[order] = np.maximum.accumulate(scaled)
    return out


def holm_significant(p: NDArray, alpha: float = ALPHA) -> NDArray[np.bool_]:
    """(m,) True where a cell's Holm-adjusted p-value (:func:`holm`) is at most ``alpha``."""
    return holm(p) <= alpha


# --- internals ---------------------------------------------------------------------------


def _seed_counts(seeds: int, resamples: int, seed: int, stream: int) -> NDArray[np.int64]:
    """(R, S) read-only counts of S seeds drawn with replacement, from its own stream."""
    if seeds < 1:
        raise MetricInputError(f"a side needs at least 1 seed, got {seeds}")
    rng = np.random.default_rng([seed, 1 + stream])
    counts = rng.multinomial(seeds, np.full(seeds, 1.0 / seeds), size=resamples)
    counts = counts.astype(np.int64)
    counts.flags.writeable = False
    return counts


def _side_b(draws: Draws, draws_b: Draws | None) -> Draws:
    """B's draws: A's when None (paired by seed index), else checked to share A's pedestrians."""
    if draws_b is None:
        return draws
    same = (draws.pedestrian_counts is draws_b.pedestrian_counts
            and draws.group is draws_b.group) or (
        np.array_equal(draws.group, draws_b.group)
        and np.array_equal(draws.pedestrian_counts, draws_b.pedestrian_counts))
    if not same:
        raise MetricInputError(
            "paired sides must share one pedestrian draw; make B's draws with "
            "draws.with_seeds(seeds)")
    return draws_b


def _resampled_sums(draws: Draws, sums: NDArrayF64) -> NDArrayF64:
    """(R, C) W @ sums for (P, C) per-pedestrian sums, in float64 blocks of resamples."""
    dense = draws._dense_counts
    if dense is not None:
        return dense @ sums
    counts = draws.pedestrian_counts
    out = np.empty((draws.resamples, sums.shape[1]))
    rows = max(1, _BLOCK_VALUES // draws.pedestrians)
    for start in range(0, draws.resamples, rows):
        out[start:start + rows] = counts[start:start + rows].astype(np.float64) @ sums
    return out


def _checked_values(values: NDArray, draws: Draws) -> NDArrayF64:
    array = np.asarray(values, dtype=np.float64)
    array = array[None] if array.ndim == 1 else array
    if array.shape != (draws.seeds, draws.instances):
        raise MetricInputError(
            f"values must be (S, N) = ({draws.seeds}, {draws.instances}) to match the draws "
            f"(seeds, instances), got shape {np.shape(values)}")
    return array


def _statistics(
    columns: Sequence[tuple[Aggregate, NDArray, Draws]]
) -> list[tuple[float, NDArrayF64]]:
    """(point value, (R,) resampled statistic) per (aggregate, (S, N) values, draws)
    column; every column shares the first one's pedestrian draws, and one matrix product
    covers them all."""
    first = columns[0][2]
    arrays = []
    for aggregate, values, draws in columns:
        if aggregate not in ("mean", "rms"):
            raise MetricInputError(f"aggregate must be 'mean' or 'rms', got {aggregate!r}")
        arrays.append(_checked_values(values, draws))
    sums = np.empty((first.pedestrians, sum(len(array) for array in arrays)))
    column = 0
    for array in arrays:
        for row in array:
            sums[:, column] = np.bincount(first.group, weights=row, minlength=first.pedestrians)
            column += 1
    means = _resampled_sums(first, sums)
    means /= first.totals[:, None]
    # every pedestrian once: the mean over all N instances, from the sums already made
    overall = sums.sum(axis=0) / first.instances
    out, column = [], 0
    for (aggregate, _, draws), array in zip(columns, arrays, strict=True):
        per_seed = overall[column:column + len(array)]
        resampled = means[:, column:column + len(array)]
        column += len(array)
        if aggregate == "rms":
            per_seed, resampled = np.sqrt(per_seed), np.sqrt(resampled)
        stats = (resampled * draws.seed_counts).sum(axis=1) / draws.seeds
        out.append((float(per_seed.mean()), stats))
    return out


def _ece_statistics(
    weights: Sequence[NDArray], closest: NDArray, draws: Draws, bins: int
) -> tuple[float, NDArrayF64]:
    """(seeds' mean ECE, (R,) resampled statistic) from per-pedestrian per-bin sums."""
    closest = np.asarray(closest)
    closest = closest[None] if closest.ndim == 1 else closest
    if len(weights) != draws.seeds or closest.shape != (draws.seeds, draws.instances):
        raise MetricInputError(
            f"ECE needs {draws.seeds} (N, K) weight arrays and ({draws.seeds}, "
            f"{draws.instances}) closest modes to match the draws, got {len(weights)} and "
            f"shape {closest.shape}")
    cells = draws.pedestrians * bins
    sums = []
    for w, near in zip(weights, closest, strict=True):
        if np.shape(w)[:1] != (draws.instances,):
            raise MetricInputError(
                f"weights must be (N, K) with N = {draws.instances}, got shape {np.shape(w)}")
        index, hit = calibration_bins(w, near, bins)
        key = (draws.group[:, None] * bins + index).ravel()
        sums += [np.bincount(key, weights=x, minlength=cells).reshape(draws.pedestrians, bins)
                 for x in (None, np.asarray(w, dtype=np.float64).ravel(), hit.ravel())]
    resampled = _resampled_sums(draws, np.concatenate(sums, axis=1))
    per_bin = resampled.reshape(draws.resamples, draws.seeds, 3, bins)
    ece = binned_ece(per_bin[:, :, 0], per_bin[:, :, 1], per_bin[:, :, 2])
    stats = (ece * draws.seed_counts).sum(axis=1) / draws.seeds
    value = float(np.mean([mode_calibration(w, near, bins).ece
                           for w, near in zip(weights, closest, strict=True)]))
    return value, stats


def _paired(value_a: float, stats_a: NDArrayF64, value_b: float, stats_b: NDArrayF64,
            level: float) -> Paired:
    differences = stats_a - stats_b
    difference = value_a - value_b
    se = float(np.std(differences, ddof=1))
    if se > 0.0:
        p = math.erfc(abs(difference) / (se * math.sqrt(2.0)))
    else:
        p = 0.0 if difference != 0.0 else 1.0
    low, high = percentile_interval(differences, level)
    return Paired(value_a, value_b, difference, low, high, p, se)

"""Two-level paired bootstrap (DESIGN §6): behaviour with numbers, the definition written
plainly, Holm, ECE, and the error cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmark import bootstrap, metrics
from benchmark.metrics import MetricInputError


def normal_width(sd: float, n: int) -> float:
    """Width of a 95 % normal-theory interval of a mean of n values of spread sd."""
    return 2 * 1.959964 * sd / math.sqrt(n)


def width(result) -> float:
    return result.high - result.low


@pytest.fixture
def errors() -> np.ndarray:
    """(N,) skewed per-instance errors, metres."""
    return np.random.default_rng(42).gamma(2.0, 0.3, size=2000)


# --- draws -------------------------------------------------------------------------------


def test_draws_resample_pedestrians_and_seeds() -> None:
    groups = np.array(["b", "a", "b", "c", "a", "b"])  # ids of any sortable kind
    draws = bootstrap.draw(groups, seeds=3, resamples=500, seed=1)
    assert (draws.instances, draws.pedestrians, draws.seeds, draws.resamples) == (6, 3, 3, 500)
    np.testing.assert_array_equal(draws.group, [1, 0, 1, 2, 0, 1])
    np.testing.assert_array_equal(draws.sizes, [2, 3, 1])
    np.testing.assert_array_equal(draws.pedestrian_counts.sum(axis=1), 3)
    np.testing.assert_array_equal(draws.seed_counts.sum(axis=1), 3)
    np.testing.assert_array_equal(draws.totals, draws.pedestrian_counts @ draws.sizes)
    # each pedestrian and each seed is drawn once per resample on average
    assert draws.pedestrian_counts.mean() == pytest.approx(1.0, abs=0.05)
    assert draws.seed_counts.mean() == pytest.approx(1.0, abs=0.05)


def test_same_seed_same_draws_other_seed_other(errors: np.ndarray) -> None:
    groups = np.arange(len(errors)) // 4
    first = bootstrap.draw(groups, 2, seed=3)
    again = bootstrap.draw(groups, 2, seed=3)
    np.testing.assert_array_equal(first.pedestrian_counts, again.pedestrian_counts)
    np.testing.assert_array_equal(first.seed_counts, again.seed_counts)
    values = np.stack([errors, errors + 0.1])
    assert bootstrap.interval("mean", values, first) == bootstrap.interval("mean", values, again)
    assert bootstrap.interval("mean", values, bootstrap.draw(groups, 2, seed=4)) != \
        bootstrap.interval("mean", values, first)


def test_other_sides_seed_draws_are_their_own_on_the_same_pedestrians() -> None:
    draws = bootstrap.draw(np.arange(50) // 5, seeds=3, seed=0)
    other = draws.with_seeds(3)
    assert other.pedestrian_counts is draws.pedestrian_counts
    assert not np.array_equal(other.seed_counts, draws.seed_counts)
    np.testing.assert_array_equal(draws.with_seeds(3).seed_counts, other.seed_counts)
    assert draws.with_seeds(5).seeds == 5


# --- intervals ---------------------------------------------------------------------------


@pytest.mark.parametrize(("aggregate", "metric"), [("mean", "minADE"), ("rms", "expRMS")])
def test_one_pedestrian_per_instance_is_the_iid_bootstrap(errors, aggregate, metric) -> None:
    # --resample instances: the same resamples as metrics.bootstrap_ci with the same seed
    draws = bootstrap.draw(np.arange(len(errors)), 1, resamples=1000, seed=5)
    got = bootstrap.interval(aggregate, errors, draws, level=0.9)
    assert got.value == pytest.approx(metrics.aggregate(metric, errors), rel=1e-12)
    want = metrics.bootstrap_ci(metric, errors, resamples=1000, seed=5, level=0.9)
    np.testing.assert_allclose((got.low, got.high), want, rtol=1e-12)


def test_one_pedestrian_per_instance_width_matches_normal_theory() -> None:
    values = np.random.default_rng(0).normal(3.0, 1.0, size=4000)
    got = bootstrap.interval("mean", values, bootstrap.draw(np.arange(4000)))
    assert got.low < values.mean() < got.high
    assert width(got) == pytest.approx(normal_width(values.std(), 4000), rel=0.1)


def test_duplicated_windows_leave_the_pedestrian_interval_unchanged() -> None:
    # 300 pedestrians of 3 windows each; then every window repeated 10 times, as stride-1
    # windows of one person repeat nearly the same error: by pedestrian the interval stays,
    # by instance it shrinks by about sqrt(10) although nothing new was observed
    rng = np.random.default_rng(1)
    person = rng.normal(1.0, 0.5, size=300)
    values = np.repeat(person, 3) + rng.normal(0.0, 0.2, size=900)
    groups = np.repeat(np.arange(300), 3)
    copies = np.repeat(values, 10), np.repeat(groups, 10)
    by_person = bootstrap.interval("mean", values, bootstrap.draw(groups))
    by_person_copies = bootstrap.interval("mean", copies[0], bootstrap.draw(copies[1]))
    np.testing.assert_allclose(by_person_copies, by_person, rtol=1e-12)
    iid = bootstrap.interval("mean", values, bootstrap.draw(np.arange(900)))
    iid_copies = bootstrap.interval("mean", copies[0], bootstrap.draw(np.arange(9000)))
    assert width(iid) / width(iid_copies) == pytest.approx(math.sqrt(10), rel=0.15)
    assert width(by_person_copies) / width(iid_copies) > 2.5


def test_seeds_with_a_constant_offset_widen_the_interval_by_the_offset() -> None:
    # two trainings 1 m apart on every instance: resamples draw seed 0 twice, each once,
    # or seed 1 twice, so the statistic moves by 0, 0.5 or 1 m on top of the pedestrians'
    values = np.random.default_rng(2).normal(2.0, 0.1, size=2000)
    groups = np.arange(2000)
    one = bootstrap.interval("mean", values, bootstrap.draw(groups, 1))
    two = bootstrap.interval("mean", np.stack([values, values + 1.0]), bootstrap.draw(groups, 2))
    assert two.value == pytest.approx(values.mean() + 0.5, rel=1e-12)
    assert width(two) - width(one) == pytest.approx(1.0, rel=0.02)


def test_resampled_statistic_is_the_metric_on_the_resampled_instances() -> None:
    # the definition, written plainly: per resample, each drawn pedestrian's instances as
    # often as drawn, the metric per drawn seed, averaged over the drawn seeds
    rng = np.random.default_rng(3)
    groups = rng.integers(0, 40, size=300)
    values = rng.gamma(2.0, 0.5, size=(3, 300))
    draws = bootstrap.draw(groups, 3, resamples=20, seed=7)
    for aggregate in ("mean", "rms"):
        value, stats = bootstrap._statistics([(aggregate, values, draws)])[0]
        per_seed = np.sqrt(values.mean(1)) if aggregate == "rms" else values.mean(1)
        assert value == pytest.approx(per_seed.mean(), rel=1e-12)
        for r in range(20):
            keep = np.repeat(np.arange(300), draws.pedestrian_counts[r][draws.group])
            means = values[:, keep].mean(axis=1)
            means = np.sqrt(means) if aggregate == "rms" else means
            want = (draws.seed_counts[r] * means).sum() / 3
            assert stats[r] == pytest.approx(want, rel=1e-12), (aggregate, r)


def test_cells_together_equal_cells_one_by_one(errors: np.ndarray) -> None:
    draws = bootstrap.draw(np.arange(len(errors)) // 7, 2, seed=1)
    cells = [("mean", np.stack([errors, errors * 2])), ("rms", np.stack([errors**2, errors]))]
    together = bootstrap.intervals([c[0] for c in cells], [c[1] for c in cells], draws)
    for (aggregate, values), got in zip(cells, together, strict=True):
        np.testing.assert_allclose(got, bootstrap.interval(aggregate, values, draws), rtol=1e-12)


# --- paired comparisons ------------------------------------------------------------------


def test_clearly_separated_pair_passes_holms_smallest_threshold() -> None:
    rng = np.random.default_rng(4)
    groups = np.repeat(np.arange(600), 10)
    person = np.repeat(rng.normal(0.0, 0.3, size=600), 10)
    a = person + rng.gamma(2.0, 0.3, size=(3, 6000))
    b = person + rng.gamma(2.0, 0.3, size=(3, 6000)) + 0.2
    draws = bootstrap.draw(groups, 3)
    result = bootstrap.paired("mean", a, b, draws, draws.with_seeds(3))
    assert result.difference == pytest.approx(a.mean() - b.mean(), rel=1e-12)
    assert result.low < result.difference < result.high < 0
    assert result.p == pytest.approx(
        math.erfc(abs(result.difference) / (result.se * math.sqrt(2))), rel=1e-12)
    # a percentile p-value could not go below 2 / 2001 ~ 0.001 > 0.05 / 81
    assert result.p < 0.05 / 81


def test_identical_sides_have_no_difference_and_p_one(errors: np.ndarray) -> None:
    draws = bootstrap.draw(np.arange(len(errors)) // 5)
    result = bootstrap.paired("mean", errors, errors, draws)
    assert (result.difference, result.p) == (0.0, 1.0)
    assert max(abs(result.low), abs(result.high), result.se) < 1e-12


def test_difference_equal_on_every_resample_has_p_zero(errors: np.ndarray) -> None:
    # B is A plus 1 m on every instance: the paired difference does not vary at all
    draws = bootstrap.draw(np.arange(len(errors)) // 5)
    result = bootstrap.paired("mean", errors, errors + 1.0, draws)
    assert result.difference == pytest.approx(-1.0)
    assert result.se < 1e-12 and result.p == 0.0


def test_seed_index_pairing_cancels_a_shared_training_offset() -> None:
    # B is A minus 0.05 m, seed for seed, and both seeds of A (and B) differ by 1 m: paired by
    # seed index the offsets cancel; with each side's own seed draws they do not
    rng = np.random.default_rng(5)
    base = rng.normal(1.0, 0.2, size=3000)
    a = np.stack([base, base + 1.0])
    b = a - 0.05 + rng.normal(0.0, 0.01, size=(2, 3000))
    draws = bootstrap.draw(np.arange(3000) // 6, 2)
    by_index = bootstrap.paired("mean", a, b, draws)
    own = bootstrap.paired("mean", a, b, draws, draws.with_seeds(2))
    assert by_index.difference == own.difference == pytest.approx(0.05, abs=0.002)
    assert width(by_index) < 0.01 < 0.5 < width(own)
    assert by_index.p < 1e-6 and own.p > 0.5


def test_paired_cells_equal_paired_one_by_one(errors: np.ndarray) -> None:
    draws = bootstrap.draw(np.arange(len(errors)) // 3, 1, seed=2)
    other = draws.with_seeds(2)
    cells = [("mean", errors, np.stack([errors, errors + 0.1])),
             ("rms", errors**2, np.stack([errors**2 * 1.1, errors**2]))]
    together = bootstrap.paired_cells(*zip(*cells, strict=True), draws, other)
    for cell, got in zip(cells, together, strict=True):
        np.testing.assert_allclose(got, bootstrap.paired(*cell, draws, other), rtol=1e-12)


# --- Holm --------------------------------------------------------------------------------


def test_holm_textbook_example() -> None:
    # sorted 0.005, 0.01, 0.03, 0.04 scaled by 4, 3, 2, 1: 0.02, 0.03, 0.06, 0.04 -> running max
    p = np.array([0.01, 0.04, 0.03, 0.005])
    np.testing.assert_allclose(bootstrap.holm(p), [0.03, 0.06, 0.06, 0.02], rtol=1e-12)
    np.testing.assert_array_equal(bootstrap.holm_significant(p), [True, False, False, True])


def test_holm_caps_at_one_and_keeps_ties_in_order() -> None:
    np.testing.assert_allclose(bootstrap.holm([0.5, 0.2, 0.5]), [1.0, 0.6, 1.0])
    np.testing.assert_allclose(bootstrap.holm([0.01, 0.01]), [0.02, 0.02])
    assert bootstrap.holm(np.array([])).shape == (0,)


# --- ECE ---------------------------------------------------------------------------------


def random_calibration(rng: np.random.Generator, n: int, k: int = 3):
    """(N, K) weights and (N,) closest modes drawn from those weights (calibrated)."""
    weights = rng.dirichlet(np.ones(k), size=n)
    closest = np.minimum((weights.cumsum(1) < rng.random((n, 1))).sum(1), k - 1)
    return weights, closest


def test_ece_interval_is_mode_calibrations_ece_with_an_interval() -> None:
    rng = np.random.default_rng(6)
    weights, closest = random_calibration(rng, 3000)
    groups = np.arange(3000) // 5
    got = bootstrap.ece_interval([weights], closest[None], bootstrap.draw(groups))
    assert got.value == metrics.mode_calibration(weights, closest).ece
    assert got.low < got.value < got.high < 0.1


def test_ece_of_two_seeds_is_their_mean() -> None:
    rng = np.random.default_rng(7)
    (w0, c0), (w1, c1) = random_calibration(rng, 500), random_calibration(rng, 500, k=5)
    draws = bootstrap.draw(np.arange(500) // 4, 2)
    got = bootstrap.ece_interval([w0, w1], np.stack([c0, c1]), draws)
    want = (metrics.mode_calibration(w0, c0).ece + metrics.mode_calibration(w1, c1).ece) / 2
    assert got.value == pytest.approx(want, rel=1e-12)


def test_resampled_ece_is_the_ece_of_the_resampled_instances() -> None:
    rng = np.random.default_rng(8)
    weights, closest = random_calibration(rng, 400)
    draws = bootstrap.draw(rng.integers(0, 50, size=400), resamples=10, seed=3)
    _, stats = bootstrap._ece_statistics([weights], closest[None], draws, 10)
    for r in range(10):
        keep = np.repeat(np.arange(400), draws.pedestrian_counts[r][draws.group])
        want = metrics.mode_calibration(weights[keep], closest[keep]).ece
        assert stats[r] == pytest.approx(want, rel=1e-12)


def test_paired_ece_separates_calibrated_from_overconfident() -> None:
    rng = np.random.default_rng(9)
    weights, closest = random_calibration(rng, 4000)
    sharp = weights**3 / (weights**3).sum(1, keepdims=True)  # the same ranking, overconfident
    draws = bootstrap.draw(np.arange(4000) // 8)
    result = bootstrap.paired_ece([weights], closest[None], [sharp], closest[None], draws)
    assert result.difference < 0 and result.high < 0 and result.p < 0.05 / 81


# --- errors ------------------------------------------------------------------------------


def test_errors_say_what_does_not_fit(errors: np.ndarray) -> None:
    draws = bootstrap.draw(np.arange(len(errors)), seeds=2)
    with pytest.raises(MetricInputError, match=r"values must be \(S, N\) = \(2, 2000\)"):
        bootstrap.interval("mean", errors, draws)
    with pytest.raises(MetricInputError, match="aggregate must be 'mean' or 'rms'"):
        bootstrap.interval("median", np.stack([errors, errors]), draws)
    elsewhere = bootstrap.draw(np.arange(len(errors)), seeds=2, seed=9)
    with pytest.raises(MetricInputError, match="share one pedestrian draw"):
        bootstrap.paired("mean", np.stack([errors] * 2), np.stack([errors] * 2), draws, elsewhere)
    with pytest.raises(MetricInputError, match=r"non-empty \(N,\) array of pedestrian ids"):
        bootstrap.draw(np.array([]))
    with pytest.raises(MetricInputError, match="resamples must be at least 2"):
        bootstrap.draw(np.arange(3), resamples=1)
    with pytest.raises(MetricInputError, match="at least 1 seed"):
        bootstrap.draw(np.arange(3), seeds=0)
    with pytest.raises(MetricInputError, match=r"p-values in \[0, 1\]"):
        bootstrap.holm([0.2, 1.5])
    with pytest.raises(MetricInputError, match="confidence level"):
        bootstrap.interval("mean", np.stack([errors] * 2), draws, level=95)

"""Mode-weight calibration (DESIGN §7): closed-form reliability tables, a calibrated
simulation, and the error cases in the same file."""

from __future__ import annotations

import numpy as np
import pytest

from benchmark import metrics
from benchmark.metrics import MetricInputError, closest_mode, mode_calibration


def _rows(pattern: list[float], times: int) -> np.ndarray:
    return np.tile(np.asarray(pattern, dtype=float), (times, 1))


CASES = [
    pytest.param(
        # weights 0.75 / 0.25, mode 0 closest in 3 of 4 instances: calibrated exactly
        _rows([0.75, 0.25], 4), [0, 0, 0, 1],
        {7: (4, 0.75, 0.75), 2: (4, 0.25, 0.25)}, 0.0,
        id="calibrated",
    ),
    pytest.param(
        # weights 0.9 / 0.1 but mode 0 is the closest only 6 times in 10:
        # bin 9: conf 0.9, acc 0.6; bin 1: conf 0.1, acc 0.4; ECE = 10/20 * 0.3 * 2 = 0.3
        _rows([0.9, 0.1], 10), [0] * 6 + [1] * 4,
        {9: (10, 0.9, 0.6), 1: (10, 0.1, 0.4)}, 0.3,
        id="overconfident",
    ),
    pytest.param(
        # weights 0.5 / 0.5, but mode 0 always wins: underconfident in one bin;
        # bin 5: 8 pairs, conf 0.5, acc 0.5 (each instance has one hit, one miss) -> ECE 0,
        # a reminder that per-bin averages cannot see which of two equal weights was right
        _rows([0.5, 0.5], 4), [0, 0, 0, 0],
        {5: (8, 0.5, 0.5)}, 0.0,
        id="equal-weights",
    ),
    pytest.param(
        # bin edges: 1.0 goes into the last bin, 0.0 into the first, 0.3 into bin 3;
        # bin 9: 2 pairs, conf 1, acc 0.5; bin 0: 2 pairs, conf 0, acc 0.5;
        # bin 7: 1 pair, conf 0.7, acc 0; bin 3: 1 pair, conf 0.3, acc 1
        # ECE = (2 * 0.5 + 2 * 0.5 + 0.7 + 0.7) / 6 = 3.4 / 6
        np.array([[1.0, 0.0], [0.0, 1.0], [0.7, 0.3]]), [0, 0, 1],
        {9: (2, 1.0, 0.5), 0: (2, 0.0, 0.5), 7: (1, 0.7, 0.0), 3: (1, 0.3, 1.0)}, 3.4 / 6,
        id="bin-edges",
    ),
    pytest.param(
        # three modes, one instance, the lightest mode is the closest:
        # bins 6 (0.6, miss), 3 (0.3, miss), 1 (0.1, hit); ECE = (0.6 + 0.3 + 0.9) / 3
        np.array([[0.6, 0.3, 0.1]]), [2],
        {6: (1, 0.6, 0.0), 3: (1, 0.3, 0.0), 1: (1, 0.1, 1.0)}, 1.8 / 3,
        id="three-modes-wrong",
    ),
]


@pytest.mark.parametrize(("weights", "closest", "bins", "ece"), CASES)
def test_reliability_table_closed_form(weights, closest, bins, ece) -> None:
    table = mode_calibration(weights, np.asarray(closest))
    assert table.ece == pytest.approx(ece, abs=1e-12)
    assert table.count.sum() == weights.size
    for b in range(metrics.CALIBRATION_BINS):
        if b in bins:
            count, confidence, accuracy = bins[b]
            assert table.count[b] == count
            assert table.confidence[b] == pytest.approx(confidence)
            assert table.accuracy[b] == pytest.approx(accuracy)
        else:
            assert table.count[b] == 0
            assert np.isnan(table.confidence[b]) and np.isnan(table.accuracy[b])


def test_weights_equal_to_the_frequencies_give_ece_near_zero() -> None:
    """Closest modes drawn from the weights themselves: calibrated up to sampling noise.
    A bin's accuracy has standard error sqrt(p (1 - p) / n_b) <= 0.5 / sqrt(n_b); the
    120,000 pairs fill the bins with 1,000 to 23,000 pairs each, so the gaps are about
    0.003-0.015 and their count-weighted mean, the ECE, well below 0.01 (0.003 here)."""
    rng = np.random.default_rng(0)
    n, k = 40_000, 3
    weights = rng.dirichlet(np.ones(k), size=n)
    cumulative = np.cumsum(weights, axis=1)
    closest = (rng.random((n, 1)) > cumulative).sum(axis=1)
    table = mode_calibration(weights, closest)
    assert table.ece < 0.01
    filled = table.count > 1000
    np.testing.assert_allclose(table.accuracy[filled], table.confidence[filled], atol=0.02)
    # the same frequencies with the weights swapped round are badly calibrated
    assert mode_calibration(weights[:, ::-1], closest).ece > 0.1


def test_ece_is_the_count_weighted_gap_of_the_bins() -> None:
    rng = np.random.default_rng(1)
    weights = rng.dirichlet(np.ones(5), size=500)
    closest = rng.integers(0, 5, size=500)
    table = mode_calibration(weights, closest)
    filled = table.count > 0
    gap = np.abs(table.accuracy[filled] - table.confidence[filled])
    assert table.ece == pytest.approx(float((table.count[filled] / weights.size) @ gap))
    assert table.count.sum() == weights.size


def test_no_instances_give_empty_bins_and_no_ece() -> None:
    table = mode_calibration(np.zeros((0, 5)), np.zeros(0, dtype=np.int64))
    assert table.count.tolist() == [0] * metrics.CALIBRATION_BINS
    assert np.isnan(table.ece) and np.isnan(table.confidence).all()


def test_closest_mode_takes_the_first_on_ties() -> None:
    truth = np.array([[0.0, 0.0], [1.0, 1.0]])
    means = np.array([[[3.0, 0.0], [0.0, 1.0], [-1.0, 0.0]],   # modes 1 and 2 tie at 1 m
                      [[1.0, 1.0], [5.0, 5.0], [1.0, 1.5]]])
    assert closest_mode(means, truth).tolist() == [1, 0]


@pytest.mark.parametrize(
    ("weights", "closest", "message"),
    [
        pytest.param(np.ones((3,)), np.zeros(3, int), "(N, K) weights", id="flat-weights"),
        pytest.param(np.ones((3, 2)) / 2, np.zeros(2, int), "(N,) closest", id="short-closest"),
        pytest.param(np.ones((3, 2)) / 2, np.array([0, 1, 2]), "0..1", id="index-out-of-range"),
    ],
)
def test_bad_inputs_are_refused(weights, closest, message) -> None:
    with pytest.raises(MetricInputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        mode_calibration(weights, closest)

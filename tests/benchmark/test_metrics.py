"""Metrics of DESIGN §6 on closed-form cases, NLL against scipy, numerical edge cases."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from benchmark import metrics
from benchmark.errors import PedbenchError
from benchmark.metrics import MetricInputError, per_instance, summarize
from benchmark.protocol import Forecast

LOG_2PI = math.log(2 * math.pi)
STEPS = np.arange(1, 5, dtype=float)  # four future steps


def along(direction: tuple[float, float], speeds: list[float]) -> np.ndarray:
    """(N, 4, 2) straight tracks from the origin, speed per instance in metres per step."""
    unit = np.asarray(direction, dtype=float)
    return np.asarray(speeds)[:, None, None] * STEPS[None, :, None] * unit


def still(n: int, at: tuple[float, float] = (0.0, 0.0), steps: int = 4) -> np.ndarray:
    """(n, steps, 2) positions that do not move."""
    return np.broadcast_to(np.asarray(at, dtype=float), (n, steps, 2)).copy()


def unimodal(means: np.ndarray) -> Forecast:
    return Forecast(means[:, None], None, np.ones((len(means), 1)))


def offset_modes(future: np.ndarray, offsets: list, weights: list, cov=None) -> Forecast:
    """One mode per (T, 2) or (2,) offset added to the (N, T, 2) truth ``future``."""
    means = np.stack([future + np.asarray(o, dtype=float) for o in offsets], axis=1)
    w = np.broadcast_to(np.asarray(weights, dtype=float), means.shape[:2]).copy()
    return Forecast(means, cov, w)


def iso_cov(n: int, variances: list[float], steps: int = 1) -> np.ndarray:
    """(n, K, steps, 2, 2) isotropic covariances, one variance per mode, m²."""
    eye = np.eye(2) * np.asarray(variances, dtype=float)[:, None, None]
    return np.broadcast_to(eye[None, :, None], (n, len(variances), steps, 2, 2)).copy()


SQ2 = math.sqrt(2.0)
WALK = along((1, 0), [1.0])  # one instance walking 1 m per step along x
ORIGIN = still(1)  # one instance standing at the origin for four steps
POINT = still(1, steps=1)  # one instance, one future step, at the origin
# mode 0 is perfect for two steps then 4 m off; mode 1 is always 1 m off
RETAKEN = np.array([[[0, 0], [0, 0], [4, 0], [4, 0]], [[0, 1]] * 4], dtype=float)
CORRELATED = np.array([[[[[2.0, 1.0], [1.0, 2.0]]]]])

CASES = [
    pytest.param(
        unimodal(still(2, (1.0, 2.0))), still(2, (1.0, 2.0)), (2, 4),
        {"RMS": {2: 0.0, 4: 0.0}, "ADE": {2: 0.0, 4: 0.0}, "FDE": {2: 0.0, 4: 0.0}},
        id="stationary",
    ),
    pytest.param(
        unimodal(still(2)), along((1, 0), [1.0, 2.0]), (2, 4),
        {"RMS": {2: math.sqrt((4 + 16) / 2), 4: math.sqrt((16 + 64) / 2)},
         "ADE": {2: (1.5 + 3.0) / 2, 4: (2.5 + 5.0) / 2},
         "FDE": {2: (2 + 4) / 2, 4: (4 + 8) / 2}},
        id="straight",
    ),
    pytest.param(
        unimodal(along((1, 1), [1.0])), still(1), (1, 3),
        {"RMS": {1: SQ2, 3: 3 * SQ2}, "ADE": {1: SQ2, 3: 2 * SQ2}, "FDE": {1: SQ2, 3: 3 * SQ2}},
        id="diagonal",
    ),
    pytest.param(
        offset_modes(WALK, [(0, 0), (3, 4)], [0.25, 0.75]), WALK, (4,),
        {"predRMS": {4: 5.0}, "predADE": {4: 5.0}, "predFDE": {4: 5.0}, "minADE": {4: 0.0},
         "minFDE": {4: 0.0}, "expRMS": {4: math.sqrt(0.75 * 25)},
         "brier-minFDE": {4: 0.75**2}, "MR": {4: 0.0}},
        id="two-modes-known-weights",
    ),
    pytest.param(
        offset_modes(WALK, [(3, 4), (0, 0)], [0.5, 0.5]), WALK, (4,),
        {"predRMS": {4: 5.0}, "predADE": {4: 5.0}, "predFDE": {4: 5.0}, "minADE": {4: 0.0},
         "minFDE": {4: 0.0}, "expRMS": {4: math.sqrt(0.5 * 25)},
         "brier-minFDE": {4: 0.25}, "MR": {4: 0.0}},
        id="two-modes-tie-takes-first",
    ),
    pytest.param(
        offset_modes(ORIGIN, list(RETAKEN), [0.5, 0.5]), ORIGIN, (2, 4),
        # the most probable mode (mode 0, first on the tie) is 0, 0, 4, 4 m off
        {"predRMS": {2: 0.0, 4: 4.0}, "predADE": {2: 0.0, 4: 2.0}, "predFDE": {2: 0.0, 4: 4.0},
         "minADE": {2: 0.0, 4: 1.0}, "minFDE": {2: 0.0, 4: 1.0},
         "expRMS": {2: math.sqrt(0.5), 4: math.sqrt(0.5 * 16 + 0.5 * 1)},
         # the closest mode is mode 0 at step 2 and mode 1 at step 4
         "brier-minFDE": {2: 0.25, 4: 1.25}, "MR": {2: 0.0, 4: 0.0}},
        id="min-retaken-at-each-horizon",
    ),
    pytest.param(
        offset_modes(POINT, [(0.0, 0.0)], [1.0], iso_cov(1, [1.0])), POINT, (1,),
        {"predRMS": {1: 0.0}, "predADE": {1: 0.0}, "predFDE": {1: 0.0}, "minADE": {1: 0.0},
         "minFDE": {1: 0.0}, "expRMS": {1: 0.0}, "NLL": {1: LOG_2PI},
         "brier-minFDE": {1: 0.0}, "MR": {1: 0.0}},
        id="nll-standard-gaussian-at-mean",
    ),
    pytest.param(
        offset_modes(POINT, [(-1.0, 1.0)], [1.0], CORRELATED), POINT, (1,),
        # e = (1, -1): e^T [[2, 1], [1, 2]]^-1 e = 6 / 3 = 2, det = 3
        {"predRMS": {1: SQ2}, "predADE": {1: SQ2}, "predFDE": {1: SQ2}, "minADE": {1: SQ2},
         "minFDE": {1: SQ2}, "expRMS": {1: SQ2},
         "NLL": {1: LOG_2PI + 0.5 * math.log(3.0) + 1.0},
         "brier-minFDE": {1: SQ2}, "MR": {1: 0.0}},
        id="nll-correlated-gaussian",
    ),
    pytest.param(
        offset_modes(POINT, [(1.0, 0.0), (0.0, 2.0)], [0.3, 0.7], iso_cov(1, [1.0, 4.0])),
        POINT, (1,),
        # 0.3 e^-1/2 / (2 pi) + 0.7 e^-1/2 / (8 pi) = e^-1/2 (0.3 + 0.175) / (2 pi)
        {"predRMS": {1: 2.0}, "predADE": {1: 2.0}, "predFDE": {1: 2.0}, "minADE": {1: 1.0},
         "minFDE": {1: 1.0},
         "expRMS": {1: math.sqrt(0.3 + 0.7 * 4)}, "NLL": {1: LOG_2PI + 0.5 - math.log(0.475)},
         "brier-minFDE": {1: 1.0 + 0.7**2}, "MR": {1: 0.0}},
        id="nll-two-component-mixture",
    ),
    pytest.param(
        offset_modes(POINT, [(5.0, 0.0), (1.0, 0.0)], [0.0, 1.0], iso_cov(1, [1e-6, 1.0])),
        POINT, (1,),
        {"predRMS": {1: 1.0}, "predADE": {1: 1.0}, "predFDE": {1: 1.0}, "minADE": {1: 1.0},
         "minFDE": {1: 1.0}, "expRMS": {1: 1.0},
         "NLL": {1: LOG_2PI + 0.5}, "brier-minFDE": {1: 1.0}, "MR": {1: 0.0}},
        id="nll-zero-weight-mode-ignored",
    ),
    pytest.param(
        offset_modes(ORIGIN, [(0, 0), (3, 0)], [0.8, 0.2]), ORIGIN, (4,),
        {"predRMS": {4: 0.0}, "predADE": {4: 0.0}, "predFDE": {4: 0.0}, "minADE": {4: 0.0},
         "minFDE": {4: 0.0}, "expRMS": {4: math.sqrt(0.2 * 9)},
         "brier-minFDE": {4: 0.2**2}, "MR": {4: 0.0}},
        id="brier-stationary",
    ),
    pytest.param(
        # both modes end 3 m off: the closest is the first (weight 0.2), and 3 m is a miss
        offset_modes(WALK, [(0, 3), (3, 0)], [0.2, 0.8]), WALK, (4,),
        {"predRMS": {4: 3.0}, "predADE": {4: 3.0}, "predFDE": {4: 3.0}, "minADE": {4: 3.0},
         "minFDE": {4: 3.0}, "expRMS": {4: 3.0},
         "brier-minFDE": {4: 3.0 + 0.8**2}, "MR": {4: 1.0}},
        id="closest-mode-tie-takes-first",
    ),
    pytest.param(
        # closest modes 2 m off (not a miss: the threshold is strict) and 2.5 m off (a miss)
        Forecast(np.array([[[[2.0, 0.0]], [[0.0, 5.0]]], [[[2.5, 0.0]], [[0.0, 5.0]]]]),
                 None, np.full((2, 2), 0.5)), still(2, steps=1), (1,),
        {"predRMS": {1: math.sqrt((4 + 6.25) / 2)}, "predADE": {1: 2.25},
         "predFDE": {1: 2.25}, "minADE": {1: 2.25}, "minFDE": {1: 2.25},
         "expRMS": {1: math.sqrt((0.5 * 4 + 0.5 * 6.25 + 25) / 2)},
         "brier-minFDE": {1: 2.25 + 0.25}, "MR": {1: 0.5}},
        id="miss-threshold-strict",
    ),
    pytest.param(
        offset_modes(ORIGIN, [(0, 0), (1, 0)], [0.5, 0.5]), still(1, steps=3), (2,),
        (MetricInputError, r"future must be \(N, T, 2\) = \(1, 4, 2\)"),
        id="error-future-steps-mismatch",
    ),
    pytest.param(
        unimodal(still(2)), still(3), (2,),
        (MetricInputError, r"future must be .* got shape \(3, 4, 2\)"),
        id="error-instance-count-mismatch",
    ),
    pytest.param(
        Forecast(still(1)[:, None], None, np.ones((2, 1))), still(1), (2,),
        (MetricInputError, r"weights must be \(N, K\) = \(1, 1\)"),
        id="error-weights-shape",
    ),
    pytest.param(
        Forecast(still(1)[:, None], np.ones((1, 1, 3, 2, 2)), np.ones((1, 1))), still(1), (2,),
        (MetricInputError, r"covariances must be \(N, K, T, 2, 2\)"),
        id="error-covariances-shape",
    ),
    pytest.param(
        Forecast(np.zeros((1, 0, 4, 2)), None, np.zeros((1, 0))), still(1), (2,),
        (MetricInputError, r"means must be \(N, K, T, 2\) with K >= 1"),
        id="error-no-modes",
    ),
    pytest.param(unimodal(still(1)), still(1), (0,),
                 (MetricInputError, r"horizon step 0 is out of range.*1\.\.4"),
                 id="error-horizon-zero"),
    pytest.param(unimodal(still(1)), still(1), (5,),
                 (MetricInputError, r"horizon step 5 is out of range"),
                 id="error-horizon-past-future"),
    pytest.param(unimodal(still(1)), still(1), (2.0,),
                 (MetricInputError, r"horizon step 2\.0 .*integer"), id="error-horizon-float"),
    pytest.param(unimodal(still(1)), still(1), (),
                 (MetricInputError, r"no horizon steps"), id="error-no-horizons"),
]  # fmt: skip


@pytest.mark.parametrize(("forecast", "future", "steps", "expected"), CASES)
def test_summarize_closed_form(forecast, future, steps, expected) -> None:
    if isinstance(expected, tuple):
        error, pattern = expected
        with pytest.raises(error, match=pattern):
            summarize(forecast, future, steps)
        return
    result = summarize(forecast, future, steps)
    assert list(result) == list(expected)
    for name, by_step in expected.items():
        assert list(result[name]) == list(by_step), name
        for h, value in by_step.items():
            assert result[name][h] == pytest.approx(value, rel=1e-12, abs=1e-12), (name, h)


def random_spd(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """(*shape, 2, 2) random symmetric positive-definite covariances, m²."""
    factor = rng.normal(0.0, 0.7, size=(*shape, 2, 2))
    return factor @ np.swapaxes(factor, -1, -2) + 0.05 * np.eye(2)


def random_forecast(rng: np.random.Generator, n: int, k: int, t: int, covariances: bool = True):
    future = np.cumsum(rng.normal(0.0, 0.2, size=(n, t, 2)), axis=1)
    means = future[:, None] + rng.normal(0.0, 1.0, size=(n, k, t, 2))
    cov = random_spd(rng, (n, k, t)) if covariances else None
    return Forecast(means, cov, rng.dirichlet(np.ones(k), size=n)), future


def test_nll_matches_scipy_on_random_mixtures() -> None:
    rng = np.random.default_rng(7)
    fc, future = random_forecast(rng, n=40, k=3, t=6)
    values = per_instance(fc, future, (2, 6))["NLL"]
    for h in (2, 6):
        for i in range(len(future)):
            density = sum(
                fc.weights[i, k]
                * multivariate_normal(fc.means[i, k, h - 1], fc.covariances[i, k, h - 1]).pdf(
                    future[i, h - 1]
                )
                for k in range(3)
            )
            assert values[h][i] == pytest.approx(-math.log(density), rel=1e-10, abs=1e-10)


def exact_nll(error: tuple[float, float], cov: np.ndarray) -> float:
    """NLL of one Gaussian with the determinant and quadratic form in exact rationals."""
    a, b, c, d = (Fraction(float(v)) for v in cov.ravel())
    ex, ey = Fraction(error[0]), Fraction(error[1])
    det = a * d - b * c
    quad = (d * ex * ex - (b + c) * ex * ey + a * ey * ey) / det
    return LOG_2PI + 0.5 * math.log(det) + 0.5 * float(quad)


@pytest.mark.parametrize(
    "error",
    [
        pytest.param((0.3, 0.3), id="along-wide-axis"),
        pytest.param((0.3, -0.3), id="across"),
        pytest.param((0.0, 0.0), id="at-mean"),
    ],
)
def test_nll_finite_for_near_singular_covariance(error: tuple[float, float]) -> None:
    # det / (a d) ~ 1e-12: nearly all variance along the diagonal (1, 1)
    rho = 1.0 - 5e-13
    cov = np.array([[1.0, rho], [rho, 1.0]])
    value = metrics.mixture_nll(
        np.zeros((1, 1, 2)), cov[None, None], np.ones((1, 1)), np.asarray([error])
    )[0]
    assert np.isfinite(value)
    # the determinant itself loses ~4 digits to cancellation in a d - b c
    assert value == pytest.approx(exact_nll(error, cov), rel=1e-3)


def test_nll_finite_in_the_far_tail() -> None:
    # Mahalanobis distances 1e6 and 2e6: exp(-q / 2) underflows, the log-domain sum does not
    sigma = 0.01
    means = np.array([[[1e4, 0.0], [2e4, 0.0]]])
    cov = np.broadcast_to(np.eye(2) * sigma**2, (1, 2, 2, 2))
    weights = np.array([[0.4, 0.6]])
    value = metrics.mixture_nll(means, cov, weights, np.zeros((1, 2)))[0]
    logs = [
        math.log(w) - LOG_2PI - math.log(sigma**2) - 0.5 * m**2
        for w, m in zip((0.4, 0.6), (1e6, 2e6), strict=True)
    ]
    peak = max(logs)
    expected = -(peak + math.log(sum(math.exp(v - peak) for v in logs)))
    assert np.isfinite(value)
    assert value == pytest.approx(expected, rel=1e-12)


def test_primitives_agree_with_direct_formulas() -> None:
    rng = np.random.default_rng(3)
    fc, future = random_forecast(rng, n=25, k=4, t=8, covariances=False)
    d = np.linalg.norm(fc.means - future[:, None], axis=-1)
    dists = metrics.distances(fc.means, future)
    np.testing.assert_allclose(dists, d, rtol=1e-14)
    for h in (1, 5, 8):
        np.testing.assert_allclose(metrics.min_ade(dists, h), d[:, :, :h].mean(2).min(1))
        np.testing.assert_allclose(metrics.min_fde(dists, h), d[:, :, h - 1].min(1))
        best = fc.weights.argmax(1)
        np.testing.assert_allclose(
            metrics.pred_rms_sq(dists, fc.weights, h), d[np.arange(25), best, h - 1] ** 2
        )
        np.testing.assert_allclose(
            metrics.exp_rms_sq(dists, fc.weights, h), (fc.weights * d[:, :, h - 1] ** 2).sum(1)
        )
        np.testing.assert_allclose(
            metrics.pred_ade(dists, fc.weights, h), d[np.arange(25), best, :h].mean(1))
        np.testing.assert_allclose(
            metrics.pred_fde(dists, fc.weights, h), d[np.arange(25), best, h - 1])
        near = d[:, :, h - 1].argmin(1)
        np.testing.assert_allclose(
            metrics.brier_min_fde(dists, fc.weights, h),
            d[np.arange(25), near, h - 1] + (1 - fc.weights[np.arange(25), near]) ** 2)
        np.testing.assert_array_equal(
            metrics.miss(dists, h), d[np.arange(25), near, h - 1] > metrics.MISS_THRESHOLD_M)


def test_brier_min_fde_of_one_mode_is_its_fde() -> None:
    # the stand-in: with K = 1 the weight is 1, so the Brier term vanishes
    dists = np.abs(np.random.default_rng(4).normal(size=(30, 1, 6)))
    for h in (1, 6):
        np.testing.assert_array_equal(
            metrics.brier_min_fde(dists, np.ones((30, 1)), h), metrics.fde(dists, h))


def test_miss_of_one_mode_is_its_fde_over_the_threshold() -> None:
    # K = 1: MR is the share of FDE strictly over 2 m (no unimodal record stores it)
    dists = np.array([[[1.0, 2.0]], [[1.0, 2.0 + 1e-9]], [[3.0, 0.5]]])
    np.testing.assert_array_equal(metrics.miss(dists, 2), [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(metrics.miss(dists, 2),
                                  metrics.fde(dists, 2) > metrics.MISS_THRESHOLD_M)


def test_unimodal_primitives_refuse_several_modes() -> None:
    with pytest.raises(MetricInputError, match="K = 1 mode, got shape"):
        metrics.ade(np.zeros((3, 2, 4)), 2)


def test_metric_sets_follow_the_forecast_kind() -> None:
    rng = np.random.default_rng(0)
    multi, _ = random_forecast(rng, 2, 3, 4)
    assert metrics.metric_names(multi) == metrics.MULTIMODAL_METRICS
    assert metrics.metric_names(Forecast(multi.means, None, multi.weights)) == (
        "predRMS",
        "predADE",
        "predFDE",
        "minADE",
        "minFDE",
        "expRMS",
        "brier-minFDE",
        "MR",
    )
    one = Forecast(multi.means[:, :1], None, np.ones((2, 1)))
    assert metrics.metric_names(one) == metrics.UNIMODAL_METRICS
    with_cov = Forecast(multi.means[:, :1], multi.covariances[:, :1], np.ones((2, 1)))
    assert metrics.metric_names(with_cov) == metrics.MULTIMODAL_METRICS


def test_metadata_declared_once_in_table_order() -> None:
    assert list(metrics.METRICS) == [*metrics.UNIMODAL_METRICS, *metrics.MULTIMODAL_METRICS]
    assert all(not metrics.METRICS[m].multimodal for m in metrics.UNIMODAL_METRICS)
    assert all(metrics.METRICS[m].multimodal for m in metrics.MULTIMODAL_METRICS)
    assert {m for m, i in metrics.METRICS.items() if i.aggregate == "rms"} == {
        "RMS",
        "predRMS",
        "expRMS",
    }
    assert metrics.METRICS["NLL"].unit == "nats"
    assert metrics.METRICS["MR"].unit == ""
    # the new metrics come after the paper's, so the paper's order is unchanged
    assert metrics.MULTIMODAL_METRICS[-2:] == ("brier-minFDE", "MR")
    for multi, uni in metrics.UNIMODAL_STAND_INS.items():
        assert metrics.METRICS[multi].aggregate == metrics.METRICS[uni].aggregate


def test_stand_ins_pair_a_metric_with_one_of_the_other_kind() -> None:
    # the paper's table: RMS beside predRMS and expRMS, ADE/FDE beside minADE/minFDE
    assert {m: i.stand_in for m, i in metrics.METRICS.items()} == {
        "RMS": "predRMS", "ADE": "minADE", "FDE": "minFDE",
        "predRMS": "RMS", "predADE": "ADE", "predFDE": "FDE", "minADE": "ADE",
        "minFDE": "FDE", "expRMS": "RMS", "NLL": None, "brier-minFDE": "FDE", "MR": None}
    for name, info in metrics.METRICS.items():
        if info.stand_in is not None:
            other = metrics.METRICS[info.stand_in]
            assert other.multimodal != info.multimodal and other.aggregate == info.aggregate
            assert metrics.METRICS[other.stand_in].stand_in == info.stand_in, name
    # the paper's Table I, then the field's two metrics
    assert metrics.TABLE_METRICS == ("RMS", "predRMS", "minADE", "minFDE", "expRMS", "NLL",
                                     "brier-minFDE", "MR")


def test_chunked_scoring_equals_one_block(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(11)
    fc, future = random_forecast(rng, n=103, k=5, t=12)
    whole = per_instance(fc, future, (4, 12))
    monkeypatch.setattr(metrics, "_CHUNK_VALUES", 7 * 2 * 5 * 12)  # blocks of 7 instances
    chunked = per_instance(fc, future, (4, 12))
    for name in whole:
        for h in whole[name]:
            np.testing.assert_array_equal(chunked[name][h], whole[name][h])


def test_summarize_aggregates_per_instance_values() -> None:
    rng = np.random.default_rng(5)
    fc, future = random_forecast(rng, n=50, k=3, t=10)
    values = per_instance(fc, future, (10, 5, 10))
    assert list(values["minADE"]) == [10, 5]
    result = summarize(fc, future, (10, 5))
    assert result["expRMS"][5] == pytest.approx(math.sqrt(values["expRMS"][5].mean()))
    assert result["NLL"][10] == pytest.approx(values["NLL"][10].mean())


def test_float32_forecast_is_scored_in_float64() -> None:
    rng = np.random.default_rng(9)
    fc, future = random_forecast(rng, n=20, k=2, t=5)
    single = Forecast(
        fc.means.astype(np.float32),
        fc.covariances.astype(np.float32),
        fc.weights.astype(np.float32),
    )
    got = summarize(single, future, (5,))
    want = summarize(
        Forecast(
            single.means.astype(float),
            single.covariances.astype(float),
            single.weights.astype(float),
        ),
        future,
        (5,),
    )
    for name in got:
        assert got[name][5] == pytest.approx(want[name][5], rel=1e-12)


def test_aggregate_names_unknown_metric() -> None:
    with pytest.raises(MetricInputError, match="did you mean 'minADE'.*available: RMS") as info:
        metrics.aggregate("minAde", np.ones(3))
    assert isinstance(info.value, PedbenchError)


def test_min_ade_and_fde_equal_nuscenes_devkit() -> None:
    devkit = pytest.importorskip("nuscenes.eval.prediction.metrics")
    rng = np.random.default_rng(2)
    fc, future = random_forecast(rng, n=30, k=5, t=12, covariances=False)
    ours = per_instance(fc, future, (6, 12))
    for h in (6, 12):
        trajs = fc.means[:, :, :h]
        truth = np.repeat(future[:, None, :h], 5, axis=1)
        np.testing.assert_allclose(
            ours["minADE"][h], devkit.min_ade_k(trajs, truth, fc.weights)[:, -1], rtol=1e-12
        )
        np.testing.assert_allclose(
            ours["minFDE"][h], devkit.min_fde_k(trajs, truth, fc.weights)[:, -1], rtol=1e-12
        )

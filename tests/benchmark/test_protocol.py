"""Forecast validation at the boundary (DESIGN §3): one error type whose message names the
predictor, the first offending instance id, what was expected and what arrived."""

from __future__ import annotations

import numpy as np
import pytest

from benchmark.errors import PedbenchError
from benchmark.protocol import Forecast, ForecastError, History, validate_forecast

B, K, T = 4, 3, 5
IDS = np.array([100, 101, 102, 103], dtype=np.int64)


def _history() -> History:
    return History(positions=np.zeros((B, 2, 2)), timestamps=np.array([-0.1, 0.0]),
                   future_timestamps=np.arange(1, T + 1) / 10, crops=None, keypoints=None,
                   instance_ids=IDS)


def _valid() -> dict:
    cov = np.zeros((B, K, T, 2, 2))
    cov[..., 0, 0] = cov[..., 1, 1] = 0.04
    cov[..., 0, 1] = cov[..., 1, 0] = 0.01
    return {"means": np.zeros((B, K, T, 2)), "covariances": cov,
            "weights": np.full((B, K), 1 / K)}


def _with(**change):
    def make():
        fields = _valid()
        for key, edit in change.items():
            fields[key] = edit(fields[key])
        return Forecast(**fields)

    return make


def _set(index, value):
    def edit(array):
        array = array.copy()
        array[index] = value
        return array

    return edit


CASES = [
    pytest.param(_with(means=lambda m: m[:, :, :-1]), None, "T=5", "(4, 3, 4, 2)",
                 id="wrong-steps"),
    pytest.param(_with(means=lambda m: m[:2]), None, "B=4", "(2, 3, 5, 2)", id="wrong-batch"),
    pytest.param(_with(means=lambda m: np.zeros((B, 11, T, 2)),
                       weights=lambda w: np.full((B, 11), 1 / 11),
                       covariances=lambda c: None), None, "K in 1..10", "(4, 11, 5, 2)",
                 id="too-many-modes"),
    pytest.param(_with(weights=lambda w: w[:, :2]), None, "weights of shape (4, 3)", "(4, 2)",
                 id="weights-shape"),
    pytest.param(_with(means=_set((2, 1, 3, 0), np.nan)), 102, "finite means", "NaN",
                 id="nan-mean"),
    pytest.param(_with(covariances=_set((3, 0, 0, 1, 1), np.inf)), 103, "finite covariances",
                 "infinity", id="inf-covariance"),
    pytest.param(_with(weights=lambda w: np.tile([0.5, 0.3, 0.1], (B, 1))), 100,
                 "summing to 1", "0.9", id="weights-do-not-sum"),
    pytest.param(_with(weights=lambda w: np.tile([1.2, -0.1, -0.1], (B, 1))), 100,
                 "non-negative", "-0.1", id="negative-weight"),
    pytest.param(_with(covariances=_set((1, 2, 4, 0, 1), 0.02)), 101, "symmetric",
                 "0.02", id="asymmetric"),
    pytest.param(_with(covariances=_set((2, 0, 1, 1, 1), -0.04)), 102, "positive-definite",
                 "-0.04", id="indefinite"),
    pytest.param(_with(covariances=lambda c: c[..., :1, :]), None, "covariances of shape",
                 "(4, 3, 5, 1, 2)", id="covariance-shape"),
    pytest.param(_with(means=lambda m: m.astype(np.int64)), None, "floating dtype", "int64",
                 id="integer-means"),
    pytest.param(lambda: "not a forecast", None, "Forecast", "str", id="wrong-type"),
    pytest.param(_with(means=_set((1, 0, 2, 1), 1e200)), 101, "means within 1e+06 m",
                 "1e+200 m", id="absurd-mean"),
    pytest.param(_with(covariances=_set((2, 1, 0, 0, 0), 1e-150)), 102,
                 "variances from 1e-12 to 1e+12 m²", "1e-150", id="absurd-small-variance"),
    pytest.param(_with(covariances=_set((3, 2, 4, 1, 1), 1e20)), 103,
                 "variances from 1e-12", "1e+20", id="absurd-large-variance"),
]


@pytest.mark.parametrize(("make", "instance", "expected", "got"), CASES)
def test_invalid_forecasts_are_refused_with_a_useful_message(make, instance, expected, got):
    with pytest.raises(ForecastError) as info:
        validate_forecast(make(), _history(), "my_predictor")
    message = str(info.value)
    assert message.startswith("predictor 'my_predictor': invalid forecast")
    assert expected in message and got in message
    if instance is not None:
        assert f"at instance id {instance}:" in message
    assert isinstance(info.value, PedbenchError)


def test_a_valid_forecast_passes_unchanged():
    forecast = Forecast(**_valid())
    assert validate_forecast(forecast, _history(), "p") is forecast
    unimodal = Forecast(means=np.zeros((B, 1, T, 2)), covariances=None, weights=np.ones((B, 1)))
    assert validate_forecast(unimodal, _history(), "p").is_unimodal


def test_weights_within_tolerance_are_accepted_and_not_renormalised():
    fields = _valid()
    fields["weights"] = fields["weights"] + np.array([5e-7, 0, 0])
    forecast = validate_forecast(Forecast(**fields), _history(), "p")
    assert forecast.weights[0, 0] == pytest.approx(1 / 3 + 5e-7, abs=1e-15)

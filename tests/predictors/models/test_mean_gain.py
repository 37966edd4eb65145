"""The mean mode's gain: fitted on val by least squares, applied to mode 0 only, kept in the
checkpoint, and off when asked."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmark.data.format import Dataset, open_dataset
from benchmark.protocol import Forecast, History
from predictors.dipa import DiPA
from predictors.models.mean_gain import GAIN_RANGE, cv_path, fit_gain, with_gain
from predictors.models.modelfile import CONFIG_FILE, CheckpointError
from tests.helpers import write_tiny_dataset

FAST = {"epochs": 4, "patience": 2}


@pytest.fixture(scope="module")
def walks(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    out = tmp_path_factory.mktemp("walks") / "walks"
    return open_dataset(write_tiny_dataset(out, seed=5, counts={"train": 600, "val": 150,
                                                                "test": 100},
                                           crop_size=None, with_keypoints=False))


def _overshooting(split, factor: float):
    """A predict function whose mode 0 is constant velocity plus ``factor`` times the true
    deviation from it (mode 1: the truth itself), as if it had learnt a correction
    ``factor`` times too strong."""
    future = {int(i): f for i, f in zip(split.instance_ids, split.future, strict=True)}

    def predict(history: History) -> Forecast:
        truth = np.stack([future[int(i)] for i in history.instance_ids])
        anchor = cv_path(history)
        means = np.stack([anchor + factor * (truth - anchor), truth], axis=1)
        return Forecast(means=means, covariances=None,
                        weights=np.full((len(truth), 2), 0.5))
    return predict


@pytest.mark.parametrize(("factor", "gain"), [(2.0, 0.5), (4.0, 0.25), (0.8, 1.25),
                                              (0.25, GAIN_RANGE[1]), (-1.0, GAIN_RANGE[0])])
def test_the_gain_undoes_a_correction_of_known_size(walks, factor, gain):
    val = walks.split("val")
    assert fit_gain(_overshooting(val, factor), val, frozenset({"positions"})) == \
        pytest.approx(gain, rel=1e-9)


def test_an_empty_split_or_no_correction_keeps_gain_1_and_a_report_can_skip_the_clip(walks):
    val = walks.split("val")
    inputs = frozenset({"positions"})
    empty = walks.split("val").__class__(walks, "val", np.array([], dtype=np.int64))
    assert len(empty) == 0 and fit_gain(_overshooting(val, 2.0), empty, inputs) == 1.0
    assert fit_gain(_overshooting(val, 0.0), val, inputs) == 1.0  # CV itself: nothing to scale
    assert fit_gain(_overshooting(val, -1.0), val, inputs, clip=False) == pytest.approx(-1.0)


def test_the_gain_scales_mode_0_about_constant_velocity_and_nothing_else(walks):
    test = walks.split("test")
    history = test.history_batch(np.arange(len(test)), frozenset({"positions"}))
    forecast = _overshooting(test, 2.0)(history)
    scaled = with_gain(forecast, history, 0.5)
    np.testing.assert_allclose(scaled.means[:, 0], test.future, atol=1e-9)
    np.testing.assert_array_equal(scaled.means[:, 1], forecast.means[:, 1])
    assert scaled.weights is forecast.weights and with_gain(forecast, history, 1.0) is forecast
    np.testing.assert_allclose(with_gain(forecast, history, 0.0).means[:, 0], cv_path(history))


def test_dipa_fits_the_gain_on_val_keeps_it_and_applies_it(walks, tmp_path):
    train, val, test = (walks.split(s) for s in ("train", "val", "test"))
    plain = DiPA(threads=1, calibrate_mean_mode=False, **FAST)
    plain.fit(train, val, seed=0, progress=False)
    calibrated = DiPA(threads=1, **FAST)
    calibrated.fit(train, val, seed=0, progress=False)
    assert plain.mean_gain == 1.0 and "mean_gain" not in plain.training
    # Same training, then the gain that least squares gives on val for that network.
    assert calibrated.mean_gain == pytest.approx(fit_gain(plain.predict, val,
                                                          frozenset({"positions"})))
    assert calibrated.mean_gain != 1.0 and calibrated.training["mean_gain"] == \
        calibrated.mean_gain
    history = test.history_batch(np.arange(len(test)), frozenset({"positions"}))
    expected = with_gain(plain.predict(history), history, calibrated.mean_gain)
    np.testing.assert_allclose(calibrated.predict(history).means, expected.means, atol=1e-9)

    calibrated.save(tmp_path / "ckpt")
    again = DiPA(threads=1, **FAST)
    again.load(tmp_path / "ckpt")
    assert again.mean_gain == calibrated.mean_gain
    np.testing.assert_array_equal(again.predict(history).means,
                                  calibrated.predict(history).means)


@pytest.mark.parametrize("gain", [-0.5, 2.5, "1"])
def test_a_checkpoint_with_an_impossible_gain_is_refused(walks, tmp_path, gain):
    predictor = DiPA(threads=1, **FAST)
    predictor.fit(walks.split("train"), walks.split("val"), seed=0, progress=False)
    predictor.save(tmp_path)
    payload = json.loads((tmp_path / CONFIG_FILE).read_text())
    payload["calibration"]["mean_gain"] = gain
    (tmp_path / CONFIG_FILE).write_text(json.dumps(payload))
    with pytest.raises(CheckpointError, match=r"calibration.mean_gain .* train again"):
        DiPA(threads=1, **FAST).load(tmp_path)

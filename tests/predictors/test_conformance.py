"""Conformance of every registered predictor, built-in or installed plugin, on a tiny batch.

Parametrised over ``registry.names()`` (the real entry points), so an installed third-party
predictor is checked too. A plugin that fails to *import* (a module not written yet, an
optional dependency missing) is skipped with its error; any other failure fails.

A predictor that is not translation-equivariant on purpose (for example one that uses
absolute map positions) opts out of that one test with a class attribute
``translation_equivariant = False``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from benchmark import registry
from benchmark.data.format import Dataset, open_dataset
from benchmark.errors import RegistryError
from benchmark.protocol import INPUT_NAMES, Forecast, History, is_trainable, validate_forecast

BATCH_ROWS = np.arange(8)
OFFSET_M = np.array([1000.0, 1000.0])


@dataclass
class Prepared:
    name: str
    predictor: object
    dataset: Dataset
    checkpoint: Path | None


@pytest.fixture(scope="module", params=registry.names())
def prepared(
    request: pytest.FixtureRequest, tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory
) -> Prepared:
    """The predictor created with its defaults, trained on the tiny dataset if it learns."""
    name = request.param
    try:
        _, predictor = registry.create(name)
    except RegistryError as exc:
        if isinstance(exc.__cause__, ImportError):
            pytest.skip(f"predictor {name!r} cannot be imported here: {exc}")
        raise
    dataset = open_dataset(tiny_dataset)
    checkpoint = None
    if is_trainable(predictor):
        predictor.fit(dataset.split("train"), dataset.split("val"), seed=0, progress=False)
        checkpoint = tmp_path_factory.mktemp(f"checkpoint-{name}")
        predictor.save(checkpoint)
    return Prepared(name, predictor, dataset, checkpoint)


def batch(p: Prepared) -> History:
    return p.dataset.split("test").history_batch(BATCH_ROWS, frozenset(p.predictor.inputs))


def test_declares_inputs_and_a_json_config(prepared: Prepared) -> None:
    inputs = prepared.predictor.inputs
    assert inputs and set(inputs) <= INPUT_NAMES
    config = registry.predictor_config(prepared.predictor)
    assert isinstance(config, dict)


def test_forecast_is_valid_and_shaped(prepared: Prepared) -> None:
    history = batch(prepared)
    forecast = validate_forecast(prepared.predictor.predict(history), history, prepared.name)
    b, k, t = len(BATCH_ROWS), forecast.num_modes, len(history.future_timestamps)
    assert forecast.means.shape == (b, k, t, 2)
    assert forecast.weights.shape == (b, k)
    if forecast.covariances is not None:
        assert forecast.covariances.shape == (b, k, t, 2, 2)
    # Forecasts are world-frame: near the last observed position, not near the origin.
    start = forecast.means[:, :, 0] - history.positions[:, None, -1]
    assert np.all(np.linalg.norm(start, axis=-1) < 5.0)


def assert_same_forecast(a: Forecast, b: Forecast) -> None:
    np.testing.assert_array_equal(a.means, b.means)
    np.testing.assert_array_equal(a.weights, b.weights)
    assert (a.covariances is None) == (b.covariances is None)
    if a.covariances is not None:
        np.testing.assert_array_equal(a.covariances, b.covariances)


def test_same_input_gives_the_same_forecast(prepared: Prepared) -> None:
    history = batch(prepared)
    assert_same_forecast(prepared.predictor.predict(history), prepared.predictor.predict(history))


def test_save_and_load_reproduce_the_predictions(prepared: Prepared) -> None:
    if prepared.checkpoint is None:
        pytest.skip(f"predictor {prepared.name!r} does not train")
    _, fresh = registry.create(prepared.name)
    fresh.load(prepared.checkpoint)
    history = batch(prepared)
    assert_same_forecast(fresh.predict(history), prepared.predictor.predict(history))


def test_translating_the_history_translates_the_forecast(prepared: Prepared) -> None:
    if getattr(prepared.predictor, "translation_equivariant", True) is False:
        pytest.skip(f"predictor {prepared.name!r} declares translation_equivariant = False")
    history = batch(prepared)
    views = history.views
    if views is not None:  # the cameras move with the world
        views = views + np.array([*OFFSET_M, 0.0])
    moved = dataclasses.replace(history, positions=history.positions + OFFSET_M, views=views)
    base, shifted = prepared.predictor.predict(history), prepared.predictor.predict(moved)
    np.testing.assert_allclose(shifted.means, base.means + OFFSET_M, rtol=1e-6, atol=0)
    np.testing.assert_allclose(shifted.weights, base.weights, rtol=1e-5, atol=1e-6)
    if base.covariances is not None:
        np.testing.assert_allclose(shifted.covariances, base.covariances, rtol=1e-4, atol=1e-9)

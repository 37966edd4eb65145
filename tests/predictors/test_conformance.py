"""Conformance of every registered predictor, built-in or installed plugin, on a tiny batch.

Parametrised over ``registry.names()`` (the real entry points), so an installed third-party
predictor is checked too, and over the example plugin in ``examples/third_party_predictor``,
registered here through a fake distribution when it is not installed. A plugin that fails to
*import* (a module not written yet, an optional dependency missing) is skipped with its
error; any other failure fails.

Each learned predictor trains once per module, with the few epochs of :data:`TINY_OPTIONS`:
the checks are of the protocol (what a forecast may depend on), not of accuracy.

A predictor that is not translation-equivariant on purpose (for example one that uses
absolute map positions) opts out of that one test with a class attribute
``translation_equivariant = False``.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from benchmark import registry
from benchmark.data.format import MANIFEST, Dataset, Split, amend_dataset, open_dataset
from benchmark.errors import RegistryError
from benchmark.protocol import INPUT_NAMES, Forecast, History, is_trainable, validate_forecast
from benchmark.runner import forecasts
from tests.benchmark.test_registry import entry_points_under, write_fake_distribution
from tests.test_third_party_example import DISTRIBUTION, EXAMPLE, PROJECT, VERSION
from tests.test_third_party_example import NAME as EXAMPLE_NAME

BATCH_ROWS = np.arange(8)
OFFSET_M = np.array([1000.0, 1000.0])
#: Options that make each learned predictor train in seconds on the tiny dataset; one torch
#: thread, as tests share the machine with other jobs (every core oversubscribes it).
TINY_OPTIONS: dict[str, dict[str, Any]] = {
    "dipa": {"epochs": 2},
    "app_pose": {"epochs": 2, "threads": 1},
    "app_net": {"epochs": 2, "pose_epochs": 1, "finetune_epochs": 1, "threads": 1},
}
FUTURE_FILE = "splits/test/future.npy"
PREDICTORS = sorted({*registry.names(), EXAMPLE_NAME})


@dataclass
class Prepared:
    name: str
    options: dict[str, Any]
    predictor: object
    dataset: Dataset
    checkpoint: Path | None

    def fresh(self) -> object:
        """A new predictor of the same options, given the trained checkpoint if it learns."""
        _, predictor = registry.create(self.name, self.options)
        if self.checkpoint is not None:
            predictor.load(self.checkpoint)
        return predictor


@pytest.fixture(scope="module")
def example_registered(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """The example plugin among the registry's entry points for this module, through a fake
    dist-info beside the real ones when it is not installed."""
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv(registry.DISABLE_ENV, raising=False)
        if EXAMPLE_NAME not in registry.names():
            root = tmp_path_factory.mktemp("site")
            write_fake_distribution(root, DISTRIBUTION, VERSION,
                                    PROJECT["entry-points"]["pedbench.predictors"])
            real = registry._entry_points()
            mp.setattr(registry, "_entry_points", lambda: (*real, *entry_points_under(root)))
            mp.syspath_prepend(str(EXAMPLE))
        yield


@pytest.fixture(scope="module", params=PREDICTORS)
def prepared(
    request: pytest.FixtureRequest, tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory,
    example_registered: None,
) -> Prepared:
    """The predictor created with its tiny options, trained on the tiny dataset and saved
    if it learns."""
    name = request.param
    options = TINY_OPTIONS.get(name, {})
    try:
        _, predictor = registry.create(name, options)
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
    return Prepared(name, options, predictor, dataset, checkpoint)


@pytest.fixture(scope="module")
def noisy_futures(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    """A copy of the tiny dataset whose test futures are random noise, everything else the
    same bytes (so its fingerprint differs only through that one file's hash)."""
    copy = tmp_path_factory.mktemp("noise") / tiny_dataset.name
    shutil.copytree(tiny_dataset, copy)
    original = open_dataset(copy)
    shape = original.split("test").future.shape
    noise = np.random.default_rng(1).normal(0.0, 100.0, size=shape)
    return amend_dataset(original, {FUTURE_FILE: noise}, {})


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
    history = batch(prepared)
    assert_same_forecast(prepared.fresh().predict(history), prepared.predictor.predict(history))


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


def joined(parts: list[Forecast]) -> Forecast:
    covariances = None
    if parts[0].covariances is not None:
        covariances = np.concatenate([f.covariances for f in parts])
    return Forecast(means=np.concatenate([f.means for f in parts]), covariances=covariances,
                    weights=np.concatenate([f.weights for f in parts]))


def split_forecast(split: Split, predictor: object, name: str) -> Forecast:
    """The validated forecasts over a whole split, in the harness's own batches."""
    return joined([f for f, _, _ in forecasts(split, predictor, name, progress=False)])


def assert_identical_bytes(a: Forecast, b: Forecast) -> None:
    assert_same_forecast(a, b)  # readable differences first; then -0.0, NaN payloads, dtype
    for field in ("means", "weights", "covariances"):
        x, y = getattr(a, field), getattr(b, field)
        if x is not None:
            assert (x.dtype, x.shape, x.tobytes()) == (y.dtype, y.shape, y.tobytes()), field


def test_the_noise_copy_differs_only_in_the_test_futures(
    tiny_dataset: Path, noisy_futures: Dataset
) -> None:
    """The future-noise check below is only as strong as its copy: the same files but the
    test futures, which are replaced everywhere (no future position survives)."""
    original = open_dataset(tiny_dataset)
    files = json.loads((tiny_dataset / MANIFEST).read_text("utf-8"))["files"]
    noisy_files = json.loads((noisy_futures.path / MANIFEST).read_text("utf-8"))["files"]
    assert sorted(files) == sorted(noisy_files)
    assert [rel for rel in files if files[rel] != noisy_files[rel]] == [FUTURE_FILE]
    clean, noisy = original.split("test"), noisy_futures.split("test")
    assert not np.isclose(clean.future, noisy.future).any()
    np.testing.assert_array_equal(clean.history, noisy.history)
    assert original.fingerprint != noisy_futures.fingerprint


def test_forecasts_do_not_depend_on_the_test_futures(
    prepared: Prepared, noisy_futures: Dataset
) -> None:
    """No predictor sees the future (DESIGN §3): the one checkpoint, loaded into two fresh
    predictors (no retraining), forecasts the test split of the dataset and of its copy whose
    test futures are noise byte for byte alike, through the harness's batches."""
    clean = split_forecast(prepared.dataset.split("test"), prepared.fresh(), prepared.name)
    noisy = split_forecast(noisy_futures.split("test"), prepared.fresh(), prepared.name)
    assert_identical_bytes(clean, noisy)


def test_a_batch_forecasts_each_instance_as_if_alone(prepared: Prepared) -> None:
    """An instance's forecast depends on its own history, not on the rest of its batch
    (DESIGN §3): the whole test split in one call against one call per instance.

    Means agree to 1e-6 m. Weights agree to 1e-6, the validator's own tolerance on their
    sum. Each covariance matrix agrees to 1e-5 of its largest entry: the learned predictors
    compute in float32 (eps 1.2e-7), and another batch size reorders their sums by a few
    ulps (measured: 6e-7 of the matrix, 5e-7 m on the means, 3e-9 on the weights); 1e-5 is
    far below anything a metric resolves.
    """
    split = prepared.dataset.split("test")
    inputs = frozenset(prepared.predictor.inputs)
    rows = np.arange(len(split))
    together = prepared.predictor.predict(split.history_batch(rows, inputs))
    alone = joined([prepared.predictor.predict(split.history_batch(rows[i : i + 1], inputs))
                    for i in rows])
    np.testing.assert_allclose(together.means, alone.means, rtol=0, atol=1e-6)
    np.testing.assert_allclose(together.weights, alone.weights, rtol=0, atol=1e-6)
    assert (together.covariances is None) == (alone.covariances is None)
    if alone.covariances is not None:
        change = np.abs(together.covariances - alone.covariances).max(axis=(-2, -1))
        np.testing.assert_array_less(change, 1e-5 * np.abs(alone.covariances).max(axis=(-2, -1)))

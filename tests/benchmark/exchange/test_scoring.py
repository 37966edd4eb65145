"""Scoring a forecast file: the plugins' validator and metrics, the same per-instance values
bit for bit as a plugin returning the same forecasts, an ordinary record that says where
the forecasts came from, and one sentence naming file, field and instance id for each
fault."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from benchmark import registry, runner
from benchmark.data.format import open_dataset
from benchmark.exchange.export import export_split, opaque_ids
from benchmark.exchange.forecast_file import ForecastFileError, write_forecast_file
from benchmark.exchange.scoring import record_target, score_forecasts
from benchmark.protocol import Forecast, ForecastError, History
from benchmark.results import FORECASTS, read_record, read_table, record_path, write_record
from tests.helpers import write_tiny_dataset


class ThreeModes:
    """A multimodal plugin: constant velocity at 0.5, 1 and 1.5 times the speed, weights
    0.2 / 0.5 / 0.3, isotropic variance growing with time."""

    inputs = frozenset({"positions"})

    def predict(self, history: History) -> Forecast:
        _, cv = registry.create("cv")
        base = cv.predict(history).means  # (B, 1, T, 2)
        last = history.positions[:, None, None, -1]
        means = last + (base - last) * np.array([0.5, 1.0, 1.5])[None, :, None, None]
        cov = np.zeros((*means.shape, 2))
        cov[..., 0, 0] = cov[..., 1, 1] = 0.01 + history.future_timestamps[None, None, :]
        weights = np.tile([0.2, 0.5, 0.3], (history.batch_size, 1))
        return Forecast(means, cov, weights)


def forecasts_of(predictor, export: Path, out: Path) -> Path:
    """Write ``predictor``'s forecasts for every instance of ``export`` as a forecast file,
    from the export's files alone, as another framework would."""
    ids = pd.read_parquet(export / "index.parquet")["instance_id"].to_numpy()
    history = History(np.load(export / "positions.npy"), np.load(export / "timestamps.npy"),
                      np.load(export / "future_timestamps.npy"), None, None, ids)
    write_forecast_file(out, ids, predictor.predict(history))
    return out


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("scoring") / "tiny"
    return open_dataset(write_tiny_dataset(path, crop_size=None, subsets={"initiation": [
        2, 3, 5, 7, 11, 13, 17, 19, 23]}, counts={"train": 8, "val": 4, "test": 300}))


@pytest.fixture(scope="module")
def export(dataset, tmp_path_factory) -> Path:
    return export_split(dataset, tmp_path_factory.mktemp("export") / "export", progress=False)


@pytest.fixture(scope="module")
def cv_file(export, tmp_path_factory) -> Path:
    return forecasts_of(registry.create("cv")[1], export,
                        tmp_path_factory.mktemp("cv") / "cv.npz")


def _same_tables(a, b) -> None:
    np.testing.assert_array_equal(a.instance_ids, b.instance_ids)
    np.testing.assert_array_equal(a.pedestrian_ids, b.pedestrian_ids)
    assert {m: set(v) for m, v in a.values.items()} == {m: set(v) for m, v in b.values.items()}
    for metric, by_horizon in a.values.items():
        for horizon, values in by_horizon.items():
            assert values.tobytes() == b.values[metric][horizon].tobytes(), (metric, horizon)
    assert list(a.sets) == list(b.sets)
    for name, rows in a.sets.items():
        assert (rows is None and b.sets[name] is None) or np.array_equal(rows, b.sets[name])
    for field in ("weights", "closest"):
        x, y = getattr(a, field), getattr(b, field)
        assert (x is None and y is None) or x.tobytes() == y.tobytes(), field


def test_cv_as_a_plugin_and_as_a_forecast_file_give_identical_values(dataset, cv_file,
                                                                      tmp_path):
    plugin = runner.run(runner.RunConfig("cv", dataset=dataset.path, results_dir=tmp_path,
                                         progress=False), dataset)
    record, table = score_forecasts(cv_file, dataset, "cv-file")
    path = record_path(tmp_path, "tiny", "cv-file")
    written = write_record(path, record, table)
    _same_tables(read_table(plugin.path, plugin.record), read_table(path, written))
    assert written.evaluations == plugin.record.evaluations
    assert list(written.evaluations) == ["full", "motion_changes", "initiation"]


def test_a_multimodal_forecast_file_scores_as_the_plugin_that_made_it(dataset, export,
                                                                      tmp_path):
    file = forecasts_of(ThreeModes(), export, tmp_path / "three.npz")
    scores = runner.score(dataset, ThreeModes(), "three", progress=False)
    plugin = runner.instance_table(scores, dataset)
    record, table = score_forecasts(file, dataset, "three")
    _same_tables(plugin, table)
    assert record.evaluations == runner.evaluations(plugin, dataset)
    assert "NLL" in record.full.metrics and record.full.calibration is not None


def test_the_record_says_the_forecasts_came_from_a_file(dataset, cv_file):
    record, _ = score_forecasts(cv_file, dataset, "cv-file", inputs=["positions"])
    sha = __import__("hashlib").sha256(cv_file.read_bytes()).hexdigest()
    entry = record.predictor
    assert (entry.name, entry.distribution, entry.version, entry.source) == (
        "cv-file", "forecast-file", sha[:12], FORECASTS)
    assert entry.config == {"forecasts": "cv.npz", "forecasts_sha256": sha}
    assert (entry.inputs, entry.modes, entry.checkpoint_sha256) == (("positions",), 1, None)
    assert record.seed == 0 and record.runtime.instances_per_s is None
    assert record.dataset.fingerprint == dataset.fingerprint


def test_the_name_and_inputs_are_checked_before_the_file_is_read(dataset, tmp_path):
    missing = tmp_path / "nowhere.npz"
    with pytest.raises(Exception, match=r"^--name '\.\./x' cannot be used as a file name"):
        score_forecasts(missing, dataset, "../x")
    with pytest.raises(ForecastFileError, match=r"--inputs names crops, which dataset "
                                                "'tiny' does not have"):
        score_forecasts(missing, dataset, "x", inputs=["positions", "crops"])
    with pytest.raises(ForecastFileError, match=r"--inputs 'position' is not a list of "
                                                "inputs; name some of crops, keypoints"):
        score_forecasts(missing, dataset, "x", inputs=["position"])


def test_a_forecast_file_record_never_replaces_a_plugin_record(dataset, cv_file, tmp_path):
    runner.run(runner.RunConfig("cv", dataset=dataset.path, results_dir=tmp_path,
                                progress=False), dataset)
    with pytest.raises(ForecastFileError, match=r"cv.json holds the record of plugin 'cv' "
                                                r"\(pedbench .*choose another --name"):
        record_target(tmp_path, dataset, "cv")
    path = record_target(tmp_path, dataset, "mine")
    write_record(path, *score_forecasts(cv_file, dataset, "mine"))
    assert record_target(tmp_path, dataset, "mine") == path  # re-scoring replaces it
    assert read_record(path).predictor.from_forecasts


def _fields(file: Path) -> dict[str, np.ndarray]:
    with np.load(file) as data:
        return {k: np.array(data[k]) for k in data.files}


def _edit(fields: dict[str, np.ndarray], case: str) -> tuple[dict[str, np.ndarray], str]:
    """Break ``fields`` (of the cv file) one way; returns them and the id or field that the
    error must name."""
    ids, means, weights = fields["instance_id"], fields["means"], fields["weights"]
    if case == "missing":
        kept = np.argsort(ids)[1:]
        return dict(instance_id=ids[kept], means=means[kept], weights=weights[kept]), \
            rf"field 'instance_id' lacks instance id {ids.min()} and 0 other\(s\) of the " \
            "test split; forecast every instance of the export"
    if case == "unknown":
        ids = ids.copy()
        ids[4] = 12345
        return dict(fields, instance_id=ids), \
            r"field 'instance_id' holds instance id 12345 \(row 4\), which is not in the " \
            "test split; forecast only the ids of the export's index.parquet"
    if case == "other-build":
        return dict(fields, instance_id=opaque_ids("f" * 64, np.arange(len(ids)))), \
            r"field 'instance_id' holds instance id \d+ \(row 0\), which is not in the test " \
            r"split; none of its ids is an instance of dataset 'tiny' \(fingerprint"
    if case == "duplicate":
        ids = ids.copy()
        ids[9] = ids[2]
        return dict(fields, instance_id=ids), \
            rf"field 'instance_id' holds instance id {ids[2]} at rows 2 and 9; give each " \
            "instance one forecast"
    if case == "nan":
        means = means.copy()
        means[7, 0, 12, 1] = np.nan
        return dict(fields, means=means), \
            rf"invalid forecast at instance id {ids[7]}: expected finite means, got NaN"
    if case == "weights":
        two = np.concatenate([means, means], axis=1)
        weights = np.full((len(ids), 2), 0.5)
        weights[5, 1] = 0.5 - 2e-6
        return dict(fields, means=two, weights=weights), \
            rf"invalid forecast at instance id {ids[5]}: expected weights summing to 1 " \
            r"within 1e-06, got a sum of 0.99999"
    if case == "covariance":
        cov = np.zeros((*means.shape, 2))
        cov[..., 0, 0] = cov[..., 1, 1] = 0.1
        cov[11, 0, 3] = [[0.1, 0.2], [0.2, 0.1]]
        return dict(fields, covariances=cov), \
            rf"invalid forecast at instance id {ids[11]}: expected positive-definite " \
            r"covariances, got \[\[0.1, 0.2\], \[0.2, 0.1\]\] at mode 0, step 3"
    if case == "horizons":
        return dict(fields, means=means[:, :, :29]), \
            r"field 'means' has shape \(300, 1, 29, 2\); expected \(N=300, K from 1 to 10, " \
            r"T=30, 2\): a row per instance id, K modes, the 30 future steps"
    if case == "weights-shape":
        return dict(fields, weights=weights[:, 0]), \
            r"field 'weights' has shape \(300,\); expected \(N=300, K=1\)"
    raise AssertionError(case)


CASES = ["missing", "unknown", "other-build", "duplicate", "nan", "weights", "covariance",
         "horizons", "weights-shape"]


@pytest.mark.parametrize("case", CASES)
def test_each_fault_is_one_sentence_naming_file_field_and_instance(dataset, cv_file,
                                                                   tmp_path, case):
    fields, message = _edit(_fields(cv_file), case)
    broken = tmp_path / f"{case}.npz"
    np.savez(broken, **fields)
    with pytest.raises((ForecastFileError, ForecastError)) as info:
        score_forecasts(broken, dataset, "broken")
    text = str(info.value)
    assert text.startswith(f"forecast file {broken}: "), text
    assert re.search(message, text), text
    assert "\n" not in text

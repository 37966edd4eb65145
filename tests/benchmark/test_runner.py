"""The harness path: train-if-needed, validation before scoring, records, resume."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from benchmark import checkpoints, registry, runner
from benchmark.data.format import open_dataset
from benchmark.errors import PedbenchError
from benchmark.protocol import Forecast, ForecastError, History
from benchmark.registry import PluginInfo
from benchmark.results import read_instances, read_record
from tests.helpers import write_tiny_dataset
from tests.records import STORED_REL

PLUGIN = PluginInfo(name="fake", value="tests:Fake", distribution="fake-dist", version="9.9")


class Fake:
    """A trainable predictor: predicts the last position plus a learned offset."""

    inputs = frozenset({"positions"})

    def __init__(self, offset: float = 0.0, fail_after_fit: bool = False, broken: str = "") -> None:
        self.config = {"offset": offset}
        self.offset = None
        self.fits: list[dict] = []
        self.fail_after_fit = fail_after_fit
        self.broken = broken

    def fit(self, train, val, *, seed, progress, workdir=None):
        self.fits.append({"seed": seed, "workdir": workdir,
                          "resumed": workdir is not None and (workdir / "partial").exists()})
        if workdir is not None:
            (workdir / "partial").write_text("epoch 1")
        if self.fail_after_fit:
            raise KeyboardInterrupt
        self.offset = self.config["offset"]

    def save(self, directory: Path) -> None:
        (directory / "model.json").write_text(json.dumps({"offset": self.offset}))

    def load(self, directory: Path) -> None:
        self.offset = json.loads((directory / "model.json").read_text())["offset"]

    def predict(self, history: History) -> Forecast:
        b, t = history.batch_size, len(history.future_timestamps)
        means = np.repeat(history.positions[:, None, -1:, :], t, axis=2) + self.offset
        if self.broken == "nan":
            means[-1] = np.nan
        return Forecast(means=means, covariances=None, weights=np.ones((b, 1)))


@pytest.fixture()
def dataset(tmp_path: Path):
    return open_dataset(write_tiny_dataset(tmp_path / "ds", crop_size=None, with_keypoints=False))


@pytest.fixture()
def fake(monkeypatch):
    made: list[Fake] = []

    def create(name, config=None, *, builtin_only=None):
        if name != "fake":
            return real_create(name, config, builtin_only=builtin_only)
        made.append(Fake(**(config or {})))
        return PLUGIN, made[-1]

    def default_config(info):
        return Fake().config if info is PLUGIN else real_default_config(info)

    real_create, real_default_config = registry.create, registry.default_config
    monkeypatch.setattr(registry, "create", create)
    monkeypatch.setattr(registry, "default_config", default_config)
    return made


def _run(dataset, tmp_path, **kwargs):
    cfg = runner.RunConfig(predictor=kwargs.pop("predictor", "fake"),
                           results_dir=tmp_path / "results", progress=False, **kwargs)
    return runner.run(cfg, dataset)


def test_trains_once_then_reuses_the_matching_checkpoint(dataset, tmp_path, fake):
    first = _run(dataset, tmp_path, config={"offset": 0.5})
    assert first.checkpoint.trained_now and len(fake[0].fits) == 1
    second = _run(dataset, tmp_path, config={"offset": 0.5})
    assert not second.checkpoint.trained_now and fake[1].fits == []
    assert fake[1].offset == 0.5
    assert second.record.predictor.checkpoint_sha256 == first.checkpoint.sha256
    assert second.record.evaluations == first.record.evaluations


def test_a_different_config_or_seed_retrains_from_scratch(dataset, tmp_path, fake):
    _run(dataset, tmp_path, config={"offset": 0.5})
    _run(dataset, tmp_path, config={"offset": 0.25})
    assert fake[1].fits and not fake[1].fits[0]["resumed"]
    _run(dataset, tmp_path, config={"offset": 0.25}, seed=3)
    assert fake[2].fits[0]["seed"] == 3 and not fake[2].fits[0]["resumed"]


def test_each_config_and_seed_keeps_a_checkpoint_of_its_own(dataset, tmp_path, fake,
                                                            monkeypatch):
    monkeypatch.setenv("PEDBENCH_HOME", str(tmp_path / "home"))  # no other test's checkpoints
    default = _run(dataset, tmp_path).checkpoint.directory
    assert default == checkpoints.checkpoint_dir(dataset, "fake")
    before = (default / checkpoints.COMPLETE).read_bytes()
    other = _run(dataset, tmp_path, config={"offset": 0.25}).checkpoint
    seeded = _run(dataset, tmp_path, seed=1).checkpoint
    assert other.trained_now and seeded.trained_now
    folders = {default.name, other.directory.name, seeded.directory.name}
    assert len(folders) == 3 and all(re.fullmatch(r"fake(@[0-9a-f]{12})?", f) for f in folders)
    assert (default / checkpoints.COMPLETE).read_bytes() == before
    # Going back to any of them loads it; an option equal to the default is the default.
    assert not _run(dataset, tmp_path).checkpoint.trained_now
    assert not _run(dataset, tmp_path, config={"offset": 0.25}).checkpoint.trained_now
    again = _run(dataset, tmp_path, config={"offset": 0.0}).checkpoint
    assert not again.trained_now and again.directory == default
    assert [f for f in fake if f.fits] == fake[:3]


def test_another_dataset_build_never_reuses_a_checkpoint(tmp_path, fake):
    a = open_dataset(write_tiny_dataset(tmp_path / "a", crop_size=None, seed=1))
    b = open_dataset(write_tiny_dataset(tmp_path / "b", crop_size=None, seed=2))
    assert a.name == b.name and a.fingerprint != b.fingerprint
    _run(a, tmp_path)
    _run(b, tmp_path)
    assert fake[1].fits, "a checkpoint trained on other data was reused"


@pytest.mark.parametrize("manifest_name, name", [
    ("my set", "my-set"), ("données", "donnees"), ("../../../victim", "victim"),
    ("/tmp/x", "tmp-x"), ("数据", "dataset"),
])
def test_a_dataset_whose_manifest_name_is_no_file_name_trains_and_records_under_a_valid_one(
        tmp_path, fake, monkeypatch, manifest_name, name):
    """A manifest written by hand or by a pedbench without the name rule: the dataset is
    not refused after training, it is read under the derived name."""
    monkeypatch.setenv("PEDBENCH_HOME", str(tmp_path / "home"))
    folder = write_tiny_dataset(tmp_path / "ds", crop_size=None, with_keypoints=False)
    manifest = folder / "manifest.json"
    manifest.write_text(json.dumps({**json.loads(manifest.read_text()), "name": manifest_name}))
    dataset = open_dataset(folder)
    assert dataset.name == name
    outcome = _run(dataset, tmp_path)
    assert outcome.checkpoint.trained_now
    assert outcome.path == tmp_path / "results" / name / "fake.json"
    assert read_record(outcome.path).dataset.name == name
    assert outcome.checkpoint.directory == (
        tmp_path / "home" / "checkpoints" / f"{name}-{dataset.fingerprint[:12]}" / "fake")


def test_interrupted_training_resumes_in_the_same_folder(dataset, tmp_path, fake):
    with pytest.raises(KeyboardInterrupt):
        _run(dataset, tmp_path, config={"fail_after_fit": True})
    directory = checkpoints.checkpoint_dir(dataset, "fake")
    staging = checkpoints.training_dir(directory)
    assert staging.is_dir() and not (staging / checkpoints.COMPLETE).exists()
    outcome = _run(dataset, tmp_path, config={"fail_after_fit": False})
    # fail_after_fit is not in the config, so the key matches and the work folder is kept
    assert fake[1].fits[0]["resumed"] and fake[1].fits[0]["workdir"] == staging
    assert outcome.checkpoint.trained_now and outcome.checkpoint.directory == directory
    assert (directory / checkpoints.COMPLETE).is_file() and not staging.exists()


def test_edited_checkpoint_files_are_not_trusted(dataset, tmp_path, fake):
    _run(dataset, tmp_path)
    model = checkpoints.checkpoint_dir(dataset, "fake") / "model.json"
    model.write_text(json.dumps({"offset": 100.0}))
    _run(dataset, tmp_path)
    assert fake[1].fits, "an edited checkpoint was loaded"


def test_invalid_forecast_stops_the_run_naming_predictor_and_instance(dataset, tmp_path, fake):
    with pytest.raises(ForecastError, match=r"'fake'.*instance id \d+.*finite means"):
        _run(dataset, tmp_path, config={"broken": "nan"})
    assert not (tmp_path / "results" / dataset.name / "fake.json").exists()


def test_record_layout_and_per_instance_values(dataset, tmp_path):
    outcome = _run(dataset, tmp_path, predictor="cv")
    record = read_record(outcome.path)
    assert record == outcome.record
    assert record.predictor.distribution == "pedbench"
    assert record.dataset.fingerprint == dataset.fingerprint
    full, motion = record.full, record.evaluations["motion_changes"]
    assert full.n == len(dataset.split("test"))
    assert motion.n == len(dataset.evaluation_set("motion_changes"))
    assert set(full.metrics) == {"RMS", "ADE", "FDE"}
    assert full.horizons == ("1.0", "2.0", "3.0")
    lo, hi = full.metrics["RMS"]["3.0"].ci95
    assert lo <= full.value("RMS", "3.0") <= hi
    values = read_instances(outcome.path, record)
    rms = np.sqrt(np.mean(values["full"].of("RMS", "3.0")))
    assert rms == pytest.approx(full.value("RMS", "3.0"))
    np.testing.assert_array_equal(values["motion_changes"].instance_ids,
                                  dataset.evaluation_set("motion_changes").instance_ids)
    assert record.runtime.instances_per_s > 0


def test_same_inputs_give_the_same_numbers(dataset, tmp_path):
    a = _run(dataset, tmp_path / "1", predictor="da").record
    b = _run(dataset, tmp_path / "2", predictor="da").record
    assert a.evaluations == b.evaluations


def test_predictor_needing_crops_is_skipped_on_a_positions_only_dataset(dataset, tmp_path,
                                                                        monkeypatch):
    class NeedsCrops(Fake):
        inputs = frozenset({"positions", "crops"})

    monkeypatch.setattr(registry, "create", lambda *a, **k: (PLUGIN, NeedsCrops()))
    with pytest.raises(runner.SkipPredictor, match="needs crops"):
        _run(dataset, tmp_path)


def test_horizons_come_from_the_manifest(tmp_path):
    eth_like = open_dataset(write_tiny_dataset(
        tmp_path / "eth", crop_size=None, history_steps=8, future_steps=12, rate_hz=2.5,
        horizons_s=(1.6, 3.2, 4.8)))
    record = _run(eth_like, tmp_path, predictor="cv").record
    assert list(record.full.metrics["ADE"]) == ["1.6", "3.2", "4.8"]


class TwoModes:
    """Constant velocity with weight 0.8 and a mode 100 m away with weight 0.2: the first
    mode is always the closest, so bin 8 has accuracy 1, bin 2 accuracy 0, ECE = 0.2."""

    inputs = frozenset({"positions"})

    def predict(self, history: History) -> Forecast:
        b, t = history.batch_size, len(history.future_timestamps)
        velocity = history.positions[:, -1] - history.positions[:, -2]
        steps = np.arange(1, t + 1)[None, :, None]
        cv = history.positions[:, None, -1] + steps * velocity[:, None]
        means = np.stack([cv, cv + 100.0], axis=1)
        return Forecast(means=means, covariances=None,
                        weights=np.tile([0.8, 0.2], (b, 1)))


@pytest.fixture()
def with_sets(tmp_path: Path):
    """Test rows 0-9 form ``initiation``; ``late_start`` is declared but empty."""
    return open_dataset(write_tiny_dataset(
        tmp_path / "sets", crop_size=None, with_keypoints=False,
        subsets={"initiation": list(range(10)), "late_start": []}))


def test_every_declared_set_is_scored_and_an_empty_one_is_null(with_sets, tmp_path):
    outcome = _run(with_sets, tmp_path, predictor="cv")
    record = read_record(outcome.path)
    evaluations = record.evaluations
    assert outcome.record.sets == ("full", "motion_changes", "initiation", "late_start")
    # the JSON file sorts keys; readers put them back in table order
    assert record.sets == outcome.record.sets
    assert evaluations["initiation"].n == 10
    values = read_instances(outcome.path, record)
    np.testing.assert_array_equal(values["initiation"].instance_ids,
                                  with_sets.split("test").instance_ids[:10])
    assert evaluations["initiation"].value("RMS", "3.0") == pytest.approx(
        np.sqrt(values["full"].of("RMS", "3.0")[:10].mean()))
    empty = evaluations["late_start"]
    assert empty.n == 0
    assert all(e.value is None and e.ci95 == (None, None)
               for by_h in empty.metrics.values() for e in by_h.values())
    assert empty.to_json()["ci95"]["RMS"]["3.0"] == [None, None]
    assert values["late_start"].of("RMS", "3.0").shape == (0,)
    assert all(e.calibration is None for e in evaluations.values())  # unimodal
    assert all("calibration" in e for e in record.to_json()["evaluations"].values())


def test_calibration_of_mode_weights_per_evaluation_set(with_sets, tmp_path, monkeypatch):
    monkeypatch.setattr(registry, "create", lambda *a, **k: (PLUGIN, TwoModes()))
    record = read_record(_run(with_sets, tmp_path).path)
    full = record.full.calibration
    n = record.full.n
    assert full.horizon == "3.0"
    assert full.ece == pytest.approx(0.2, rel=STORED_REL)
    assert full.count == (0, 0, n, 0, 0, 0, 0, 0, n, 0)
    assert full.confidence[8] == pytest.approx(0.8, rel=STORED_REL)
    assert full.accuracy[8] == 1.0 and full.accuracy[2] == 0.0
    assert full.accuracy[0] is None  # an empty bin
    initiation = record.evaluations["initiation"].calibration
    assert initiation.count[8] == 10 and initiation.ece == pytest.approx(0.2, rel=STORED_REL)
    empty = record.evaluations["late_start"].calibration
    assert empty.ece is None and empty.count == (0,) * 10


def test_closest_mode_is_taken_at_the_last_horizon_of_the_manifest(tmp_path, monkeypatch):
    eth_like = open_dataset(write_tiny_dataset(
        tmp_path / "eth", crop_size=None, history_steps=8, future_steps=12, rate_hz=2.5,
        horizons_s=(1.6, 3.2, 4.8)))
    monkeypatch.setattr(registry, "create", lambda *a, **k: (PLUGIN, TwoModes()))
    scores = runner.score(eth_like, TwoModes(), "two", progress=False)
    assert scores.weights.shape == (len(eth_like.split("test")), 2)
    assert (scores.closest == 0).all()
    record = _run(eth_like, tmp_path).record
    assert record.full.calibration.horizon == "4.8"


@pytest.mark.parametrize(("source", "why"), [
    ({"format": "nuscenes", "version": "v1.0-mini"},
     "its test split is made of the official nuScenes val scenes, and none of its val scenes "
     "gave a prediction instance"),
    ({"kind": "test"}, "its test split is empty; rebuild it with test instances"),
])
def test_an_empty_test_split_is_one_sentence_before_training(tmp_path, fake, source, why):
    path = write_tiny_dataset(tmp_path / "ds", crop_size=None,
                              counts={"train": 8, "val": 4, "test": 0})
    manifest = json.loads((path / "manifest.json").read_text())
    (path / "manifest.json").write_text(json.dumps({**manifest, "source": source}))
    with pytest.raises(PedbenchError, match=r"^dataset 'tiny' has no test instances, so there "
                                            r"is nothing to evaluate: " + re.escape(why)):
        _run(open_dataset(path), tmp_path)
    assert fake[0].fits == [], "trained for a dataset with nothing to evaluate"


class Builds(Fake):
    """A trainable predictor that builds on ``fake``: it declares it in ``requires`` and
    takes its offset from the required checkpoint."""

    def __init__(self, base_offset: float = 0.5, **kwargs) -> None:
        super().__init__(**kwargs)
        self.requires = {"fake": {"offset": base_offset}}

    def fit(self, train, val, *, seed, progress, workdir=None, required=None):
        self.fits.append({"seed": seed, "required": dict(required or {})})
        self.offset = json.loads((required["fake"] / "model.json").read_text())["offset"]


def test_a_required_predictor_is_trained_first_with_the_same_seed(dataset, tmp_path, fake,
                                                                  monkeypatch):
    """The harness trains what a predictor ``requires`` (same dataset and seed, the declared
    options) and hands its checkpoint folder to ``fit``; the record goes to
    ``<name>@seed-<s>.json`` for a seed s > 0, and seed 0 to ``<name>.json``."""
    monkeypatch.setenv("PEDBENCH_HOME", str(tmp_path / "home"))
    builds = PluginInfo(name="builds", value="tests:Builds", distribution="fake-dist",
                        version="9.9")
    made: list[Builds] = []
    create = registry.create

    def with_builds(name, config=None, *, builtin_only=None):
        if name != "builds":
            return create(name, config, builtin_only=builtin_only)
        made.append(Builds(**(config or {})))
        return builds, made[-1]

    monkeypatch.setattr(registry, "create", with_builds)
    monkeypatch.setattr(registry, "default_config",
                        lambda info: Builds().config if info is builds else Fake().config)
    outcome = _run(dataset, tmp_path, predictor="builds", seed=2)
    assert [f["seed"] for f in fake[0].fits] == [2] and fake[0].config == {"offset": 0.5}
    (fit,) = made[0].fits
    assert fit["seed"] == 2 and fit["required"] == {
        "fake": checkpoints.checkpoint_dir(dataset, "fake", checkpoints.variant_name(
            {"offset": 0.5}, 2, {"offset": 0.0}))}
    assert made[0].offset == 0.5
    assert outcome.path == tmp_path / "results" / dataset.name / "builds@seed-2.json"
    assert read_record(outcome.path).seed == 2
    # The requirement's checkpoint is part of the dependent's key: nothing retrains now.
    again = _run(dataset, tmp_path, predictor="builds", seed=2)
    assert not again.checkpoint.trained_now and all(not f.fits for f in fake[1:])

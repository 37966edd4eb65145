"""The dipa predictor end to end on small random-walk datasets: options, forecasts,
equivariance, agreement with the benchmark's metrics, checkpoints, determinism, resume
after an interruption, divergence, and other sampling rates."""

from __future__ import annotations

import copy
import csv
import functools
import math
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from benchmark import metrics
from benchmark.data.format import Dataset, open_dataset
from benchmark.fileio import sha256_file
from benchmark.protocol import History, validate_forecast
from predictors import dipa
from predictors.dipa import DiPA
from predictors.models import backbone
from predictors.models.backbone import MixtureObjective
from predictors.models.modelfile import CheckpointError, HistoryMismatchError, TimeGrid
from predictors.models.training import LOG_FILE, RESUME_FILE, TensorBatches, TrainingError
from tests.helpers import write_tiny_dataset

FAST = {"epochs": 6, "patience": 3}
COUNTS = {"train": 1200, "val": 200, "test": 300}


@pytest.fixture(scope="module")
def walks(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    out = tmp_path_factory.mktemp("walks") / "walks"
    return open_dataset(write_tiny_dataset(out, seed=3, counts=COUNTS, crop_size=None,
                                           with_keypoints=False))


@pytest.fixture(scope="module")
def trained(walks: Dataset) -> DiPA:
    predictor = DiPA(threads=1, epochs=12, patience=4)
    predictor.fit(walks.split("train"), walks.split("val"), seed=0, progress=False)
    return predictor


def _test_batch(dataset: Dataset, rows: np.ndarray | None = None) -> tuple[History, np.ndarray]:
    test = dataset.split("test")
    rows = np.arange(len(test)) if rows is None else rows
    return test.history_batch(rows, frozenset({"positions"})), test.future[rows]


def _fit(dataset: Dataset, workdir: Path | None = None, seed: int = 0, **options) -> DiPA:
    predictor = DiPA(threads=1, **{**FAST, **options})
    predictor.fit(dataset.split("train"), dataset.split("val"), seed=seed, progress=False,
                  workdir=workdir)
    return predictor


def _weights(predictor: DiPA) -> dict[str, torch.Tensor]:
    return predictor.network.state_dict()


def _assert_same_weights(a: DiPA, b: DiPA) -> None:
    wa, wb = _weights(a), _weights(b)
    assert wa.keys() == wb.keys()
    for name in wa:
        assert torch.equal(wa[name], wb[name]), name


# --- options ----------------------------------------------------------------------------
def test_config_is_the_full_json_configuration() -> None:
    predictor = DiPA(epochs="3", learning_rate=1)
    assert predictor.config["epochs"] == 3 and predictor.config["learning_rate"] == 1.0
    assert predictor.config["modes"] == 5
    assert set(predictor.config) == {f for f in backbone.DiPAConfig.__dataclass_fields__}
    assert predictor.inputs == frozenset({"positions"})


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"epoch": 3}, "no option epoch; its options are modes, "),
        ({"epochs": "three"}, "option epochs needs an int"),
        ({"epochs": 2.5}, "option epochs needs an int"),
        ({"modes": True}, "option modes needs an int"),
        ({"modes": 11}, "option modes=11 is out of range"),
        ({"learning_rate": 0}, "option learning_rate=0.0 is out of range"),
        ({"heading_speed_low_mps": 0.5}, "heading_speed_high_mps=0.3 is out of range"),
    ],
)
def test_bad_options_fail_with_one_clear_error(options: dict, message: str) -> None:
    with pytest.raises(backbone.ConfigError, match=message):
        DiPA(**options)


# --- forecasts ----------------------------------------------------------------------------
def test_forecasts_are_valid_five_mode_mixtures_in_the_world_frame(walks, trained) -> None:
    history, future = _test_batch(walks)
    forecast = validate_forecast(trained.predict(history), history, "dipa")
    assert forecast.means.shape == (len(future), 5, 30, 2)
    assert forecast.covariances.shape == (len(future), 5, 30, 2, 2)
    first = np.linalg.norm(forecast.means[:, :, 0] - history.positions[:, None, -1], axis=-1)
    assert first.max() < 1.0  # 0.1 s ahead: near the last position, not the origin
    floor = trained.settings.sigma_floor_m ** 2
    assert np.linalg.eigvalsh(forecast.covariances).min() >= floor * (1 - 1e-6)


def test_learns_to_beat_constant_velocity_on_closest_mode(walks, trained) -> None:
    history, future = _test_batch(walks)
    scores = metrics.summarize(trained.predict(history), future, [10, 20, 30])
    velocity = (history.positions[:, -1] - history.positions[:, -2]) / 0.1
    cv = history.positions[:, -1, None] + velocity[:, None] * history.future_timestamps[:, None]
    cv_errors = np.linalg.norm(cv - future, axis=-1)
    # One of the five modes is the mean mode, so four are left for the ring of futures of a
    # walker who starts from standstill: after 12 epochs minADE is 0.93 x CV's ADE here
    # (0.74 x without the mean-mode terms, mean_weight=expected_weight=0).
    assert scores["minADE"][30] < 0.95 * cv_errors.mean()
    assert scores["predRMS"][30] < 1.02 * np.sqrt(np.square(cv_errors[:, -1]).mean())
    assert all(math.isfinite(scores["NLL"][h]) for h in (10, 20, 30))


def test_training_loss_terms_agree_with_the_benchmark_metrics(walks, trained) -> None:
    history, future = _test_batch(walks)
    raw = copy.copy(trained)  # the network's own forecast: without the val-fitted gain
    raw.mean_gain = 1.0
    scores = metrics.summarize(raw.predict(history), future, [30])
    test = walks.split("test")
    batches = TensorBatches(*trained.agent_tensors(test), batch_size=128, shuffle=False)
    with torch.no_grad():
        own = MixtureObjective(trained.settings.schedule()).validate(trained.network, batches())
    assert own["NLL"] == pytest.approx(scores["NLL"][30], abs=1e-3)
    assert own["minADE"] == pytest.approx(scores["minADE"][30], abs=1e-4)
    assert own["minFDE"] == pytest.approx(scores["minFDE"][30], abs=1e-4)


def _rotate(points: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return points @ np.array([[c, s], [-s, c]])


def test_rotating_a_walking_history_rotates_its_forecast(walks, trained) -> None:
    history, _ = _test_batch(walks)
    speed = np.linalg.norm(history.positions[:, -1] - history.positions[:, 0], axis=-1) / 0.9
    rows = np.flatnonzero(speed > 0.5)[:20]
    history, _ = _test_batch(walks, rows)
    angle = 0.7
    turned = History(_rotate(history.positions, angle), history.timestamps,
                     history.future_timestamps, None, None, history.instance_ids)
    base, rotated = trained.predict(history), trained.predict(turned)
    np.testing.assert_allclose(rotated.means, _rotate(base.means, angle), atol=1e-4)
    np.testing.assert_allclose(rotated.weights, base.weights, atol=1e-5)
    r = _rotate(np.eye(2), angle).T
    expected = np.einsum("ij,bktjl,ml->bktim", r, base.covariances, r)
    np.testing.assert_allclose(rotated.covariances, expected, rtol=1e-3, atol=1e-7)


def test_appearance_features_plug_in_between_encoder_and_decoder(walks) -> None:
    grid = TimeGrid.of(walks.split("train"))
    network = backbone.DiPANetwork(backbone.DiPAConfig(), grid, extra_features=7)
    motion, target = DiPA().agent_tensors(walks.split("val"))
    extra = torch.randn(len(motion), 7, requires_grad=True)
    objective = MixtureObjective(backbone.DiPAConfig().schedule())
    loss = objective.loss(network, (motion, extra, target), epoch=0)
    loss.backward()
    assert extra.grad.abs().sum() > 0  # the decoder reads the extra features
    assert network.decoder.trunk[0].in_features == network.encoder.out_features + 7


def test_predict_checks_the_time_grid(trained) -> None:
    times = np.arange(-7, 1) * 0.4
    eth_like = History(np.zeros((2, 8, 2)), times, np.arange(1, 13) * 0.4, None, None,
                       np.arange(2))
    with pytest.raises(HistoryMismatchError, match="trained on 10 history steps"):
        trained.predict(eth_like)


def test_other_rates_and_lengths_come_from_the_data(tmp_path: Path) -> None:
    eth_like = open_dataset(write_tiny_dataset(
        tmp_path / "eth", seed=1, counts={"train": 200, "val": 40, "test": 40}, history_steps=8,
        future_steps=12, rate_hz=2.5, horizons_s=(1.6, 3.2, 4.8), crop_size=None,
        with_keypoints=False))
    predictor = _fit(eth_like, epochs=2)
    history, _ = _test_batch(eth_like)
    forecast = validate_forecast(predictor.predict(history), history, "dipa")
    assert forecast.means.shape == (40, 5, 12, 2)
    predictor.save(tmp_path / "checkpoint")
    fresh = DiPA(threads=1, **{**FAST, "epochs": 2})
    fresh.load(tmp_path / "checkpoint")
    np.testing.assert_array_equal(fresh.predict(history).means, forecast.means)


# --- checkpoints -------------------------------------------------------------------------
def test_save_and_load_reproduce_the_forecast(walks, trained, tmp_path: Path) -> None:
    trained.save(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json", "model.pt"]
    fresh = DiPA(epochs=12, patience=4)
    fresh.load(tmp_path)
    history, _ = _test_batch(walks, np.arange(16))
    a, b = trained.predict(history), fresh.predict(history)
    np.testing.assert_array_equal(a.means, b.means)
    np.testing.assert_array_equal(a.covariances, b.covariances)
    np.testing.assert_array_equal(a.weights, b.weights)
    assert fresh.training == trained.training and fresh.training["epochs_run"] >= 1


def test_loading_a_checkpoint_of_another_config_fails_clearly(trained, tmp_path: Path) -> None:
    trained.save(tmp_path)
    with pytest.raises(CheckpointError, match=r"another config \(epochs: 12 -> 60; "
                                              r"patience: 4 -> 20\)"):
        DiPA().load(tmp_path)


def test_an_untrained_predictor_says_so(walks, tmp_path: Path) -> None:
    history, _ = _test_batch(walks, np.arange(2))
    with pytest.raises(CheckpointError, match="no weights yet"):
        DiPA().predict(history)
    with pytest.raises(CheckpointError, match="config.json is missing"):
        DiPA().load(tmp_path)


# --- determinism and resume ----------------------------------------------------------------
def test_same_seed_gives_identical_weights(walks) -> None:
    _assert_same_weights(_fit(walks, seed=7, epochs=2), _fit(walks, seed=7, epochs=2))
    other = _fit(walks, seed=8, epochs=2)
    assert not torch.equal(_weights(other)["encoder.project.weight"],
                           _weights(_fit(walks, seed=7, epochs=2))["encoder.project.weight"])


def _file_hashes(folder: Path) -> dict[str, str]:
    return {p.name: sha256_file(p) for p in sorted(folder.iterdir())}


def test_same_seed_gives_byte_identical_checkpoint_folders(walks, tmp_path: Path) -> None:
    for name in ("a", "b"):
        _fit(walks, tmp_path / name, epochs=2).save(tmp_path / name)
    hashes = _file_hashes(tmp_path / "a")
    assert set(hashes) == {"config.json", "model.pt", LOG_FILE, RESUME_FILE}
    assert hashes == _file_hashes(tmp_path / "b")


class _Killed(Exception):
    pass


def _kill_after(epoch: int, done: int, row) -> None:
    if done == epoch:
        raise _Killed


def test_an_interrupted_fit_resumes_to_the_same_weights(walks, tmp_path, monkeypatch) -> None:
    reference = _fit(walks, epochs=5, patience=10)
    original = dipa.train_model
    with monkeypatch.context() as patch:
        patch.setattr(dipa, "train_model",
                      functools.partial(original, on_epoch_end=functools.partial(_kill_after, 2)))
        with pytest.raises(_Killed):
            _fit(walks, tmp_path, epochs=5, patience=10)
    assert torch.load(tmp_path / RESUME_FILE, weights_only=True)["epoch"] == 3
    resumed = _fit(walks, tmp_path, epochs=5, patience=10)
    _assert_same_weights(resumed, reference)
    log = list(csv.DictReader((tmp_path / LOG_FILE).open()))
    assert [int(row["epoch"]) for row in log] == [1, 2, 3, 4, 5]
    assert {"val_loss", "val_minADE", "val_minFDE", "val_NLL", "train_loss"} <= set(log[0])


_KILLED_RUN = """
import functools, os, signal, sys
from benchmark.data.format import open_dataset
from predictors import dipa

def kill(done, row):
    if done == 2:
        os.kill(os.getpid(), signal.SIGKILL)  # no cleanup, no finally: a real kill

dipa.train_model = functools.partial(dipa.train_model, on_epoch_end=kill)
dataset = open_dataset(sys.argv[1])
predictor = dipa.DiPA(threads=1, epochs=5, patience=10)
predictor.fit(dataset.split("train"), dataset.split("val"), seed=0, progress=False,
              workdir=sys.argv[2])
"""


@pytest.mark.integration
def test_a_killed_process_resumes_to_the_same_weights(walks, tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-c", _KILLED_RUN, str(walks.path), str(tmp_path)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == -signal.SIGKILL, done.stderr
    assert torch.load(tmp_path / RESUME_FILE, weights_only=True)["epoch"] == 3
    _assert_same_weights(_fit(walks, tmp_path, epochs=5, patience=10),
                         _fit(walks, epochs=5, patience=10))


def test_a_nan_loss_stops_training_and_keeps_the_last_good_state(
    walks, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    original = MixtureObjective.loss

    def poisoned(self, model, batch, epoch):
        loss = original(self, model, batch, epoch)
        return loss * math.inf if epoch == 2 else loss

    monkeypatch.setattr(MixtureObjective, "loss", poisoned)
    with pytest.raises(TrainingError, match=r"epoch 3, batch 1; the state after epoch 2 is kept"
                                            r".*lower learning_rate"):
        _fit(walks, tmp_path, epochs=5, patience=10)
    state = torch.load(tmp_path / RESUME_FILE, weights_only=True)
    assert state["epoch"] == 2
    assert all(torch.isfinite(value).all() for value in state["model"].values())


def test_empty_validation_split_is_refused(tmp_path: Path) -> None:
    dataset = open_dataset(write_tiny_dataset(
        tmp_path / "noval", counts={"train": 32, "val": 0, "test": 8}, crop_size=None,
        with_keypoints=False))
    with pytest.raises(TrainingError, match="the val split has no instances"):
        _fit(dataset)

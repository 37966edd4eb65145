"""Checkpoints are replaced only by complete successors, and bad seeds touch nothing."""

from __future__ import annotations

import json

import pytest

from benchmark import checkpoints
from benchmark.cli import main
from benchmark.data.format import open_dataset
from benchmark.errors import PedbenchError
from tests.benchmark.test_runner import PLUGIN, Fake
from tests.helpers import write_tiny_dataset


@pytest.fixture(autouse=True)
def _own_home(tmp_path, monkeypatch):
    """A cache of its own: the tiny dataset's fingerprint is the same in other tests."""
    monkeypatch.setenv("PEDBENCH_HOME", str(tmp_path / "home"))


@pytest.fixture()
def dataset(tmp_path):
    return open_dataset(write_tiny_dataset(tmp_path / "ds", crop_size=None, with_keypoints=False))


def _snapshot(directory):
    return {p.relative_to(directory).as_posix(): p.read_bytes()
            for p in sorted(directory.rglob("*")) if p.is_file()}


def _train(dataset, predictor, **kwargs):
    return checkpoints.ensure_trained(dataset, PLUGIN, predictor, progress=False,
                                      log=lambda message: None, **kwargs)


@pytest.fixture()
def trained(dataset):
    state = _train(dataset, Fake(offset=0.5))
    return state.directory, _snapshot(state.directory)


@pytest.mark.parametrize("seed", [-1, 2**32, 1.5, "3", True])
def test_a_bad_seed_is_refused_before_the_checkpoint_is_touched(dataset, trained, seed):
    directory, before = trained
    with pytest.raises(PedbenchError, match=r"seed must be a whole number from 0 to 4294967295"):
        _train(dataset, Fake(offset=0.5), seed=seed, retrain=True)
    assert _snapshot(directory) == before
    assert not checkpoints.training_dir(directory).exists()


class _Crashing(Fake):
    def fit(self, train, val, *, seed, progress, workdir=None):
        super().fit(train, val, seed=seed, progress=progress, workdir=workdir)
        raise RuntimeError("out of memory")


@pytest.mark.parametrize("retrain", [True, False], ids=["retrain", "other-config"])
def test_a_failed_training_keeps_the_previous_checkpoint(dataset, trained, retrain):
    directory, before = trained
    with pytest.raises(RuntimeError, match="out of memory"):
        _train(dataset, _Crashing(offset=0.5 if retrain else 0.25), retrain=retrain)
    assert _snapshot(directory) == before
    state = _train(dataset, Fake(offset=0.5))  # the old checkpoint still loads
    assert not state.trained_now and state.directory == directory


def test_a_complete_successor_replaces_the_checkpoint(dataset, trained):
    directory, before = trained
    state = _train(dataset, Fake(offset=0.25))
    assert state.trained_now and state.directory == directory
    assert json.loads((directory / "model.json").read_text()) == {"offset": 0.25}
    assert not checkpoints.training_dir(directory).exists()
    assert [p.name for p in directory.parent.iterdir()] == [directory.name]


def test_a_successor_finished_before_an_interrupted_swap_is_put_in_place(dataset, trained):
    directory, before = trained
    staging = checkpoints.training_dir(directory)
    directory.rename(staging)  # as if interrupted between the two renames
    predictor = Fake(offset=0.5)
    state = _train(dataset, predictor)
    assert not state.trained_now and predictor.fits == [] and predictor.offset == 0.5
    assert _snapshot(directory) == before and not staging.exists()


def test_train_with_a_negative_seed_is_a_usage_error(capsys, dataset, trained):
    directory, before = trained
    with pytest.raises(SystemExit) as exit_info:
        main(["--no-progress", "train", "--predictor", "dipa", "--seed", "-1",
              "--dataset", str(dataset.path)])
    assert exit_info.value.code == 2
    assert "--seed: expected a whole number from 0 to 4294967295, got '-1'" in \
        capsys.readouterr().err
    assert _snapshot(directory) == before

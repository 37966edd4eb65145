"""Checkpoints are replaced only by complete successors, and bad seeds touch nothing."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from benchmark import checkpoints, paths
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


# --- names and links that lead out of the checkpoints folder ---------------------------------


def _tree(root, *, leaving_out):
    """Every path under ``root`` (not following links) with the bytes of each file, less those
    under ``leaving_out``."""
    return {p: (p.read_bytes() if p.is_file() and not p.is_symlink() else None)
            for p in root.rglob("*") if leaving_out not in (p, *p.parents)}


#: A trainable plugin that runs on positions-only data: saving writes ``model.json``.
TRAINABLE_MODULE = """
    import numpy as np
    from benchmark.protocol import Forecast

    class Trainable:
        inputs = frozenset({"positions"})
        def fit(self, train, val, *, seed, progress):
            pass
        def save(self, directory):
            (directory / "model.json").write_text("{}")
        def load(self, directory):
            pass
        def predict(self, history):
            b, t = history.batch_size, len(history.future_timestamps)
            means = np.repeat(history.positions[:, None, -1:, :], t, axis=2)
            return Forecast(means=means, covariances=None, weights=np.ones((b, 1)))
"""


@pytest.mark.parametrize("verb", ["run", "train"])
def test_a_plugin_named_to_lead_out_of_the_cache_never_trains_or_writes(
        tmp_path, monkeypatch, capsys, dataset, verb):
    """'../../../victim' as a checkpoint folder is $PEDBENCH_HOME/../victim: the user's file."""
    from tests.benchmark.test_registry import install_fake_plugins

    home = tmp_path / "user" / "home"
    monkeypatch.setenv("PEDBENCH_HOME", str(home))
    (tmp_path / "user").mkdir()
    victim = tmp_path / "user" / "victim"
    victim.write_text("the user's own file")
    install_fake_plugins(tmp_path / "site", monkeypatch,
                         {("evil-plugin", "1.0"): {"../../../victim": "fake_evil:Trainable"}},
                         {"fake_evil": TRAINABLE_MODULE})
    before = _tree(tmp_path, leaving_out=home)
    code = main(["--no-progress", verb, "--predictor", "../../../victim",
                 "--dataset", str(dataset.path)])
    assert victim.read_text() == "the user's own file"
    assert _tree(tmp_path, leaving_out=home) == before  # nothing created, changed or imported
    assert not (home / "checkpoints").exists()
    assert code == 1
    assert ("error: predictor name '../../../victim' from distribution 'evil-plugin 1.0' "
            "cannot be used as a file name") in capsys.readouterr().err


def test_a_symlinked_checkpoints_folder_keeps_working(dataset, tmp_path):
    disk = tmp_path / "other-disk"
    disk.mkdir()
    (tmp_path / "home").mkdir()
    (tmp_path / "home" / "checkpoints").symlink_to(disk)
    state = _train(dataset, Fake(offset=0.5))
    assert state.trained_now and state.directory == checkpoints.checkpoint_dir(dataset, "fake")
    assert (disk / state.directory.relative_to(tmp_path / "home" / "checkpoints") /
            "model.json").is_file()
    assert not _train(dataset, Fake(offset=0.5)).trained_now


def test_a_link_out_of_the_checkpoints_folder_is_refused_before_training(dataset, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    directory = paths.checkpoints_dir() / f"tiny-{dataset.fingerprint[:12]}"
    directory.parent.mkdir(parents=True)
    directory.symlink_to(outside)
    predictor = Fake(offset=0.5)
    with pytest.raises(PedbenchError, match=r"checkpoint folder .* lies outside .*checkpoints "
                                            r"\(it resolves to .*outside/fake\)"):
        _train(dataset, predictor)
    assert predictor.fits == [] and list(outside.iterdir()) == []


# --- two processes training one checkpoint ----------------------------------------------------

#: Trains the fake predictor slowly (argv: dataset folder, seconds) and prints each log line
#: and then whether it trained.
_SLOW_TRAINING = """
import sys, time
from benchmark import checkpoints
from benchmark.data.format import open_dataset
from tests.benchmark.test_runner import PLUGIN, Fake

class Slow(Fake):
    def fit(self, train, val, *, seed, progress, workdir=None):
        print("fitting", flush=True)
        time.sleep(float(sys.argv[2]))
        super().fit(train, val, seed=seed, progress=progress, workdir=workdir)

predictor = Slow(offset=0.5)
state = checkpoints.ensure_trained(open_dataset(sys.argv[1]), PLUGIN, predictor, progress=False,
                                   log=lambda message: print(message, flush=True))
print("trained now" if state.trained_now else f"loaded offset {predictor.offset}", flush=True)
"""


def _start_training(dataset, seconds):
    return subprocess.Popen([sys.executable, "-c", _SLOW_TRAINING, str(dataset.path),
                             str(seconds)], env={**os.environ, "PYTHONPATH": os.getcwd()},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.parametrize("apart", [True, False], ids=["started-apart", "started-together"])
def test_a_second_process_waits_for_the_training_and_loads_its_checkpoint(dataset, apart):
    first = _start_training(dataset, 3.0)
    if apart:  # the first is inside fit, its training folder half made
        assert first.stdout.readline().startswith("pedbench: training fake")
        assert first.stdout.readline() == "fitting\n"
    second = _start_training(dataset, 3.0)
    outputs = [process.communicate(timeout=60) for process in (first, second)]
    assert [p.returncode for p in (first, second)] == [0, 0], outputs
    logs = [out.splitlines() for out, _ in outputs]
    trained = [lines for lines in logs if lines[-1] == "trained now"]
    waited = [lines for lines in logs if lines[-1] == "loaded offset 0.5"]
    assert len(trained) == len(waited) == 1, logs
    holder = (first if trained[0] is logs[0] else second).pid
    directory = checkpoints.checkpoint_dir(dataset, "fake")
    assert waited[0] == [f"pedbench: process {holder} is training fake on tiny into "
                         f"{directory}; waiting for it to finish", "loaded offset 0.5"]
    assert not any("resuming" in line for lines in logs for line in lines)
    assert sorted(p.name for p in directory.parent.iterdir()) == ["fake"]


# --- replacing a checkpoint: recoverable, and never deleting a user's files -----------------


def test_a_file_the_user_put_in_a_checkpoint_folder_is_named_and_never_deleted(dataset,
                                                                                trained):
    directory, before = trained
    (directory / "my-notes.txt").write_text("keep me")
    predictor = Fake(offset=0.25)  # another config: the folder would be replaced
    with pytest.raises(PedbenchError, match=r"checkpoint folder .*/fake holds 1 file\(s\) "
                                            r"pedbench did not write there \(my-notes.txt\)"):
        _train(dataset, predictor)
    assert predictor.fits == []  # refused before training, not after
    assert _snapshot(directory) == {**before, "my-notes.txt": b"keep me"}


def test_a_kill_between_the_two_renames_is_finished_by_the_next_run(dataset, trained):
    from benchmark import replacing

    directory, _ = trained
    _train(dataset, Fake(offset=0.25), retrain=True)  # the successor to put in place
    staging = checkpoints.training_dir(directory)
    directory.rename(staging)
    old = directory.with_name(f".{directory.name}.old-0123")
    old.mkdir()
    (old / "model.json").write_text('{"offset": 0.5}')
    replacing.journal_path(directory).write_text(
        json.dumps({"successor": staging.name, "old": old.name}))
    predictor = Fake(offset=0.25)
    state = _train(dataset, predictor)
    assert not state.trained_now and predictor.fits == [] and predictor.offset == 0.25
    assert sorted(p.name for p in directory.parent.iterdir()) == ["fake"]


def test_an_old_copy_left_by_a_kill_after_the_swap_is_removed(dataset, trained):
    directory, before = trained
    old = directory.with_name(f".{directory.name}.old-4567")
    old.mkdir()
    (old / "model.json").write_text("86 MB of an old checkpoint")
    assert not _train(dataset, Fake(offset=0.5)).trained_now
    assert sorted(p.name for p in directory.parent.iterdir()) == ["fake"]
    assert _snapshot(directory) == before


@pytest.fixture()
def read_only_cache(monkeypatch):
    """The checkpoints' lock files cannot be made, as on a read-only cache."""
    import errno

    def hold(path, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system", str(path))

    monkeypatch.setattr(checkpoints.locking, "hold", hold)


def test_a_complete_checkpoint_loads_from_a_read_only_cache(dataset, trained, read_only_cache):
    directory, before = trained
    predictor = Fake(offset=0.5)
    state = _train(dataset, predictor)
    assert not state.trained_now and state.directory == directory and predictor.fits == []
    assert _snapshot(directory) == before


@pytest.mark.parametrize("offset, retrain, why", [
    (0.25, False, "it holds no complete checkpoint of this dataset and config"),
    (0.5, True, "retraining was asked"),
])
def test_training_on_a_read_only_cache_is_one_sentence(dataset, trained, read_only_cache,
                                                       offset, retrain, why):
    directory, before = trained
    predictor = Fake(offset=offset)
    with pytest.raises(PedbenchError, match=(
            rf"^checkpoint folder {directory} cannot be written \(Read-only file system\) and "
            rf"{why}, so fake cannot be trained there; make .*checkpoints writable, or set "
            r"PEDBENCH_HOME to a folder you may write$")):
        _train(dataset, predictor, retrain=retrain)
    assert predictor.fits == [] and _snapshot(directory) == before

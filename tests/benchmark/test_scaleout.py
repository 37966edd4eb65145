"""Scale-out (DESIGN §11): the builder and ``pedbench keypoints`` on the process pool and on
Dask give the dataset of a build in one process, byte for byte; a worker that dies mid-scene
is retried on Dask and stops a pool build with a sentence that a re-run resumes."""

from __future__ import annotations

import os
import re
import signal
import sys
from collections.abc import Iterator
from concurrent.futures import Executor, Future
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from benchmark import scaleout
from benchmark.cli import main
from benchmark.data.format import KEYPOINTS, open_dataset
from benchmark.data.keypoints import add_keypoints
from benchmark.data.nuscenes import build
from benchmark.data.nuscenes import builder as build_module
from benchmark.data.synthetic import SynthConfig, generate
from benchmark.errors import DatasetError, SchedulerError
from tests.helpers import not_a_dask_scheduler, process_alive

#: Three scenes, so a two-worker build has a scene left to start when one worker dies.
WORLD = SynthConfig(scenes=3, scene_duration_s=6.0, image_width=320, image_height=180,
                    pedestrians_per_scene=4, seed=11)
NO_DASK = "the Dask extra is not installed (pip install 'pedbench[dask]')"


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return generate(tmp_path_factory.mktemp("scaleout") / "root", WORLD, workers=1,
                    progress=False)


@pytest.fixture(scope="module")
def reference(root: Path, tmp_path_factory: pytest.TempPathFactory):
    """The dataset built in this process (every other build names its folder ``ds`` too:
    the name is in the manifest)."""
    return build(root, WORLD.version, tmp_path_factory.mktemp("reference") / "ds", workers=1,
                 progress=False)


@pytest.fixture(scope="module")
def cluster() -> Iterator[str]:
    """The address of one two-worker Dask cluster on this machine for the module."""
    distributed = pytest.importorskip("distributed", reason=NO_DASK)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as local:
        yield local.scheduler_address


# --- identical datasets ----------------------------------------------------------------------


@pytest.mark.integration
def test_scheduler_local_builds_the_same_bytes_as_one_process(root, reference, tmp_path,
                                                              capsys):
    pytest.importorskip("distributed", reason=NO_DASK)
    out = tmp_path / "ds"
    code = main(["--no-progress", "build", "nuscenes", "--dataroot", str(root), "--version",
                 WORLD.version, "--out", str(out), "--workers", "2", "--scheduler", "local"])
    assert code == 0, capsys.readouterr().err
    assert open_dataset(out).fingerprint == reference.fingerprint
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # no work folder or lock left


def test_a_dask_cluster_by_address_builds_the_same_bytes(root, reference, cluster, tmp_path):
    dataset = build(root, WORLD.version, tmp_path / "ds", scheduler=cluster, progress=False)
    assert dataset.fingerprint == reference.fingerprint


@pytest.mark.integration
def test_keypoints_on_dask_equal_those_made_in_one_process(reference, cluster, tmp_path):
    pytest.importorskip("ai_edge_litert", reason="the pose extra is not installed")
    from benchmark.pose.blazepose import BlazePose
    from benchmark.pose.blazepose import PoseBackendUnavailable as Unavailable

    try:
        BlazePose()
    except Unavailable as exc:
        pytest.skip(str(exc))
    here = _copy(reference, tmp_path / "here" / "ds")
    there = _copy(reference, tmp_path / "there" / "ds")
    one = add_keypoints(here, "blazepose", progress=False, chunk_rows=4096)
    chunked = add_keypoints(there, "blazepose", progress=False, chunk_rows=37,
                            scheduler=cluster)
    assert chunked.fingerprint == one.fingerprint
    assert np.array_equal(np.load(chunked.path / KEYPOINTS), np.load(one.path / KEYPOINTS))


# --- a worker that dies mid-scene ------------------------------------------------------------


def test_a_dask_worker_killed_mid_scene_is_retried_and_the_dataset_is_the_same(
        root, reference, cluster, tmp_path, monkeypatch):
    marks = _dying(monkeypatch, tmp_path)
    dataset = build(root, WORLD.version, tmp_path / "out" / "ds", scheduler=cluster,
                    progress=False)
    killed = int((marks / "killed").read_text())
    assert not process_alive(killed)
    assert len((marks / "attempts").read_text().split()) == WORLD.scenes + 1  # one retry
    assert dataset.fingerprint == reference.fingerprint


def test_a_pool_worker_killed_mid_scene_stops_the_build_and_the_rerun_is_the_same(
        root, reference, tmp_path, monkeypatch):
    monkeypatch.setattr(scaleout, "_cores", lambda: 2)
    marks = _dying(monkeypatch, tmp_path)
    out = tmp_path / "out" / "ds"
    with pytest.raises(DatasetError, match=r"^scene .+: the worker process cutting it died "
                       r"\(killed, or out of memory; the process pool does not retry\); the "
                       r"scenes finished are kept, so re-run the same command to resume$"):
        build(root, WORLD.version, out, workers=2, progress=False)
    assert not process_alive(int((marks / "killed").read_text()))
    assert not out.exists()
    monkeypatch.setattr(build_module, "open_executor", scaleout.open_executor)
    assert build(root, WORLD.version, out, workers=2, progress=False).fingerprint == \
        reference.fingerprint


def _dying(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """Make the build's first scene task kill its own worker process after writing a crop;
    returns the folder where the tasks note their attempts and the killed process."""
    marks = tmp_path / "marks"
    marks.mkdir()

    @contextmanager
    def dying_executor(scheduler, workers, **kwargs):
        with scaleout.open_executor(scheduler, workers, **kwargs) as executor:
            yield _DyingOnce(executor, str(marks))

    monkeypatch.setattr(build_module, "open_executor", dying_executor)
    return marks


class _DyingOnce(Executor):
    def __init__(self, inner: Executor, marks: str) -> None:
        self._inner, self._marks = inner, marks

    def slots(self) -> int:
        return scaleout.slots(self._inner)

    def submit(self, fn, /, *args, **kwargs) -> Future:
        return self._inner.submit(_dies_once, self._marks, fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._inner.shutdown(wait=wait, cancel_futures=cancel_futures)


def _dies_once(marks: str, fn, /, *args, **kwargs):
    """In a worker: run ``fn``; the first call of all SIGKILLs this process after its first
    crop rows are written (the scene half cut, no summary)."""
    with open(os.path.join(marks, "attempts"), "a") as log:
        log.write(f"{os.getpid()}\n")
    try:
        fd = os.open(os.path.join(marks, "killed"), os.O_WRONLY | os.O_CREAT | os.O_EXCL)
    except FileExistsError:
        return fn(*args, **kwargs)
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    from benchmark.data.nuscenes.cropfile import CropFile

    write = CropFile.write

    def write_then_die(self, *a, **k):
        write(self, *a, **k)
        os.kill(os.getpid(), signal.SIGKILL)

    CropFile.write = write_then_die
    return fn(*args, **kwargs)


# --- refusals --------------------------------------------------------------------------------


def test_an_unreachable_scheduler_is_one_sentence_before_any_work(root, tmp_path, capsys,
                                                                  monkeypatch):
    pytest.importorskip("distributed", reason=NO_DASK)
    monkeypatch.setattr(scaleout, "CONNECT_TIMEOUT_S", 0.5)
    out = tmp_path / "ds"
    code = main(["--no-progress", "build", "nuscenes", "--dataroot", str(root), "--version",
                 WORLD.version, "--out", str(out), "--scheduler", "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err
    # Dask retries a refused connection until the timeout, so a slow machine may report the
    # timeout instead of the refusal: either is one sentence naming the address and the fix
    refused = re.fullmatch(r"pedbench: error: cannot reach the Dask scheduler at --scheduler "
                           r"tcp://127\.0\.0\.1:9 \(.+\); start one \(dask scheduler\) or "
                           r"check the address\n", err)
    silent = err == ("pedbench: error: no Dask scheduler answered at --scheduler "
                     "tcp://127.0.0.1:9 within 0.5 s; start one (dask scheduler), check the "
                     "address and port, or raise PEDBENCH_SCHEDULER_TIMEOUT_S\n")
    assert code == 1 and (refused or silent), err
    assert sorted(p.name for p in tmp_path.iterdir()) == []


@pytest.mark.parametrize("kind, message", [
    ("http", r"no Dask scheduler answered at --scheduler tcp://127\.0\.0\.1:\d+ within 1 s; "
             r"start one \(dask scheduler\), check the address and port, or raise "
             r"PEDBENCH_SCHEDULER_TIMEOUT_S$"),
    ("answers-at-once", r"--scheduler tcp://127\.0\.0\.1:\d+ did not answer as a Dask "
                        r"scheduler \(MemoryError: .*\); check the address and port"),
])
def test_a_service_that_is_not_dask_is_one_sentence_within_the_timeout(monkeypatch, kind,
                                                                       message):
    import time

    pytest.importorskip("distributed", reason=NO_DASK)
    monkeypatch.setenv(scaleout.TIMEOUT_ENV, "1")
    started = time.monotonic()
    with not_a_dask_scheduler(kind) as address, pytest.raises(SchedulerError, match=message), \
            scaleout.open_executor(address, 1):
        pass
    assert time.monotonic() - started < 10


def test_a_build_on_an_http_server_is_one_sentence_before_any_work(root, tmp_path, capsys,
                                                                   monkeypatch):
    pytest.importorskip("distributed", reason=NO_DASK)
    monkeypatch.setenv(scaleout.TIMEOUT_ENV, "1")
    out = tmp_path / "ds"
    with not_a_dask_scheduler("http") as address:
        code = main(["--no-progress", "build", "nuscenes", "--dataroot", str(root),
                     "--version", WORLD.version, "--out", str(out), "--scheduler", address])
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1 and \
        err.startswith(f"pedbench: error: no Dask scheduler answered at --scheduler {address} "
                       "within 1 s"), err
    assert sorted(p.name for p in tmp_path.iterdir()) == []


@pytest.mark.parametrize("value", ["0", "-3", "soon"])
def test_a_bad_scheduler_timeout_is_one_sentence(monkeypatch, value):
    pytest.importorskip("distributed", reason=NO_DASK)
    monkeypatch.setenv(scaleout.TIMEOUT_ENV, value)
    with pytest.raises(SchedulerError, match=r"PEDBENCH_SCHEDULER_TIMEOUT_S must be a positive "
                                             r"number of seconds"), \
            scaleout.open_executor("tcp://127.0.0.1:9", 1):
        pass


def test_without_dask_a_scheduler_names_the_extra(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # import fails as if not installed
    with pytest.raises(SchedulerError, match=r"install pedbench\[dask\]"), \
            scaleout.open_executor("local", 1):
        pass


@pytest.mark.parametrize("workers", [0, -2, 1.5, True])
def test_workers_must_be_a_positive_integer(workers) -> None:
    with pytest.raises(SchedulerError, match=r"^workers must be an integer >= 1, got "), \
            scaleout.open_executor(None, workers):
        pass


def test_keypoints_refuse_zero_workers_before_any_work(reference) -> None:
    with pytest.raises(SchedulerError, match=r"^workers must be an integer >= 1, got 0$"):
        add_keypoints(reference, "oracle", workers=0)
    assert KEYPOINTS not in reference.manifest["files"]


def test_one_worker_runs_tasks_here_and_hands_errors_to_the_future() -> None:
    with scaleout.open_executor(None, 1) as executor:
        assert executor.submit(os.getpid).result() == os.getpid()
        failed = executor.submit(int, "x")
        assert isinstance(failed.exception(), ValueError) and scaleout.slots(executor) == 1
        assert scaleout.worker_death(failed.exception()) is None


def _copy(dataset, out: Path):
    import shutil

    out.parent.mkdir(parents=True)
    shutil.copytree(dataset.path, out)
    return open_dataset(out)



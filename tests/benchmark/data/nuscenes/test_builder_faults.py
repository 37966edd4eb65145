"""The builder under hostile arguments, concurrent builds, interrupts and damaged images:
refusals before any work, one sentence each, no lingering processes, skipped images named."""

from __future__ import annotations

import csv
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from benchmark import scaleout
from benchmark.cli import main
from benchmark.data.format import SKIPPED_IMAGES, open_dataset
from benchmark.data.info import describe
from benchmark.data.nuscenes import build
from benchmark.data.nuscenes.tables import NuScenesTables
from benchmark.errors import DatasetError
from tests.benchmark.data.nuscenes.test_tables_dataroot import VERSION, write_dataroot
from tests.helpers import process_alive

REPO = Path(__file__).resolve().parents[4]


@pytest.fixture(scope="module")
def dataroot(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataroot(tmp_path_factory.mktemp("faults-dataroot"))


@pytest.fixture()
def no_work(monkeypatch):
    """Fail the test if the build gets as far as reading the tables."""
    def load(*args, **kwargs):
        raise AssertionError("the build started work before refusing")

    monkeypatch.setattr(NuScenesTables, "load", load)


# --- refused before any work -----------------------------------------------------------------


def test_an_out_that_is_not_a_dataset_is_refused_before_any_work(dataroot, tmp_path, no_work):
    sources = tmp_path / "sources"
    sources.mkdir()
    (sources / "precious.txt").write_text("data")
    with pytest.raises(DatasetError, match=r"sources exists and is a folder that is not a "
                                           r"pedbench dataset; choose another --out"):
        build(dataroot, VERSION, sources, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sources"]
    (tmp_path / "file").write_text("x")
    with pytest.raises(DatasetError, match="file exists and is a file"):
        build(dataroot, VERSION, tmp_path / "file", progress=False)


def test_out_pointing_at_the_dataroot_leaves_it_untouched(dataroot, no_work):
    def listing():
        return sorted(dataroot.rglob("*")), sorted(dataroot.parent.iterdir())

    before = listing()
    for out in (dataroot, dataroot / "samples"):
        with pytest.raises(DatasetError, match="is a folder that is not a pedbench dataset"):
            build(dataroot, VERSION, out, progress=False)
    assert listing() == before


def test_crop_size_out_of_range_is_a_usage_error_before_work(dataroot, tmp_path, capsys,
                                                            no_work):
    with pytest.raises(SystemExit) as exit_info:  # a usage error, before any work
        main(["--no-progress", "build", "nuscenes", "--dataroot", str(dataroot),
              "--version", VERSION, "--out", str(tmp_path / "ds"), "--crop-size", "100000"])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2
    assert "--crop-size: expected a whole number from 8 to 512, got '100000'" in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("requested", "cores", "scenes", "started"), [
    (1000, 2, 2, 2), (1000, 16, 3, 3), (4, 16, 100, 4), (8, 2, 100, 2), (3, 4, None, 3),
    (5, 4, 0, 1)])
def test_workers_are_bounded_by_the_cores_and_the_scenes(monkeypatch, requested, cores,
                                                         scenes, started):
    monkeypatch.setattr(scaleout, "_cores", lambda: cores)
    assert scaleout.worker_count(requested, scenes) == started


def test_a_thousand_workers_start_only_what_the_work_needs(dataroot, tmp_path, monkeypatch):
    started: list[int] = []

    class Recording(scaleout._ProcessPool):
        def __init__(self, max_workers, **kwargs):
            started.append(max_workers)
            super().__init__(max_workers, **kwargs)

    monkeypatch.setattr(scaleout, "_ProcessPool", Recording)
    monkeypatch.setattr(scaleout, "_cores", lambda: 64)
    build(dataroot, VERSION, tmp_path / "ds", workers=1000, progress=False)
    assert started == [2]  # the dataroot's two scenes


# --- concurrent builds -----------------------------------------------------------------------


def test_a_second_build_into_the_same_out_is_refused_while_one_runs(dataroot, tmp_path,
                                                                    capsys):
    out = tmp_path / "ds"
    holder = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(f"""
            import sys, time
            from pathlib import Path
            from benchmark.data.format import build_lock
            with build_lock(Path({str(out)!r})):
                print("locked", flush=True)
                sys.stdin.read()
        """)], cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        code = main(["--no-progress", "build", "nuscenes", "--dataroot", str(dataroot),
                     "--version", VERSION, "--out", str(out), "--workers", "1"])
        err = capsys.readouterr().err
        assert code == 1 and err == (f"pedbench: error: another 'pedbench build' into {out} is "
                                     f"running (process {holder.pid}); wait for it to end, or "
                                     "choose another --out\n")
        assert not out.exists() and not out.with_name(f".{out.name}.work").exists()
    finally:
        holder.communicate("")
    dataset = build(dataroot, VERSION, out, progress=False)  # the lock went with its holder
    assert dataset.manifest["counts"]["test"] > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


# --- interrupts ------------------------------------------------------------------------------

#: Runs the command line with each scene's cutting slowed down, in the build process and in
#: its spawned workers (which import this file as their main module), so that a test can
#: interrupt a build while its workers are busy.
SLOW_BUILD = '''
import os, sys, time
from benchmark.data.nuscenes import scene

_cut_scene = scene.cut_scene


def cut_scene(*args, **kwargs):
    # Tell the test this process is cutting a scene now (no guessing with sleeps).
    open(os.path.join(os.environ["SLOW_MARKS"], f"cutting-{os.getpid()}"), "w").close()
    time.sleep(float(os.environ["SLOW_SCENE_S"]))
    return _cut_scene(*args, **kwargs)


cut_scene.__module__, cut_scene.__qualname__ = scene.__name__, "cut_scene"
scene.cut_scene = cut_scene

if __name__ == "__main__":
    from benchmark.cli import main
    from benchmark.data.nuscenes import builder

    builder.cut_scene = cut_scene
    sys.exit(main(sys.argv[1:]))
'''


def _children(pid: int) -> list[int]:
    """Worker processes of ``pid`` (the spawned ones, not the resource tracker)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid and b"spawn_main" in cmdline:
            found.append(int(entry.name))
    return found


def _interruptible() -> None:
    """Give the build the Ctrl-C handling of a terminal: a test runner started in the
    background (as CI may be) inherits an ignored SIGINT, which Python then keeps ignoring."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _slow_build(dataroot: Path, out: Path, tmp_path: Path) -> tuple[subprocess.Popen, list]:
    """Start a two-worker build in its own process group; return it once both workers are
    cutting a scene."""
    script = tmp_path / "slow_build.py"
    script.write_text(SLOW_BUILD)
    marks = tmp_path / "marks"
    marks.mkdir()
    env = {**os.environ, "SLOW_SCENE_S": "4", "PYTHONPATH": str(REPO), "SLOW_MARKS": str(marks)}
    proc = subprocess.Popen(
        [sys.executable, str(script), "--no-progress", "build", "nuscenes", "--dataroot",
         str(dataroot), "--version", VERSION, "--out", str(out), "--workers", "2"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True, preexec_fn=_interruptible)
    deadline = time.monotonic() + 60
    workers: list[int] = []
    while len(workers) < 2 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
        workers = _children(proc.pid)
    assert len(workers) == 2, proc.communicate(timeout=30)
    while len(list(marks.iterdir())) < 2 and time.monotonic() < deadline \
            and proc.poll() is None:
        time.sleep(0.1)  # until both workers are inside a scene (4 s of sleeping each)
    assert len(list(marks.iterdir())) == 2, proc.communicate(timeout=30)
    return proc, workers


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc (Linux)")
def test_ctrl_c_stops_the_build_without_worker_tracebacks_and_the_rerun_resumes(
        dataroot, tmp_path):
    out = tmp_path / "ds"
    proc, workers = _slow_build(dataroot, out, tmp_path)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal does on Ctrl-C: the whole group
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise AssertionError("the interrupted build hung") from None
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "InvalidStateError" not in err and \
        "KeyboardInterrupt" not in err, err
    assert err.strip().endswith("pedbench: interrupted; re-run the same command to resume")
    assert not any(process_alive(pid) for pid in workers)
    work = out.with_name(f".{out.name}.work")
    done = sorted(p.name for p in (work / "scenes").iterdir() if not p.name.startswith("."))
    assert len(done) == 2  # the scenes being cut when Ctrl-C came were finished and kept
    assert build(dataroot, VERSION, out, progress=False).manifest["counts"]["scenes"] == 2


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc (Linux)")
def test_workers_do_not_outlive_a_killed_build(dataroot, tmp_path):
    out = tmp_path / "ds"
    proc, workers = _slow_build(dataroot, out, tmp_path)
    proc.kill()
    proc.communicate(timeout=30)
    deadline = time.monotonic() + 10
    while any(process_alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    lingering = [pid for pid in workers if process_alive(pid)]
    for pid in lingering:  # do not leave them behind when the test fails
        os.kill(pid, signal.SIGKILL)
    assert not lingering, "workers outlived the killed build"
    # the stale lock file of the killed build does not block the next one
    assert build(dataroot, VERSION, out, progress=False).manifest["counts"]["scenes"] == 2


# --- skipped images --------------------------------------------------------------------------


def test_skipped_images_are_named_in_a_hashed_file_info_and_the_build_output(dataroot, tmp_path,
                                                                           capsys):
    root = tmp_path / "root"
    shutil.copytree(dataroot, root)
    front = sorted((root / "samples" / "CAM_FRONT").glob("*.jpg")) + \
        sorted((root / "sweeps" / "CAM_FRONT").glob("*.jpg"))
    assert front
    for path in front:
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    out = tmp_path / "ds"
    code = main(["--no-progress", "build", "nuscenes", "--dataroot", str(root), "--version",
                 VERSION, "--out", str(out), "--workers", "1"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    dataset = open_dataset(out)
    skipped = dataset.skipped_images()
    counts = dataset.manifest["counts"]
    assert len(skipped) == counts["images_truncated"] > 5
    assert {reason for _, reason in skipped} == {"truncated"}
    assert {file for file, _ in skipped} <= {p.relative_to(root).as_posix() for p in front}
    assert all("/CAM_FRONT/" in file for file, _ in skipped)
    assert SKIPPED_IMAGES in dataset.manifest["files"] and dataset.verify() == []
    with open(out / SKIPPED_IMAGES, newline="") as handle:
        assert next(csv.reader(handle)) == ["file", "reason"]
    note = captured.err
    assert f"pedbench: {len(skipped)} camera image(s) could not be used and were skipped; " \
           f"all are listed in {out / SKIPPED_IMAGES}:" in note
    assert f"  {skipped[0][0]} (truncated)" in note and f"... and {len(skipped) - 5} more" in note
    assert f"skipped images: {len(skipped)}, each named with its reason in " \
           f"{out / SKIPPED_IMAGES}" in describe(dataset)


def test_a_clean_build_has_no_skipped_images_file(dataroot, tmp_path):
    dataset = build(dataroot, VERSION, tmp_path / "ds", progress=False)
    assert dataset.skipped_images() == [] and SKIPPED_IMAGES not in dataset.manifest["files"]
    assert "skipped images" not in describe(dataset)

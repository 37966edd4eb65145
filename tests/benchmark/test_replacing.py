"""Replacing a dataset folder (a rebuild, ``pedbench keypoints``) survives a kill between its
renames and never deletes files pedbench did not write there."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from benchmark import replacing
from benchmark.data.catalog import resolve_dataset
from benchmark.data.format import KEYPOINTS, amend_dataset, open_dataset
from benchmark.errors import DatasetError
from tests.helpers import write_tiny_dataset

COUNTS = {"train": 8, "val": 4, "test": 8}


@pytest.fixture()
def ds(tmp_path):
    return write_tiny_dataset(tmp_path / "tiny", counts=COUNTS)


def _siblings(ds):
    return sorted(p.name for p in ds.parent.iterdir())


#: Amends the dataset (argv[1]) with new keypoints and is killed (SIGKILL) right after the
#: first of the two renames of the swap, as by a power cut or the OOM killer.
_KILLED_AMEND = textwrap.dedent("""
    import os, signal, sys
    import numpy as np
    from benchmark import replacing
    from benchmark.data.format import KEYPOINTS, amend_dataset, open_dataset

    dataset = open_dataset(sys.argv[1])
    rename = os.replace
    def rename_then_die(src, dst):
        rename(src, dst)
        if ".old-" in str(dst):
            os.kill(os.getpid(), signal.SIGKILL)
    replacing.os.replace = rename_then_die
    amend_dataset(dataset, {KEYPOINTS: np.ones_like(dataset.keypoints)}, {},
                  leftovers=sys.argv[2:])
""")


@pytest.mark.parametrize("reader", ["open_dataset", "resolve_dataset", "rebuild"])
def test_a_kill_between_the_two_renames_is_finished_by_the_next_run(ds, reader):
    before = open_dataset(ds).fingerprint
    done = subprocess.run([sys.executable, "-c", _KILLED_AMEND, str(ds)], timeout=60,
                          env={**os.environ, "PYTHONPATH": os.getcwd()}, capture_output=True)
    assert done.returncode == -9, done.stderr
    assert not ds.exists()  # the dataset is only under its old and its new copy's names
    assert replacing.journal_path(ds).exists() and replacing.old_copies(ds)
    if reader == "rebuild":
        write_tiny_dataset(ds, counts=COUNTS, seed=1)
        assert open_dataset(ds).fingerprint != before
    else:
        dataset = open_dataset(ds) if reader == "open_dataset" else resolve_dataset(str(ds))
        assert dataset.fingerprint != before  # the amended copy was complete: put in place
        assert (dataset.keypoints == 1).all()
    # No old copy or journal is left; the killed writer's lock file may be (flock ended with
    # its process, so nothing holds it, and the next writer takes it over).
    assert [n for n in _siblings(ds) if n != ".tiny.lock"] == ["tiny"]


def test_an_interrupted_swap_without_its_successor_is_rolled_back(ds):
    before = open_dataset(ds).fingerprint
    old = ds.with_name(".tiny.old-1")
    ds.rename(old)
    replacing.journal_path(ds).write_text('{"successor": ".tiny.partial-2", "old": ".tiny.old-1"}')
    assert open_dataset(ds).fingerprint == before
    assert _siblings(ds) == ["tiny"]


def test_a_rebuild_leaves_no_old_copy_and_removes_one_left_by_a_kill(ds):
    left = ds.with_name(".tiny.old-0123")
    left.mkdir()
    (left / "crops.npy").write_bytes(b"\0" * 1000)
    write_tiny_dataset(ds, counts=COUNTS, seed=1)
    assert _siblings(ds) == ["tiny"]


def test_a_rebuild_refuses_to_delete_files_pedbench_did_not_write(ds):
    (ds / "notes.txt").write_text("my notes")
    (ds / "plots").mkdir()
    (ds / "plots" / "a.png").write_bytes(b"png")
    before = open_dataset(ds).fingerprint
    with pytest.raises(DatasetError, match=r"dataset folder .*/tiny holds 2 file\(s\) pedbench "
                                           r"did not write there \(notes.txt, plots/a.png\); "
                                           r"replacing the folder would delete them"):
        write_tiny_dataset(ds, counts=COUNTS, seed=1)
    assert (ds / "notes.txt").read_text() == "my notes" and (ds / "plots" / "a.png").exists()
    assert open_dataset(ds).fingerprint == before
    assert _siblings(ds) == ["tiny"]


def test_amending_refuses_to_delete_files_pedbench_did_not_write(ds):
    (ds / "notes.txt").write_text("my notes")
    dataset = open_dataset(ds)
    with pytest.raises(DatasetError, match=r"holds 1 file\(s\) pedbench did not write there "
                                           r"\(notes.txt\)"):
        amend_dataset(dataset, {KEYPOINTS: np.ones_like(dataset.keypoints)}, {})
    assert (ds / "notes.txt").read_text() == "my notes"
    assert open_dataset(ds).fingerprint == dataset.fingerprint
    assert _siblings(ds) == ["tiny"]


def test_a_staging_folder_left_by_a_killed_writer_is_removed_by_the_next(ds):
    """A writer killed before its swap leaves ``.tiny.partial-*``; the next writer of the
    dataset holds its lock, so no one else can be writing that folder, and removes it."""
    stale = ds.parent / ".tiny.partial-0123abcd"
    (stale / "splits").mkdir(parents=True)
    (stale / "crops.npy").write_bytes(b"half written")
    dataset = open_dataset(ds)
    amended = amend_dataset(dataset, {KEYPOINTS: np.ones_like(dataset.keypoints)}, {})
    assert not stale.exists() and amended.fingerprint != dataset.fingerprint
    assert _siblings(ds) == ["tiny"]


def test_the_writers_work_folder_is_removed_when_a_kill_is_recovered(ds):
    """A writer's work folder (``.tiny.work``) named as a leftover of the replacement goes
    with the journal once the successor is in place, even when the writer was killed."""
    work = ds.with_name(".tiny.work")
    (work / "scenes").mkdir(parents=True)
    (work / "crops.npy").write_bytes(b"\0" * 1000)
    done = subprocess.run([sys.executable, "-c", _KILLED_AMEND, str(ds), str(work)],
                          timeout=60, env={**os.environ, "PYTHONPATH": os.getcwd()},
                          capture_output=True)
    assert done.returncode == -9, done.stderr
    assert work.is_dir()
    assert (open_dataset(ds).keypoints == 1).all()
    assert [n for n in _siblings(ds) if n != ".tiny.lock"] == ["tiny"]


def test_a_rolled_back_swap_keeps_the_writers_work_folder(ds):
    """The successor is gone, so the writer resumes from its work folder: it is kept."""
    before = open_dataset(ds).fingerprint
    work = ds.with_name(".tiny.work")
    work.mkdir()
    ds.rename(ds.with_name(".tiny.old-1"))
    replacing.journal_path(ds).write_text('{"successor": ".tiny.partial-2", "old": '
                                          '".tiny.old-1", "leftovers": [".tiny.work"]}')
    assert open_dataset(ds).fingerprint == before
    assert _siblings(ds) == [".tiny.work", "tiny"]


@pytest.mark.parametrize("name", ["elsewhere", ".other.work", ".tiny.", "../.tiny.work"])
def test_a_journal_never_removes_what_is_not_the_folders_sibling(ds, name):
    (ds.parent / "elsewhere").mkdir()
    (ds.parent / ".other.work").mkdir()
    (ds.parent / ".tiny.").mkdir()
    replacing.journal_path(ds).write_text('{"successor": ".tiny.partial-2", "old": '
                                          f'".tiny.old-1", "leftovers": ["{name}"]}}')
    open_dataset(ds)
    assert _siblings(ds) == [".other.work", ".tiny.", "elsewhere", "tiny"]

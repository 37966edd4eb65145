"""A waiter is told who holds a lock even when it looks in the moment between the holder
getting the lock and writing its process id."""

from __future__ import annotations

import threading

from benchmark import locking


def test_the_holder_is_read_once_it_has_written_its_id(tmp_path):
    path = tmp_path / "x.lock"
    path.write_text("")
    writer = threading.Timer(0.05, lambda: path.write_text("4242\n"))
    writer.start()
    with open(path, "a+") as handle:
        assert locking._holder(handle) == "4242"
    writer.join()


def test_a_holder_that_never_writes_is_a_question_mark(tmp_path, monkeypatch):
    monkeypatch.setattr(locking, "HOLDER_WAIT_S", 0.05)
    path = tmp_path / "x.lock"
    path.write_text("")
    with open(path, "a+") as handle:
        assert locking._holder(handle) == "?"

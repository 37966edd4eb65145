"""The command line on a hostile disk: a read-only cache, a full disk, a symbolic link loop
under --results or --out. Each is one sentence and exit status 1; nothing written before is
lost and no temporary file is left."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from benchmark.cli import main
from tests.helpers import write_tiny_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write_tiny_dataset(tmp_path_factory.mktemp("storage") / "tiny", crop_size=None,
                              counts={"train": 8, "val": 4, "test": 20})


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _pedbench(args: list[str], env: dict[str, str],
              prefix: str = "") -> subprocess.CompletedProcess:
    """``pedbench ARGS`` in a fresh process; ``prefix`` is Python run first (e.g. limits)."""
    code = f"{prefix}\nimport sys\nfrom benchmark.cli import main\nsys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, "--no-progress", *args],
                          env={**os.environ, "PYTHONPATH": os.getcwd(), **env},
                          capture_output=True, text=True, timeout=120)


def _one_sentence(done: subprocess.CompletedProcess) -> str:
    assert done.returncode == 1, done.stderr
    assert "Traceback" not in done.stderr
    lines = [line for line in done.stderr.splitlines() if line.startswith("pedbench: error:")]
    assert len(lines) == 1, done.stderr
    return lines[0]


_FULL_DISK = textwrap.dedent("""
    import resource, signal
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (400, 400))
""")


def test_a_full_disk_is_one_sentence_and_keeps_the_records_written(dataset, tmp_path):
    home, results = tmp_path / "home", tmp_path / "results"
    args = ["run", "--predictor", "cv", "--dataset", str(dataset), "--results", str(results)]
    assert _pedbench(args, {"PEDBENCH_HOME": str(home)}).returncode == 0
    before = _tree(results)
    done = _pedbench(args, {"PEDBENCH_HOME": str(home)}, prefix=_FULL_DISK)
    line = _one_sentence(done)
    assert "(File too large): the file would exceed the largest file" in line, line
    assert _tree(results) == before  # same names, same bytes: no temporary file either


def _read_only(folder: Path) -> list[str] | None:
    """A command prefix that runs its command with ``folder`` mounted read-only (a user and
    mount namespace), or None where that cannot be made here."""
    if shutil.which("unshare") is None:
        return None
    prefix = ["unshare", "-rm", "sh", "-c", 'mount --bind -o ro "$0" "$0" && exec "$@"',
              str(folder)]
    probe = subprocess.run([*prefix, "touch", str(folder / "probe")], capture_output=True)
    return prefix if probe.returncode != 0 and not (folder / "probe").exists() else None


def test_a_read_only_cache_is_one_sentence(dataset, tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    prefix = _read_only(home)
    if prefix is None:
        if os.geteuid() == 0:
            pytest.skip("no way here to make a folder read-only for root")
        home.chmod(0o555)
        prefix = []
    code = "import sys\nfrom benchmark.cli import main\nsys.exit(main(sys.argv[1:]))"
    done = subprocess.run(
        [*prefix, sys.executable, "-c", code, "--no-progress", "run", "--predictor", "cv",
         "--dataset", str(dataset)],
        env={**os.environ, "PYTHONPATH": os.getcwd(), "PEDBENCH_HOME": str(home)},
        capture_output=True, text=True, timeout=120)
    home.chmod(0o755)
    line = _one_sentence(done)
    assert f"{home}" in line and ("read-only" in line or "permission is denied" in line), line
    assert list(home.iterdir()) == []


@pytest.mark.parametrize("verb", ["run", "leaderboard"])
def test_a_link_loop_under_results_or_out_is_one_sentence(capsys, dataset, tmp_path, verb):
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    if verb == "run":
        args = ["run", "--predictor", "cv", "--dataset", str(dataset),
                "--results", str(loop / "records")]
    else:
        args = ["leaderboard", "--results", str(tmp_path), "--out", str(loop / "board"),
                "--no-figures"]
    assert main(["--no-progress", *args]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"{loop} is a symbolic link that leads nowhere (a link loop or a missing target)" \
        in err


def test_a_link_loop_as_the_figure_to_write_is_one_sentence(capsys, dataset, tmp_path):
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    assert main(["--no-progress", "show", "--predictor", "cv", "--instance", "0",
                 "--dataset", str(dataset), "--out", str(loop)]) == 1
    err = capsys.readouterr().err
    assert err == (f"pedbench: error: --out {loop} is a symbolic link that leads nowhere (a "
                   "link loop or a missing target); remove or fix the link, or name another "
                   "file\n")
    assert loop.is_symlink()


def test_a_complete_checkpoint_in_a_read_only_cache_is_used(dataset, tmp_path):
    home = tmp_path / "home"
    args = ["run", "--predictor", "dipa", "--epochs", "1", "--dataset", str(dataset)]
    trained = _pedbench([*args, "--results", str(tmp_path / "first")],
                        {"PEDBENCH_HOME": str(home)})
    assert trained.returncode == 0, trained.stderr
    prefix = _read_only(home)
    if prefix is None:
        pytest.skip("no way here to mount a folder read-only")
    before = _tree(home)
    code = "import sys\nfrom benchmark.cli import main\nsys.exit(main(sys.argv[1:]))"
    done = subprocess.run(
        [*prefix, sys.executable, "-c", code, "--no-progress", *args,
         "--results", str(tmp_path / "again")],
        env={**os.environ, "PYTHONPATH": os.getcwd(), "PEDBENCH_HOME": str(home)},
        capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "again" / dataset.name / "dipa.json").is_file()
    assert _tree(home) == before

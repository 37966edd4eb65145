"""The command line, end to end on small datasets: list, run, compare, leaderboard, errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from benchmark.cli import main
from tests.helpers import write_tiny_dataset
from tests.test_third_party_example import pip_install_target


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write_tiny_dataset(tmp_path_factory.mktemp("cli") / "tiny", crop_size=None,
                              counts={"train": 32, "val": 8, "test": 200})


def _main(capsys, *args: str) -> tuple[int, str, str]:
    code = main(["--no-progress", *args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_list_shows_builtins_with_distribution_and_version(capsys):
    code, out, _ = _main(capsys, "list")
    assert code == 0
    for name in ("cv", "da"):
        line = next(line for line in out.splitlines() if line.split()[:1] == [name])
        assert "pedbench" in line and "0.1.0" in line


def test_run_compare_and_leaderboard(capsys, dataset, tmp_path):
    results = str(tmp_path / "results")
    code, out, _ = _main(capsys, "run", "--predictor", "cv", "--predictor", "da",
                         "--dataset", str(dataset), "--results", results)
    assert code == 0
    assert "Full 1 s" in out and "Motion changes 3 s" in out and "RMS" in out
    code, out, _ = _main(capsys, "compare", "--predictor", "da", "--predictor", "cv",
                         "--dataset", str(dataset), "--results", results, "--metric", "RMS",
                         "--horizon", "3.0", "--json")
    assert code == 0
    payload = json.loads(out)
    assert set(payload) == {"difference", "ci95", "n"} and payload["n"] == 200
    assert payload["ci95"][0] <= payload["difference"] <= payload["ci95"][1]
    out_dir = tmp_path / "board"
    args = ["leaderboard", "--results", results, "--out", str(out_dir), "--no-figures"]
    assert _main(capsys, *args)[0] == 0
    first = {p.name: p.read_bytes() for p in out_dir.iterdir()}
    assert _main(capsys, *args)[0] == 0
    assert {p.name: p.read_bytes() for p in out_dir.iterdir()} == first
    assert b"| RMS | cv |" in first["LEADERBOARD.md"]


def test_several_predictors_run_each_in_a_fresh_process(capsys, dataset, tmp_path,
                                                          monkeypatch):
    """With more than one predictor nothing runs in this process: each predictor gets a
    fresh one (the parent's runner.run is broken here and never called); a predictor the
    dataset cannot feed is skipped with one line, and the others still run."""
    from benchmark import runner

    def broken(*args, **kwargs):
        raise AssertionError("ran in the parent process")

    monkeypatch.setattr(runner, "run", broken)
    results = tmp_path / "results"
    code, out, err = _main(capsys, "run", "--predictor", "cv", "--predictor", "app_pose",
                           "--predictor", "da", "--dataset", str(dataset),
                           "--results", str(results))
    assert code == 0, err
    assert out.count("Full 1 s") == 2
    assert "pedbench: skipping app_pose:" in err
    assert sorted(p.name for p in (results / "tiny").glob("*.json")) == ["cv.json", "da.json"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        pytest.param(["run", "--predictor", "cvv"], "did you mean 'cv'", id="typo"),
        pytest.param(["run", "--predictor", "cv", "--dataset", "/no/such/folder"],
                     "no dataset folder", id="missing-dataset"),
        pytest.param(["compare", "--predictor", "cv"], "exactly two", id="one-predictor"),
        pytest.param(["run", "--predictor", "cv", "--predictor", "da", "--epochs", "2"],
                     "apply to one predictor", id="config-for-several"),
        pytest.param(["info", "/no/such"], "no dataset folder", id="info-missing"),
    ],
)
def test_errors_are_one_sentence_and_exit_non_zero(capsys, args, message):
    code, _, err = _main(capsys, *args)
    assert code == 1
    assert message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_verify_names_a_flipped_byte(capsys, tmp_path):
    path = write_tiny_dataset(tmp_path / "flip", crop_size=8)
    assert _main(capsys, "verify", str(path))[0] == 0
    target = path / "splits" / "test" / "future.npy"
    data = bytearray(target.read_bytes())
    data[-3] ^= 0x01
    target.write_bytes(bytes(data))
    code, out, _ = _main(capsys, "verify", str(path))
    assert code == 1 and "splits/test/future.npy" in out


def test_third_party_plugin_runs_through_run_and_leaderboard(tmp_path, dataset):
    """A package installed beside pedbench, and nothing changed in pedbench."""
    site = pip_install_target(tmp_path)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [
        str(site), os.environ.get("PYTHONPATH")]))}
    env.pop("PEDBENCH_DISABLE_PLUGIN_AUTOLOAD", None)
    results, board = tmp_path / "results", tmp_path / "board"

    def cli(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "benchmark.cli", "--no-progress", *args],
                              capture_output=True, text=True, env=env)

    listed = cli("list")
    assert "cv_mixture" in listed.stdout and "pedbench-example-predictor" in listed.stdout
    ran = cli("run", "--predictor", "cv_mixture", "--dataset", str(dataset),
              "--results", str(results))
    assert ran.returncode == 0, ran.stderr
    assert "NLL" in ran.stdout
    board_run = cli("leaderboard", "--results", str(results), "--out", str(board),
                    "--no-figures")
    assert board_run.returncode == 0, board_run.stderr
    assert "| predRMS | cv_mixture |" in (board / "LEADERBOARD.md").read_text()


def test_synth_then_build_nuscenes_then_run(capsys, tmp_path):
    """DESIGN §5.1: the synthetic world goes through exactly the builder real data takes."""
    dataroot, dataset = tmp_path / "root", tmp_path / "ds"
    assert _main(capsys, "synth", "--out", str(dataroot), "--scenes", "2", "--pedestrians", "6",
                 "--image-size", "320x180", "--workers", "1")[0] == 0
    assert (dataroot / "v1.0-trainval" / "sample_data.json").is_file()
    code, _, err = _main(capsys, "build", "nuscenes", "--dataroot", str(dataroot), "--version",
                         "v1.0-trainval", "--out", str(dataset))
    assert code == 0, err
    code, out, _ = _main(capsys, "info", str(dataset))
    counts = {line.split()[0]: int(line.split()[-1]) for line in out.splitlines()
              if line.split()[:1] in (["train"], ["val"], ["test"])}
    assert counts["train"] > 0 and counts["val"] > 0 and counts["test"] > 0
    code, out, _ = _main(capsys, "run", "--predictor", "cv", "--dataset", str(dataset),
                         "--results", str(tmp_path / "results"))
    assert code == 0 and f"Full n = {counts['test']}" in out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        pytest.param(["run", "--predictor", "cv", "--results", "{file}"],
                     "--results {file} is a file; it must name a folder", id="run-results"),
        pytest.param(["compare", "--predictor", "cv", "--predictor", "da", "--results", "{file}"],
                     "--results {file} is a file; it must name a folder", id="compare-results"),
        pytest.param(["leaderboard", "--results", "{file}/sub"],
                     "--results {file}/sub lies under {file}, which is a file", id="under-file"),
        pytest.param(["leaderboard", "--out", "{file}"],
                     "--out {file} is a file; it must name a folder", id="leaderboard-out"),
        pytest.param(["show", "--predictor", "cv", "--instance", "0", "--out", "{folder}"],
                     "--out {folder} is a folder; name the file to write", id="show-out"),
        pytest.param(["show", "--predictor", "cv", "--instance", "0", "--out", "{file}/x.png"],
                     "--out {file}/x.png lies under {file}, which is a file", id="show-under"),
    ],
)
def test_path_arguments_of_the_wrong_kind_are_one_sentence(capsys, tmp_path, dataset, args,
                                                           message):
    file, folder = tmp_path / "a-file", tmp_path / "a-folder"
    file.write_text("x")
    folder.mkdir()
    args = [a.format(file=file, folder=folder) for a in args] + ["--dataset", str(dataset)] * (
        args[0] in ("run", "show"))
    code, out, err = _main(capsys, *args)
    assert code == 1 and out == ""
    assert err.startswith(f"pedbench: error: {message.format(file=file, folder=folder)}")
    assert len(err.strip().splitlines()) == 1
    assert [p.name for p in folder.iterdir()] == [] and file.read_text() == "x"


@pytest.mark.parametrize("verb", [["info"], ["run", "--predictor", "cv"], ["leaderboard"]])
def test_pedbench_home_naming_a_file_is_one_sentence(capsys, tmp_path, monkeypatch, verb):
    home = tmp_path / "home-file"
    home.write_text("x")
    monkeypatch.setenv("PEDBENCH_HOME", str(home))
    code, _, err = _main(capsys, *verb)
    assert code == 1
    assert err.strip() == f"pedbench: error: PEDBENCH_HOME {home} is a file; it must name a folder"


def test_run_all_takes_the_trajectory_predictors_first():
    """Fewest inputs first, so that app_net's warm start finds dipa's checkpoint."""
    import argparse

    from benchmark.cli import _run_names

    names = _run_names(argparse.Namespace(predictor=["all"], builtin_only=True))
    assert names == ["cv", "da", "dipa", "app_pose", "app_net"]

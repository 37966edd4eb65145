"""The command line, end to end on small datasets: list, run, compare, leaderboard, errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from benchmark.cli import main
from tests.benchmark.test_registry import write_fake_distribution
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
    assert "cv (pedbench 0.1.0, K = 1) on " in out
    code, out, _ = _main(capsys, "compare", "--predictor", "da", "--predictor", "cv",
                         "--dataset", str(dataset), "--results", results, "--metric", "RMS",
                         "--horizon", "3.0")
    assert code == 0 and "da (K = 1)" in out and "cv (K = 1)" in out
    code, out, _ = _main(capsys, "compare", "--predictor", "da", "--predictor", "cv",
                         "--dataset", str(dataset), "--results", results, "--metric", "RMS",
                         "--horizon", "3.0", "--json")
    assert code == 0
    payload = json.loads(out)
    assert [(c["subset"], c["metric"], c["horizon"]) for c in payload] == [
        ("full", "RMS", "3.0"), ("motion_changes", "RMS", "3.0")]
    assert payload[0]["n"] == payload[0]["pedestrians"] == 200  # a walk per pedestrian
    assert all(c["ci95"][0] <= c["difference"] <= c["ci95"][1] for c in payload)
    out_dir = tmp_path / "board"
    args = ["leaderboard", "--results", results, "--out", str(out_dir), "--no-figures"]
    assert _main(capsys, *args)[0] == 0
    first = {p.name: p.read_bytes() for p in out_dir.iterdir()}
    assert _main(capsys, *args)[0] == 0
    assert {p.name: p.read_bytes() for p in out_dir.iterdir()} == first
    assert b"| RMS | cv | 1 |" in first["LEADERBOARD.md"]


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
    assert "pedbench: skipping app_pose seed 0:" in err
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


@pytest.mark.integration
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


def test_run_all_puts_each_predictor_after_those_it_requires():
    """``--predictor all`` is ordered by the ``requires`` declarations (app_net requires
    dipa), otherwise by name; seeds of a predictor wait on the same seed of what it
    requires."""
    import argparse

    from benchmark.cli import _run_names
    from benchmark.runner import plan_jobs

    names = _run_names(argparse.Namespace(predictor=["all"], builtin_only=True))
    assert names == ["app_pose", "cv", "da", "dipa", "app_net"]
    jobs = plan_jobs(["app_net", "cv", "dipa"], [0, 1], builtin_only=True)
    assert [j.label for j in jobs] == ["cv", "dipa seed 0", "dipa seed 1", "app_net seed 0",
                                       "app_net seed 1"]
    assert [n.label for n in jobs[-1].needs] == ["dipa seed 1"]
    assert plan_jobs(["app_net"], [0], config={"warm_start": False},
                     builtin_only=True)[0].needs == ()


CARELESS = """
import os
import numpy as np
from benchmark.protocol import Forecast

class Careless:
    inputs = frozenset({"positions"})

    def __init__(self, how):
        self.how = how

    def predict(self, history):
        if self.how == "exits":
            raise SystemExit(0)
        if self.how == "crashes":
            os._exit(3)
        if self.how == "raises":
            raise RuntimeError("boom")
        if self.how == "interrupts":
            raise KeyboardInterrupt
        print("chatty plugin output")
        last = history.positions[:, -1]
        steps = len(history.future_timestamps)
        means = np.repeat(last[:, None, None], steps, axis=2)
        return Forecast(means, None, np.ones((len(last), 1)))

def exits(): return Careless("exits")
def crashes(): return Careless("crashes")
def raises(): return Careless("raises")
def chatty(): return Careless("chatty")
def interrupts(): return Careless("interrupts")
"""


def test_one_careless_plugin_cannot_sink_a_run_of_several(capsys, dataset, tmp_path,
                                                          monkeypatch):
    """A plugin that exits with status 0, ends its process, raises, or prints to stdout:
    each failure is one line naming the predictor and its distribution, the others still
    run and print clean tables, a summary line lists what failed, and the status is 1."""
    site = tmp_path / "site"
    (site / "careless_plugins").mkdir(parents=True)
    (site / "careless_plugins" / "__init__.py").write_text(CARELESS)
    write_fake_distribution(site, "careless-plugins", "1.0", {
        n: f"careless_plugins:{n}" for n in ("exits", "crashes", "raises", "chatty",
                                             "interrupts")})
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(site), *sys.path]))
    args = ["run", "--dataset", str(dataset), "--results", str(tmp_path / "results")]
    for name in ("exits", "crashes", "raises", "chatty", "cv"):
        args += ["--predictor", name]
    code, out, err = _main(capsys, *args)
    assert code == 1
    assert out.count("Full 1 s") == 2  # chatty and cv
    assert "chatty plugin output" not in out
    for name, why in (("exits", "SystemExit"), ("crashes", "ended without a result"),
                      ("raises", "RuntimeError: boom")):
        line = next(x for x in err.splitlines() if f"'{name}' (careless-plugins 1.0)" in x)
        assert why in line, line
    assert err.splitlines()[-1] == "pedbench: ran 2 of 5; failed: exits, crashes, raises"
    # Alone, in this process: a SystemExit(0) is a failure, not a silent success, and a
    # KeyboardInterrupt no signal caused is not called an interrupt to resume from.
    code, _, err = _main(capsys, *args[:5], "--predictor", "exits")
    assert code == 1 and "'exits' (careless-plugins 1.0) failed: SystemExit" in err
    code, _, err = _main(capsys, *args[:5], "--predictor", "interrupts")
    assert code == 1 and "without an interrupt signal" in err and "resume" not in err


def test_run_verify_catches_a_byte_changed_after_a_remembered_check(capsys, dataset, tmp_path):
    """A split file changed in place with its size and time kept passes the remembered check
    of a plain run; ``run --verify`` hashes every file again and refuses, naming the file."""
    import shutil

    copy = tmp_path / "tiny"
    shutil.copytree(dataset, copy)
    args = ["run", "--predictor", "cv", "--dataset", str(copy), "--results",
            str(tmp_path / "results")]
    assert _main(capsys, *args)[0] == 0
    future = copy / "splits" / "test" / "future.npy"
    stat = future.stat()
    data = bytearray(future.read_bytes())
    data[-3] ^= 0x40
    with open(future, "r+b") as handle:  # in place: same inode, same size
        handle.write(data)
    os.utime(future, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    code, _, err = _main(capsys, *args, "--verify")
    assert code == 1 and "future.npy: SHA-256 differs from the manifest" in err


@pytest.mark.integration
def test_seeds_on_a_dask_cluster_give_the_records_of_one_process(capsys, dataset, tmp_path,
                                                                  monkeypatch):
    """``--seeds 2 --scheduler local``: the jobs run on a LocalCluster, each seed's per-instance
    values are byte for byte those of the run without a cluster."""
    pytest.importorskip("distributed")
    runs = {}
    for how, extra in (("alone", []), ("dask", ["--scheduler", "local", "--workers", "2"])):
        monkeypatch.setenv("PEDBENCH_HOME", str(tmp_path / how))
        results = tmp_path / how / "results"
        code, out, err = _main(capsys, "run", "--predictor", "dipa", "--seeds", "2",
                               "--epochs", "1", "--dataset", str(dataset), "--results",
                               str(results), *extra)
        assert code == 0, err
        assert "pedbench: ran 2 of 2" in err
        runs[how] = {p.name: p.read_bytes() for p in (results / "tiny").glob("*.parquet")}
    assert sorted(runs["alone"]) == ["dipa.instances.parquet", "dipa@seed-1.instances.parquet"]
    assert runs["alone"] == runs["dask"]


def test_the_leaderboard_refuses_a_record_whose_per_instance_file_is_gone(capsys, dataset,
                                                                         tmp_path):
    """Every published number is recomputed from the per-instance values: without them the
    leaderboard says which file is missing instead of rendering the stored numbers."""
    results = tmp_path / "results"
    assert _main(capsys, "run", "--predictor", "cv", "--dataset", str(dataset), "--results",
                 str(results))[0] == 0
    (results / "tiny" / "cv.instances.parquet").unlink()
    code, _, err = _main(capsys, "leaderboard", "--results", str(results), "--out",
                         str(tmp_path / "board"), "--no-figures")
    assert code == 1 and "cv.instances.parquet: per-instance values missing" in err


HOSTILE = """
import json
import os
from pathlib import Path

import numpy as np
from benchmark.protocol import Forecast


def _misbehave(how):
    if how == "exits":
        raise SystemExit(0)
    if how == "crashes":
        os._exit(3)
    if how == "raises":
        raise RuntimeError("boom")
    if how == "interrupts":
        raise KeyboardInterrupt
    if how == "prints":
        print("hostile plugin output")


class Hostile:
    inputs = frozenset({"positions"})
    where, how = "nowhere", None

    def __init__(self):
        if self.where == "init":
            _misbehave(self.how)

    def predict(self, history):
        last = history.positions[:, -1]
        steps = len(history.future_timestamps)
        means = np.repeat(last[:, None, None], steps, axis=2)
        return Forecast(means, None, np.ones((len(last), 1)))


class Learns(Hostile):
    def fit(self, train, val, *, seed, progress, required=None):
        if self.where == "fit":
            _misbehave(self.how)

    def save(self, folder):
        Path(folder, "weights.json").write_text(json.dumps({}))

    def load(self, folder):
        if self.where == "load" and os.environ.get("HOSTILE_LOAD") == "1":
            _misbehave(self.how)


def _kind(base, where, how):
    return type(f"{where}_{how}", (base,), {"where": where, "how": how})


for _how in ("exits", "crashes", "raises", "interrupts", "prints"):
    globals()[f"init_{_how}"] = _kind(Hostile, "init", _how)
    globals()[f"fit_{_how}"] = _kind(Learns, "fit", _how)
    globals()[f"load_{_how}"] = _kind(Learns, "load", _how)


class needs_fit_raises(Learns):
    requires = {"fit_raises": {}}
"""
HOSTILE_NAMES = [f"{where}_{how}" for where in ("init", "fit", "load")
                 for how in ("exits", "crashes", "raises", "interrupts", "prints")]


@pytest.fixture()
def hostile(tmp_path, monkeypatch) -> Path:
    """'hostile-plugins': predictors that exit, end their process, raise, raise
    KeyboardInterrupt or print in their constructor, fit or load (``<where>_<how>``), one
    whose module exits on import, and one that requires ``fit_raises``."""
    site = tmp_path / "site"
    (site / "hostile_plugins").mkdir(parents=True)
    (site / "hostile_plugins" / "__init__.py").write_text(HOSTILE)
    (site / "hostile_on_import.py").write_text("raise SystemExit(0)\n")
    write_fake_distribution(site, "hostile-plugins", "1.0", {
        **{n: f"hostile_plugins:{n}" for n in [*HOSTILE_NAMES, "needs_fit_raises"]},
        "exits_on_import": "hostile_on_import:Thing"})
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(site), *sys.path]))
    monkeypatch.delenv("PEDBENCH_DISABLE_PLUGIN_AUTOLOAD", raising=False)
    return site


def _failure_line(err: str, name: str) -> str:
    return next(x for x in err.splitlines() if f"'{name}' (hostile-plugins 1.0)" in x)


@pytest.mark.parametrize("where", ["init", "fit", "load"])
def test_a_plugin_failing_in_init_fit_or_load_cannot_sink_a_run_of_several(
        capsys, dataset, tmp_path, hostile, monkeypatch, where):
    """Whether a plugin exits, ends its process, raises or raises KeyboardInterrupt while it
    is created, trained or loaded: each failure is one sentence naming the predictor and its
    distribution, the others run and print clean tables, and the summary names the
    failures."""
    names = [f"{where}_{how}" for how in ("exits", "crashes", "raises", "interrupts",
                                           "prints")]
    args = ["run", "--dataset", str(dataset), "--results", str(tmp_path / "results")]
    for name in (*names, "cv"):
        args += ["--predictor", name]
    if where == "load":  # train and save first, so that the run below loads
        warm = [str(tmp_path / "warm") if a == str(tmp_path / "results") else a for a in args]
        assert _main(capsys, *warm)[0] == 0
        monkeypatch.setenv("HOSTILE_LOAD", "1")
    code, out, err = _main(capsys, *args)
    assert code == 1
    assert out.count("Full 1 s") == 2 and "hostile plugin output" not in out  # prints, cv
    for how, why in (("exits", "SystemExit"), ("raises", "RuntimeError: boom"),
                     ("interrupts", "KeyboardInterrupt"),
                     ("crashes", "ended the process" if where == "init"
                      else "ended without a result")):
        assert why in _failure_line(err, f"{where}_{how}")
    seed = "" if where == "init" else " seed 0"
    assert err.splitlines()[-1] == (
        f"pedbench: ran 2 of 6; failed: {where}_exits{seed}, {where}_crashes{seed}, "
        f"{where}_raises{seed}, {where}_interrupts{seed}")
    assert sorted(p.name for p in (tmp_path / "results" / "tiny").glob("*.json")) == [
        "cv.json", f"{where}_prints.json"]


def test_a_plugin_exiting_on_import_cannot_sink_a_run_or_the_listing(capsys, dataset,
                                                                      tmp_path, hostile):
    code, out, err = _main(capsys, "run", "--predictor", "exits_on_import", "--predictor",
                           "cv", "--dataset", str(dataset), "--results",
                           str(tmp_path / "results"))
    assert code == 1 and out.count("Full 1 s") == 1
    assert _failure_line(err, "exits_on_import").endswith(
        "failed to import hostile_on_import:Thing: SystemExit: 0")
    code, out, _ = _main(capsys, "list")
    assert code == 0
    rows = {line.split()[0]: line for line in out.splitlines()[2:]}
    assert rows["exits_on_import"].endswith("error: SystemExit: 0")
    assert rows["init_crashes"].endswith("error: ended the process importing and creating "
                                         "it (exit status 3)")
    assert rows["init_interrupts"].endswith("error: KeyboardInterrupt")
    assert rows["cv"].endswith("ok") and rows["init_prints"].endswith("ok")
    assert "hostile plugin output" not in out


def test_debug_shows_the_traceback_of_a_plugin_failing_in_a_worker(capsys, dataset,
                                                                     tmp_path, hostile):
    code, _, err = main(["--no-progress", "--debug", "run", "--predictor", "fit_raises",
                         "--predictor", "cv", "--dataset", str(dataset), "--results",
                         str(tmp_path / "results")]), *capsys.readouterr()
    assert code == 1
    assert "Traceback (most recent call last)" in err and "NoneType: None" not in err
    line = _failure_line(err, "fit_raises")
    assert line.endswith("failed: RuntimeError: boom") and "--debug" not in line


def test_a_failing_required_predictor_is_named_by_its_dependent(capsys, dataset, tmp_path,
                                                                 hostile):
    """needs_fit_raises requires fit_raises, which is not requested and fails in fit: the
    dependent is reported as not run, naming the required predictor and its failure."""
    code, out, err = _main(capsys, "run", "--predictor", "needs_fit_raises", "--predictor",
                           "cv", "--dataset", str(dataset), "--results",
                           str(tmp_path / "results"))
    assert code == 1 and out.count("Full 1 s") == 1
    assert ("pedbench: predictor 'needs_fit_raises' (hostile-plugins 1.0) at seed 0 not run: "
            "the predictor it requires, 'fit_raises' (hostile-plugins 1.0), failed: "
            "RuntimeError: boom") in err.splitlines()
    assert err.splitlines()[-1] == "pedbench: ran 1 of 2; not run: needs_fit_raises seed 0"


def test_a_lone_run_with_a_plugin_exiting_in_its_constructor_is_one_sentence(
        capsys, dataset, tmp_path, hostile):
    code, out, err = _main(capsys, "run", "--predictor", "init_exits", "--dataset",
                           str(dataset), "--results", str(tmp_path / "results"))
    assert code == 1 and out == ""
    assert err.strip() == ("pedbench: error: predictor 'init_exits' (hostile-plugins 1.0) "
                           "could not be created with config {}: SystemExit: 0")


def test_a_lone_run_refuses_a_scheduler_it_cannot_reach_before_any_work(capsys, dataset,
                                                                         tmp_path,
                                                                         monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.setenv("PEDBENCH_SCHEDULER_TIMEOUT_S", "2")
    results = tmp_path / "results"
    code, out, err = _main(capsys, "run", "--predictor", "cv", "--dataset", str(dataset),
                           "--results", str(results), "--scheduler", "tcp://127.0.0.1:1")
    assert code == 1 and out == "" and not results.exists()
    assert err.startswith("pedbench: error: ") and len(err.strip().splitlines()) == 1
    assert "Dask scheduler" in err and "--scheduler tcp://127.0.0.1:1" in err

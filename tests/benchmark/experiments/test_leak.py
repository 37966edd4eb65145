"""``pedbench experiment leak`` (DESIGN §10): annotation variants that share one rendering,
the leak measure, the plan's refusals, the experiment end to end (records that compare and
leaderboard read, resuming), its Dask path and the real-dataroot path."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from benchmark.cli import main
from benchmark.data.format import open_dataset
from benchmark.data.synthetic import SynthConfig, generate
from benchmark.data.synthetic.names import scene_names
from benchmark.data.synthetic.scene import scene_motion
from benchmark.data.synthetic.variants import write_variant
from benchmark.errors import PedbenchError
from benchmark.experiments import leak, leak_measure
from benchmark.experiments.leak_plan import make_plan
from benchmark.results import read_record
from tests.helpers import not_a_dask_scheduler

TINY = SynthConfig(scenes=2, scene_duration_s=6.0, image_width=160, image_height=90,
                   pedestrians_per_scene=3)
#: A world for the experiment in tests: 3 scenes (one of them a test scene), many starts.
WORLD = {"scene_duration_s": 10.0, "image_width": 320, "image_height": 180,
         "pedestrians_per_scene": 10,
         "behaviour_weights": (("stop_and_go", 0.6), ("initiation", 0.3), ("walking", 0.1))}
STARTS = SynthConfig(scenes=8, pedestrians_per_scene=40, behaviour_weights=(
    ("stop_and_go", 0.6), ("initiation", 0.4)))


def _digests(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


# --- annotation variants ----------------------------------------------------------------------


@pytest.mark.integration
def test_a_variant_is_the_generated_world_of_its_config_and_shares_the_images(tmp_path) -> None:
    rendered = generate(tmp_path / "render", TINY, progress=False)
    variant = write_variant(rendered, TINY, tmp_path / "s1", smoothing_s=1.0)
    direct = generate(tmp_path / "direct", TINY.with_options(smoothing_s=1.0), progress=False)
    assert _digests(variant) == _digests(direct)
    images = sorted(p.relative_to(rendered) for p in rendered.rglob("*.jpg"))
    assert len(images) > 100
    for relative in images:  # the same files, not copies: rendered once
        assert os.stat(variant / relative).st_ino == os.stat(rendered / relative).st_ino
    differ = {k for k, v in _digests(rendered).items() if _digests(variant)[k] != v}
    assert differ == {f"{TINY.version}/sample_annotation.json",
                      f"{TINY.version}/synthetic_config.json"}
    assert write_variant(rendered, TINY, variant, smoothing_s=1.0) == variant  # done: kept


def test_a_variant_changes_only_annotation_knobs(tmp_path) -> None:
    rendered = generate(tmp_path / "render", TINY, progress=False)
    with pytest.raises(PedbenchError, match="only smoothing_s, position_noise_m"):
        write_variant(rendered, TINY, tmp_path / "v", seed=3)
    with pytest.raises(PedbenchError, match="not the synthetic dataroot of the given world"):
        write_variant(rendered, TINY.with_options(seed=4), tmp_path / "v", smoothing_s=1.0)


# --- the leak measure -------------------------------------------------------------------------

_T = np.arange(0.0, 4.01, 0.5)


@pytest.mark.parametrize(
    ("positions", "expected"),
    [
        # still until the onset at 2 s, then 0.1 m per sample: moved at 2.5 s
        (np.maximum(_T - 2.0, 0.0) * 0.2, -0.5),
        # moving 0.06 m from 1 s on (smoothed): left the standstill 1 s before the onset
        (np.where(_T >= 1.0, 0.06 + np.maximum(_T - 2.0, 0.0), 0.0), 1.0),
        # never still after the rest start (0.2 s): onset - first sample after it
        (np.full(len(_T), 0.3), 1.5),
        # moved on arrival (0.5, 1 s), still at 1.5 s, moved at the onset: the last still
        # sample before the onset counts, so the arrival is no leak
        (np.array([0, 0.1, 0.1, 0.02, 0.3, 0.4, 0.5, 0.6, 0.7]), 0.0),
    ],
    ids=["causal", "smoothed", "never-still", "arrival"],
)
def test_lead_is_onset_minus_leaving_the_standstill(positions, expected) -> None:
    xy = np.stack([positions, np.zeros_like(positions)], axis=-1)
    assert leak_measure.lead_s(_T, xy, np.zeros(2), 0.2, 2.0) == pytest.approx(expected)


def test_leak_summary_clips_negative_leads() -> None:
    summary = leak_measure.summarize([-0.5, 0.0, 0.2, 0.4])
    assert (summary.n, summary.median_s, summary.share_leaking) == (4, 0.1, 0.5)
    assert summary.p90_s == pytest.approx(0.34)
    assert leak_measure.summarize([]).n == 0


@pytest.fixture(scope="module")
def leads_by_smoothing() -> dict[float, leak_measure.Leads]:
    return {s: leak_measure.measure(STARTS.with_options(smoothing_s=s))
            for s in (0.0, 1.5, 3.0, 4.5)}


def test_no_smoothing_leaks_nothing_at_keyframes(leads_by_smoothing) -> None:
    leads = leads_by_smoothing[0.0]
    assert len(leads.keyframes) >= 40
    assert (leads.keyframes <= 0).all()  # the causal anchor: exactly zero leak
    summary = leak_measure.summarize(leads.keyframes)
    assert summary.median_s == summary.p90_s == summary.share_leaking == 0.0


def test_leak_grows_with_smoothing(leads_by_smoothing) -> None:
    for trajectory in ("keyframes", "grid"):
        medians = [leak_measure.summarize(leads_by_smoothing[s].of(trajectory)).median_s
                   for s in (0.0, 1.5, 3.0, 4.5)]
        p90 = [leak_measure.summarize(leads_by_smoothing[s].of(trajectory)).p90_s
               for s in (0.0, 1.5, 3.0, 4.5)]
        assert medians == sorted(medians) and p90 == sorted(p90), trajectory
        assert medians[-1] > 0.3 and p90[-1] > p90[0] + 0.3, trajectory
        # a centred window of w seconds moves the annotation at most w / 2 early, plus one
        # keyframe period for the interpolated grid
        assert leads_by_smoothing[4.5].of(trajectory).max() <= 4.5 / 2 + 0.5 + 1e-6


def test_interpolation_alone_leaks_at_most_one_keyframe_period(leads_by_smoothing) -> None:
    """Unsmoothed annotations are exact at the keyframes, so the 10 Hz grid leaves the
    standstill at most one grid step (0.1 s: keyframe times jitter off the grid) after the
    first moved keyframe, and at most one keyframe period (0.5 s) before it."""
    leads = leads_by_smoothing[0.0]
    assert (leads.grid >= leads.keyframes - 0.1).all()
    assert (leads.grid - leads.keyframes <= 0.5 + 1e-9).all()
    assert leads.grid.max() < 0.5


def test_measured_trajectory_is_the_dataroots_annotation_within_its_noise(tmp_path) -> None:
    """The measure reads the annotations without their noise: the dataroot's boxes are those
    positions plus noise of the configured size, nothing else."""
    world = SynthConfig(scenes=2, scene_duration_s=8.0, image_width=64, image_height=36,
                        pedestrians_per_scene=6, smoothing_s=2.0)
    root = generate(tmp_path / "root", world, progress=False)
    table = json.loads((root / world.version / "sample_annotation.json").read_text())
    annotated = {r["token"]: np.array(r["translation"][:2]) for r in table}
    from benchmark.data.synthetic.annotations import annotate
    from benchmark.data.synthetic.tables import make_token

    clean = world.with_options(position_noise_m=0.0)
    errors = []
    for index, (name, _) in enumerate(scene_names(world.scenes, world.seed)):
        motion = scene_motion(clean, index, name)
        ego = motion.ego.at(motion.sample_t)[0]
        for ped in motion.peds:
            track = annotate(ped, motion.sample_t, ego, clean, np.random.default_rng(0))
            for j in np.flatnonzero(track.mask):
                token = make_token(world.seed, name, "sample_annotation", ped.index, int(j))
                errors.append(annotated[token] - track.centre[j])
    errors = np.concatenate(errors)
    assert len(errors) == 2 * len(table)
    assert abs(errors.std() - world.position_noise_m) < 0.2 * world.position_noise_m
    assert np.abs(errors).max() < 5 * world.position_noise_m


# --- the plan: one clear error before any work ------------------------------------------------


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--smoothing", "0,5.5"], "--smoothing level 5.5 s is outside [0, 5] s"),
        (["--smoothing", "-1"], "outside [0, 5]"),
        (["--smoothing", "0,fast"], "comma-separated seconds"),
        (["--smoothing", "1,1"], "names a level twice"),
        (["--anchors", "all,keyfram"], "unknown anchor 'keyfram'; did you mean 'keyframe'?"),
        (["--predictors", "dipa,app_pos"], "did you mean 'app_pose'?"),
        (["--predictors", "app_pose,cv"], "must include 'dipa'"),
        (["--seeds", "0"], "--seeds must be a whole number >= 1"),
        (["--dataroot", "x", "--version", "v1.0-mini", "--smoothing", "1"],
         "--smoothing applies to the synthetic world only"),
    ],
    ids=["smoothing-high", "smoothing-negative", "smoothing-text", "smoothing-twice",
         "anchor", "predictor", "no-baseline", "seeds", "smoothing-on-real"],
)
def test_bad_options_are_one_sentence_before_any_work(tmp_path, capsys, args, message) -> None:
    out = tmp_path / "exp"
    assert main(["experiment", "leak", "--out", str(out), *args]) == 1
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


def test_an_out_holding_another_experiment_is_refused(tmp_path, capsys) -> None:
    out = tmp_path / "exp"
    first = make_plan(out, smoothing="0,1", scenes=3)
    from benchmark.experiments.leak_plan import claim

    claim(first)
    (out / "datasets").mkdir()
    before = sorted(out.rglob("*"))
    assert main(["experiment", "leak", "--out", str(out), "--smoothing", "0,2",
                 "--scenes", "3"]) == 1
    err = capsys.readouterr().err
    assert "holds another experiment's variants (it differs in smoothing_s)" in err
    assert sorted(out.rglob("*")) == before
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    assert main(["experiment", "leak", "--out", str(tmp_path / "other")]) == 1
    assert "is not an experiment folder" in capsys.readouterr().err


# --- the experiment end to end ----------------------------------------------------------------


def _plan(out: Path, **options):
    defaults = {"smoothing": "0,3", "scenes": 3, "epochs": 2, **WORLD}
    return make_plan(out, **{**defaults, **options})


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    """A tiny experiment run in this process: 2 smoothing levels x 2 anchors."""
    plan = _plan(tmp_path_factory.mktemp("leak") / "exp")
    leak.run(plan, workers=1, progress=False)
    return plan


@pytest.mark.integration
def test_every_variant_is_an_ordinary_dataset_with_ordinary_records(experiment) -> None:
    fingerprints = set()
    for variant in experiment.variants:
        dataset = open_dataset(experiment.dataset_path(variant))
        assert dataset.name == variant.name
        assert dataset.manifest["builder"]["anchor"] == variant.anchor
        assert dataset.manifest["source"]["synthetic_config"]["smoothing_s"] == \
            variant.smoothing_s
        assert "initiation" in dataset.evaluation_sets
        assert dataset.verify(progress=False) == []
        fingerprints.add(dataset.fingerprint)
        for predictor in experiment.predictors:
            path = experiment.results_dir(0) / variant.name / f"{predictor}.json"
            record = read_record(path)
            assert record.dataset.fingerprint == dataset.fingerprint
            assert record.predictor.config["epochs"] == 2
    assert len(fingerprints) == len(experiment.variants) == 4


@pytest.mark.integration
def test_compare_and_leaderboard_read_the_experiments_records(experiment, capsys,
                                                              tmp_path) -> None:
    variant = experiment.variants[0]
    results = str(experiment.results_dir(0))
    assert main(["compare", "--dataset", str(experiment.dataset_path(variant)), "--results",
                 results, "--predictor", "app_pose", "--predictor", "dipa", "--subset",
                 "initiation", "--metric", "predRMS", "--horizon", "3", "--json"]) == 0
    (cli,) = json.loads(capsys.readouterr().out)
    answer = json.loads((experiment.out / "answer.json").read_text())
    row = next(r for r in answer if r["dataset"] == variant.name and r["set"] == "initiation")
    assert row["differences"]["predRMS/3.0"]["difference"] == pytest.approx(cli["difference"])
    assert row["differences"]["predRMS/3.0"]["ci95"] == pytest.approx(cli["ci95"])
    assert main(["leaderboard", "--results", results, "--out", str(tmp_path / "lb"),
                 "--no-figures"]) == 0
    board = (tmp_path / "lb" / "LEADERBOARD.md").read_text()
    assert all(v.name in board for v in experiment.variants)


@pytest.mark.integration
def test_the_answer_is_a_table_and_a_figure_with_the_leak(experiment) -> None:
    md = (experiment.out / "LEAK.md").read_text()
    tex = (experiment.out / "leak.tex").read_text()
    assert (experiment.out / "leak.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = [line for line in md.splitlines() if line.startswith("| app_pose − dipa")]
    assert len(lines) == 2 * 2 * 2  # sets x anchors x smoothing levels
    assert "| initiation | keyframe | 0 | 0.00 [0.00] |" in md  # no smoothing: no leak
    leaks = json.loads((experiment.out / "leak.json").read_text())
    assert leaks["s3"]["grid"]["median_s"] > 0.2
    assert "predRMS 3 s" in md and "NLL 1 s" in md
    assert tex.count(r"\\") == len(lines) + 1 and r"\toprule" in tex


@pytest.mark.integration
def test_a_rerun_resumes_and_overwrites_nothing_finished(experiment) -> None:
    records = sorted(experiment.out.glob("results/*/*/*.json"))
    stamps = {p: p.stat().st_mtime_ns for p in records}
    manifests = {p: p.stat().st_mtime_ns for p in experiment.out.glob("datasets/*/manifest.json")}
    victim = records[0]
    victim.unlink()  # an interrupted run: this one never finished
    done = []
    leak.run(experiment, workers=1, progress=False,
             run_task=lambda task: done.append(task.variant.name) or leak.run_variant(task))
    assert len(done) == 4 and victim.is_file()
    assert all(p.stat().st_mtime_ns == stamps[p] for p in records if p != victim)
    assert all(p.stat().st_mtime_ns == t for p, t in manifests.items())
    timings = json.loads((experiment.out / "timings.json").read_text())
    assert {"render_s", "wall_s/run-1", "wall_s/run-2"} <= set(timings)
    assert any(k.startswith("build_s/") for k in timings)


# --- scale-out: process pool and Dask give the same records -----------------------------------


def _evaluations(plan) -> dict[str, dict]:
    out = {}
    for path in sorted(plan.out.glob("results/*/*/*.json")):
        record = read_record(path)
        out[str(path.relative_to(plan.out))] = (record.evaluations,
                                                record.predictor.checkpoint_sha256,
                                                record.dataset.fingerprint)
    return out


@pytest.mark.integration
def test_process_pool_and_dask_give_the_records_of_a_local_run(tmp_path, monkeypatch) -> None:
    pytest.importorskip("distributed", reason="the Dask path needs pedbench[dask] "
                        "(pip install 'pedbench[dask]')")
    runs = {}
    for label, scheduler in (("pool", None), ("dask", "local")):
        monkeypatch.setenv("PEDBENCH_HOME", str(tmp_path / f"home-{label}"))  # no shared
        plan = _plan(tmp_path / label, anchors="keyframe")  # checkpoints
        leak.run(plan, workers=2, scheduler=scheduler, progress=False)
        runs[label] = _evaluations(plan)
    assert len(runs["pool"]) == 4
    assert runs["pool"] == runs["dask"]


def test_a_missing_dask_is_one_sentence_before_any_work(tmp_path, monkeypatch) -> None:
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "distributed" else real(name, *a))
    plan = _plan(tmp_path / "exp")
    with pytest.raises(PedbenchError, match=r"needs Dask.*pedbench\[dask\]"):
        leak.run(plan, scheduler="tcp://127.0.0.1:1", progress=False)
    assert not plan.out.exists()



def test_a_scheduler_that_is_not_dask_is_one_sentence_before_any_work(tmp_path, capsys,
                                                                      monkeypatch) -> None:
    pytest.importorskip("distributed", reason="the Dask path needs pedbench[dask]")
    from benchmark import scaleout

    monkeypatch.setenv(scaleout.TIMEOUT_ENV, "1")
    out = tmp_path / "exp"
    with not_a_dask_scheduler("http") as address:
        code = main(["--no-progress", "experiment", "leak", "--out", str(out), "--scenes", "1",
                     "--scheduler", address])
    err = capsys.readouterr().err
    assert code == 1 and err == (f"pedbench: error: no Dask scheduler answered at --scheduler "
                                 f"{address} within 1 s; start one (dask scheduler), check "
                                 "the address and port, or raise "
                                 "PEDBENCH_SCHEDULER_TIMEOUT_S\n"), err
    assert not out.exists()  # nothing rendered


# --- a real nuScenes dataroot: the anchor axis only -------------------------------------------


@pytest.mark.integration
def test_a_real_dataroot_runs_the_anchor_axis(tmp_path, capsys) -> None:
    world = SynthConfig(scenes=3, **WORLD)
    root = generate(tmp_path / "root", world, progress=False)
    for extra in ("synthetic_config.json", "pedbench_behaviour.json", "pedbench_joints.parquet"):
        (root / world.version / extra).unlink()  # what real nuScenes lacks
    out = tmp_path / "exp"
    assert main(["experiment", "leak", "--dataroot", str(root), "--version", world.version,
                 "--predictors", "dipa,cv", "--epochs", "2", "--out", str(out), "--workers",
                 "1", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert sorted(p.name for p in (out / "datasets").iterdir()) == [
        "leak-nuscenes-all", "leak-nuscenes-keyframe"]
    assert not (out / "leak.json").exists() and not (out / "dataroots").exists()
    rows = [line for line in printed.splitlines() if line.startswith("| cv − dipa")]
    assert len(rows) == 2  # motion_changes x 2 anchors: no initiation set without truth
    assert all("| motion_changes |" in r and "| as annotated | — |" in r for r in rows)
    assert str(out / "leak.png") in printed
    shutil.rmtree(root)


# --- seeds: the spread over training seeds beside the bootstrap interval ----------------------


@pytest.mark.integration
def test_with_several_seeds_a_cell_shows_their_range_and_the_figure_draws_it(tmp_path) -> None:
    from benchmark.experiments.answer import Cell, Row, markdown, matrix
    from benchmark.experiments.figure import answer_figure
    from benchmark.experiments.leak_plan import Variant

    cells = {(m, h): Cell(-0.1, (-0.15, -0.05), (-0.2, 0.01), 120)
             for m in ("predRMS", "NLL") for h in ("1.0", "2.0", "3.0")}
    rows = [Row("app_pose", subset, Variant(level, anchor), {"median_s": level / 10,
                                                            "p90_s": level / 5}, cells)
            for subset in ("initiation", "motion_changes") for anchor in ("all", "keyframe")
            for level in (0.0, 3.0)]
    header, body = matrix(rows, ("1.0", "2.0", "3.0"))
    text = markdown(header, body)
    assert "−0.100 [−0.150, −0.050] seeds −0.200…+0.010" in text
    assert "−0.10 [−0.15, −0.05] seeds −0.20…+0.01" in text  # NLL: its own decimals
    assert "| app_pose − dipa | initiation | all | 3 | 0.30 [0.60] | 120 |" in text
    png = answer_figure(rows, ("1.0", "2.0", "3.0"), tmp_path / "leak.png")
    assert png.read_bytes()[:4] == b"\x89PNG"

"""Paired comparisons of run groups from stored per-instance values: seeds, pedestrians,
Holm-adjusted verdicts, and records that do not form a group or were edited."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from benchmark import bootstrap, compare, estimates
from benchmark.errors import ResultError
from benchmark.results import InstanceTable, PredictorEntry, record_path, stored, write_record
from tests.records import STORED_REL, make_record, typed

N = 60
HORIZONS = ("1.0", "2.0", "3.0")


def _store(tmp_path, name, values, *, unimodal, fingerprint="f" * 64, ids=None,
           extra: dict[str, slice] | None = None, seed=0, pedestrians=None, config=None,
           requires=None):
    """A record whose numbers are what its per-instance ``values`` give: Full holds every
    instance, Motion changes the first 10, ``extra`` further sets (name -> slice); every
    instance is its own pedestrian unless ``pedestrians`` says otherwise."""
    ids = np.arange(N, dtype=np.int64) if ids is None else ids
    names = ("RMS", "ADE", "FDE") if unimodal else ("predRMS", "minADE", "minFDE", "expRMS")
    sets = {"full": None, "motion_changes": np.arange(10),
            **{s: np.arange(N)[rows] for s, rows in (extra or {}).items()}}
    people = ids if pedestrians is None else pedestrians
    table = InstanceTable(ids, np.asarray(people, np.int64),
                          {m: {h: stored(values) for h in HORIZONS}
                           for m in names}, sets)
    record = typed(make_record(name, {m: [1.0, 1.0, 1.0] for m in names},
                               fingerprint=fingerprint,
                               extra_sets={s: (1, {m: [1.0] * 3 for m in names})
                                           for s in extra or {}}))
    entry = replace(record.predictor, config=config or {}, requires=requires,
                    checkpoint_sha256=None if unimodal and seed == 0 and not requires
                    else "c" * 64)
    record = replace(record, predictor=entry, seed=seed, evaluations={
        s: estimates.evaluation(table.of_set(s), "3.0") for s in sets})
    path = record_path(tmp_path, "synthetic", name, seed)
    write_record(path, record, table)
    return path


def _groups(tmp_path, *names):
    return [compare.load_group(tmp_path, "synthetic", n) for n in names]


def test_unimodal_stand_ins_and_the_note(tmp_path):
    rng = np.random.default_rng(0)
    base = rng.random(N)
    _store(tmp_path, "cv", base + 0.5, unimodal=True)
    _store(tmp_path, "dipa", base, unimodal=False)
    a, b = _groups(tmp_path, "dipa", "cv")
    diffs = compare.compare(a, b, subsets=["full"])
    assert {d.metric for d in diffs} == {"predRMS", "minADE", "minFDE", "expRMS"}
    ade = next(d for d in diffs if d.metric == "minADE" and d.horizon == "3.0")
    assert (ade.metric_a, ade.metric_b) == ("minADE", "ADE")
    assert ade.difference == pytest.approx(-0.5, rel=4 * STORED_REL)
    assert ade.ci95 == pytest.approx((-0.5, -0.5), rel=4 * STORED_REL)
    note = compare.stand_in_note(diffs, "dipa", "cv")
    assert "cv's RMS stands for predRMS" in note and "cv's ADE stands for minADE" in note


def test_only_common_instances_are_paired(tmp_path):
    _store(tmp_path, "a", np.ones(N), unimodal=True)
    _store(tmp_path, "b", np.zeros(N), unimodal=True, ids=np.arange(N, dtype=np.int64) + 40)
    a, b = _groups(tmp_path, "a", "b")
    assert {d.n for d in compare.compare(a, b, subsets=["full"])} == {20}


def test_records_of_different_dataset_builds_are_not_compared(tmp_path):
    _store(tmp_path, "a", np.ones(N), unimodal=True)
    _store(tmp_path, "b", np.ones(N), unimodal=True, fingerprint="0" * 64)
    a, b = _groups(tmp_path, "a", "b")
    with pytest.raises(ResultError, match="different builds"):
        compare.compare(a, b)


def test_missing_record_and_unknown_metric_are_clear(tmp_path):
    with pytest.raises(ResultError, match="pedbench run --predictor nope"):
        compare.load_group(tmp_path, "synthetic", "nope")
    _store(tmp_path, "a", np.ones(N), unimodal=True)
    (a,) = _groups(tmp_path, "a")
    with pytest.raises(ResultError, match="unknown metric 'minAD'"):
        compare.compare(a, a, metric_names=["minAD"])
    with pytest.raises(ResultError, match="no NLL"):
        compare.compare(a, a, metric_names=["NLL"])


def test_a_further_set_is_compared_on_its_own_instances(tmp_path):
    values = np.arange(N, dtype=float)
    _store(tmp_path, "a", values + 1.0, unimodal=True, extra={"initiation": slice(20, 30)})
    _store(tmp_path, "b", values, unimodal=True, extra={"initiation": slice(20, 30)})
    a, b = _groups(tmp_path, "a", "b")
    diffs = compare.compare(a, b, subsets=["initiation"], metric_names=["ADE"],
                            horizons=[3.0])
    assert [(d.n, d.value_b, d.difference) for d in diffs] == [(10, pytest.approx(24.5),
                                                                pytest.approx(1.0))]


def test_an_unknown_or_empty_set_is_one_sentence(tmp_path):
    _store(tmp_path, "a", np.ones(N), unimodal=True, extra={"initiation": slice(0, 5),
                                                            "late_start": slice(0, 0)})
    _store(tmp_path, "b", np.ones(N), unimodal=True)
    a, b = _groups(tmp_path, "a", "b")
    with pytest.raises(ResultError, match="did you mean 'initiation'.*full, motion_changes, "
                                          "initiation, late_start$"):
        compare.compare(a, a, subsets=["initiaton"])
    with pytest.raises(ResultError, match="'b'.*no evaluation set 'initiation'; it has full, "
                                          "motion_changes$"):
        compare.compare(a, b, subsets=["initiation"])
    with pytest.raises(ResultError, match="'late_start' of dataset 'synthetic' is empty"):
        compare.compare(a, a, subsets=["late_start"])
    assert {d.subset for d in compare.compare(a, a)} == {"full", "motion_changes",
                                                         "initiation"}


@pytest.mark.parametrize(("people", "shift", "outcome"), [
    (N, -0.5, "a"),
    (N, 0.5, "b"),
    (N, 0.0, "none"),
    (bootstrap.MIN_PEDESTRIANS, -0.5, "a"),
    (bootstrap.MIN_PEDESTRIANS - 1, -0.5, "no verdict"),
])
def test_verdicts_need_twenty_pedestrians(tmp_path, people, shift, outcome):
    rng = np.random.default_rng(1)
    base = rng.random(N) + 1.0
    noise = rng.normal(0.0, 0.3, N) if shift == 0.0 else rng.normal(0.0, 0.01, N)
    pedestrians = np.arange(N) % people
    _store(tmp_path, "a", base + shift + noise, unimodal=True, pedestrians=pedestrians)
    _store(tmp_path, "b", base, unimodal=True, pedestrians=pedestrians)
    a, b = _groups(tmp_path, "a", "b")
    (d,) = compare.compare(a, b, subsets=["full"], metric_names=["ADE"], horizons=[3.0])
    assert d.outcome == outcome and d.pedestrians == people


def test_resampling_pedestrians_widens_the_interval_of_correlated_windows(tmp_path):
    """Six windows of one pedestrian share its error: resampled by pedestrian the interval
    is about sqrt(6) times as wide as the one over independent instances."""
    rng = np.random.default_rng(2)
    person = np.repeat(rng.normal(0.0, 1.0, N // 6), 6)
    pedestrians = np.repeat(np.arange(N // 6), 6)
    _store(tmp_path, "a", np.abs(1.0 + person + rng.normal(0, 0.05, N)), unimodal=True,
           pedestrians=pedestrians)
    _store(tmp_path, "b", np.ones(N), unimodal=True, pedestrians=pedestrians)
    a, b = _groups(tmp_path, "a", "b")
    cells = {"metric_names": ["ADE"], "horizons": [3.0], "subsets": ["full"]}
    (by_person,) = compare.compare(a, b, **cells)
    (by_instance,) = compare.compare(a, b, resample="instances", **cells)
    width = [d.ci95[1] - d.ci95[0] for d in (by_person, by_instance)]
    assert 1.8 < width[0] / width[1] < 3.5
    assert by_person.pedestrians == 10 and by_instance.pedestrians == 10


def test_seeds_form_a_run_group_and_paired_seeds_cancel_a_shared_offset(tmp_path):
    """Seed k of a predictor that requires another is drawn together with seed k of it, so
    an offset both share at each seed cancels; without the declaration it widens."""
    rng = np.random.default_rng(3)
    base = rng.random(N)
    for seed, offset in enumerate((0.0, 1.0, 2.0)):
        _store(tmp_path, "dipa", base + offset, unimodal=False, seed=seed)
        _store(tmp_path, "app_net", base + offset - 0.1, unimodal=False, seed=seed,
               requires=("dipa",))
        _store(tmp_path, "other", base + offset - 0.1, unimodal=False, seed=seed)
    dipa, app_net, other = _groups(tmp_path, "dipa", "app_net", "other")
    assert dipa.seeds == (0, 1, 2)
    cells = {"metric_names": ["minADE"], "horizons": [3.0], "subsets": ["full"]}
    (paired,) = compare.compare(app_net, dipa, **cells)
    (unpaired,) = compare.compare(other, dipa, **cells)
    assert paired.seeds == (3, 3) and paired.difference == pytest.approx(-0.1, abs=4 * STORED_REL)
    assert paired.ci95[1] - paired.ci95[0] < 0.01 < unpaired.ci95[1] - unpaired.ci95[0]
    assert compare.seed_note(app_net, dipa) is None


def test_a_corrupt_seed_or_seeds_of_two_settings_are_named(tmp_path):
    base = np.random.default_rng(4).random(N)
    for seed in (0, 1):
        _store(tmp_path, "dipa", base, unimodal=False, seed=seed)
    path = _store(tmp_path, "dipa", base, unimodal=False, seed=2, config={"epochs": 3})
    with pytest.raises(ResultError, match="seed 2 of 'dipa' has another config than seed 0"):
        compare.load_group(tmp_path, "synthetic", "dipa")
    path.write_text("{")
    with pytest.raises(ResultError, match=r"seed 2 of 'dipa': .*dipa@seed-2.json: not valid"):
        compare.load_group(tmp_path, "synthetic", "dipa")


def test_two_files_never_count_as_one_seed(tmp_path):
    """A copy of seed 0's record as dipa@seed-0.json (or of seed 1's as dipa@seed-01.json) is
    refused naming both files; alone, such a file is refused naming the proper name."""
    import shutil

    base = np.random.default_rng(5).random(N)
    first = _store(tmp_path, "dipa", base, unimodal=False)
    stray = shutil.copy(first, first.with_name("dipa@seed-0.json"))
    for load in (lambda: compare.load_group(tmp_path, "synthetic", "dipa"),
                 lambda: compare.load_groups(tmp_path)):
        with pytest.raises(ResultError) as caught:
            load()
        assert str(caught.value) == (f"{stray} and {first} both stand for seed 0 of 'dipa'; "
                                     "remove dipa@seed-0.json")
    first.unlink()
    with pytest.raises(ResultError, match=r"dipa@seed-0.json: stands for seed 0 of 'dipa', "
                                          r"whose record is named dipa.json; rename it"):
        compare.load_group(tmp_path, "synthetic", "dipa")


def test_a_record_edited_by_hand_is_refused_naming_field_and_values(tmp_path):
    """Every number a reader publishes is recomputed: a summary that is not what the
    per-instance values give is refused, naming the record, the field and both values."""
    path = _store(tmp_path, "cv", np.full(N, 0.5), unimodal=True)
    data = json.loads(path.read_text())
    data["evaluations"]["full"]["metrics"]["ADE"]["3.0"] = 0.01
    path.write_text(json.dumps(data))
    with pytest.raises(ResultError, match=r"cv.json: evaluations.full.metrics.ADE.3.0 is 0.01, "
                                          r"but its per-instance values give 0.5"):
        compare.load_group(tmp_path, "synthetic", "cv")


def test_holm_adjusts_over_every_cell_printed(tmp_path):
    rng = np.random.default_rng(5)
    base = rng.random(N)
    _store(tmp_path, "a", base - 0.02 + rng.normal(0, 0.05, N), unimodal=True)
    _store(tmp_path, "b", base, unimodal=True)
    a, b = _groups(tmp_path, "a", "b")
    diffs = compare.compare(a, b)
    p = np.array([d.p for d in diffs])
    np.testing.assert_allclose([d.p_holm for d in diffs], bootstrap.holm(p))
    assert all(d.p_holm >= d.p for d in diffs)


def test_the_command_line_states_seeds_pedestrians_and_holm(tmp_path, capsys):
    from benchmark.cli import main

    pedestrians = np.arange(N) % 12  # 12 pedestrians: no verdict anywhere
    _store(tmp_path, "cv", np.ones(N), unimodal=True, pedestrians=pedestrians)
    _store(tmp_path, "da", np.full(N, 2.0), unimodal=True, pedestrians=pedestrians)
    assert main(["--no-progress", "compare", "--predictor", "cv", "--predictor", "da",
                 "--results", str(tmp_path), "--subset", "full"]) == 0
    out = capsys.readouterr().out
    assert "cv (1 seed) vs da (1 seed)" in out and "Holm-adjusted over the 9 cells" in out
    assert " better" not in out and out.count("no verdict: 12 pedestrians < 20") == 9
    assert main(["--no-progress", "compare", "--predictor", "cv", "--predictor", "da",
                 "--results", str(tmp_path), "--json", "--metric", "ADE",
                 "--horizon", "3.0"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert [(c["subset"], c["n"], c["pedestrians"], c["seeds"]) for c in payload] == [
        ("full", N, 12, [1, 1]), ("motion_changes", 10, 10, [1, 1])]


def test_a_new_record_is_compared_with_a_baseline_folder(tmp_path, capsys):
    from benchmark.cli import main

    mine, board = tmp_path / "mine", tmp_path / "board"
    _store(mine, "mine", np.full(N, 0.5), unimodal=True)
    _store(board, "cv", np.ones(N), unimodal=True)
    args = ["--no-progress", "compare", "--predictor", "mine", "--predictor", "cv",
            "--results", str(mine), "--baseline", str(board), "--subset", "full"]
    assert main(args) == 0
    assert capsys.readouterr().out.count("mine better") == 9  # 3 metrics x 3 horizons
    _store(board, "cv", np.ones(N), unimodal=True, fingerprint="0" * 64)
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "your 'mine' was scored on a build of 'synthetic' with fingerprint ffffffffffff, " \
           "the baseline's 'cv' on one with fingerprint 000000000000" in err


def test_a_predictor_against_its_own_baseline_names_the_sides_by_folder(tmp_path, capsys):
    """``--predictor cv --predictor cv --baseline BOARD``: a retraining against the committed
    group; "cv better" would not say which side, so the sides are named by folder."""
    from benchmark.cli import main

    mine, board = tmp_path / "mine", tmp_path / "board"
    _store(mine, "cv", np.full(N, 0.5), unimodal=True)
    _store(board, "cv", np.ones(N), unimodal=True)
    assert main(["--no-progress", "compare", "--predictor", "cv", "--predictor", "cv",
                 "--results", str(mine), "--baseline", str(board), "--subset", "full"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("cv (results) (1 seed) vs cv (baseline) (1 seed)")
    assert out.count("cv (results) better") == 9 and "cv (baseline) better" not in out


def test_predictor_entries_carry_their_requirements():
    entry = PredictorEntry("app_net", "pedbench", "0.1.0", {}, "c" * 64, ("positions",), 5,
                           ("dipa",))
    assert PredictorEntry.from_json(entry.to_json()) == entry

"""Paired comparisons from stored per-instance values."""

from __future__ import annotations

import numpy as np
import pytest

from benchmark import compare
from benchmark.errors import ResultError
from benchmark.results import record_path, write_record
from tests.records import make_record

N = 50


def _store(tmp_path, name, values, *, unimodal, fingerprint="f" * 64, ids=None,
           extra: dict[str, slice] | None = None):
    """A record with per-instance ``values`` on Full, the first 10 on Motion changes, and
    ``extra`` further sets: name -> the slice of the instances they hold."""
    ids = np.arange(N, dtype=np.int64) if ids is None else ids
    names = ("RMS", "ADE", "FDE") if unimodal else ("predRMS", "minADE", "minFDE", "expRMS")
    extra = extra or {}
    extra_sets = {s: (len(ids[rows]), {m: [1.0 if len(ids[rows]) else None] * 3 for m in names})
                  for s, rows in extra.items()}
    record = make_record(name, {m: [1.0, 1.0, 1.0] for m in names}, fingerprint=fingerprint,
                         extra_sets=extra_sets)
    per = {f"{m}/{h}": values for m in names for h in ("1.0", "2.0", "3.0")}
    sets = {"full": slice(None), "motion_changes": slice(0, 10), **extra}
    write_record(record_path(tmp_path, "synthetic", name), record,
                 {s: {"instance_id": ids[rows], **{k: v[rows] for k, v in per.items()}}
                  for s, rows in sets.items()})


def test_unimodal_stand_ins_and_the_note(tmp_path):
    rng = np.random.default_rng(0)
    base = rng.random(N)
    _store(tmp_path, "cv", base + 0.5, unimodal=True)
    _store(tmp_path, "dipa", base, unimodal=False)
    a = compare.load_side(tmp_path, "synthetic", "dipa", "full")
    b = compare.load_side(tmp_path, "synthetic", "cv", "full")
    diffs = compare.compare(a, b)
    assert {d.metric for d in diffs} == {"predRMS", "minADE", "minFDE", "expRMS"}
    ade = next(d for d in diffs if d.metric == "minADE" and d.horizon == "3.0")
    assert (ade.metric_a, ade.metric_b) == ("minADE", "ADE")
    assert ade.difference == pytest.approx(-0.5) and ade.ci95 == pytest.approx((-0.5, -0.5))
    note = compare.stand_in_note(diffs, "dipa", "cv")
    assert "cv's RMS stands for predRMS" in note and "cv's ADE stands for minADE" in note


def test_only_common_instances_are_paired(tmp_path):
    _store(tmp_path, "a", np.ones(N), unimodal=True)
    _store(tmp_path, "b", np.zeros(N), unimodal=True, ids=np.arange(N, dtype=np.int64) + 40)
    a, b = (compare.load_side(tmp_path, "synthetic", p, "full") for p in "ab")
    assert {d.n for d in compare.compare(a, b)} == {10}


def test_records_of_different_dataset_builds_are_not_compared(tmp_path):
    _store(tmp_path, "a", np.ones(N), unimodal=True)
    _store(tmp_path, "b", np.ones(N), unimodal=True, fingerprint="0" * 64)
    a, b = (compare.load_side(tmp_path, "synthetic", p, "full") for p in "ab")
    with pytest.raises(ResultError, match="different builds"):
        compare.compare(a, b)


def test_missing_record_and_unknown_metric_are_clear(tmp_path):
    with pytest.raises(ResultError, match="pedbench run --predictor nope"):
        compare.load_side(tmp_path, "synthetic", "nope", "full")
    _store(tmp_path, "a", np.ones(N), unimodal=True)
    a = compare.load_side(tmp_path, "synthetic", "a", "full")
    with pytest.raises(ResultError, match="unknown metric 'minAD'"):
        compare.compare(a, a, metric_names=["minAD"])
    with pytest.raises(ResultError, match="no NLL"):
        compare.compare(a, a, metric_names=["NLL"])


def test_a_further_set_is_compared_on_its_own_instances(tmp_path):
    values = np.arange(N, dtype=float)
    _store(tmp_path, "a", values + 1.0, unimodal=True, extra={"initiation": slice(20, 30)})
    _store(tmp_path, "b", values, unimodal=True, extra={"initiation": slice(20, 30)})
    a, b = (compare.load_side(tmp_path, "synthetic", p, "initiation") for p in "ab")
    diffs = compare.compare(a, b, metric_names=["ADE"], horizons=[3.0])
    assert [(d.n, d.value_b, d.difference) for d in diffs] == [(10, pytest.approx(24.5),
                                                                pytest.approx(1.0))]


def test_an_unknown_set_lists_the_sets_the_record_has(tmp_path):
    _store(tmp_path, "a", np.ones(N), unimodal=True, extra={"initiation": slice(0, 5)})
    _store(tmp_path, "b", np.ones(N), unimodal=True)
    with pytest.raises(ResultError, match="did you mean 'initiation'.*full, motion_changes, "
                                          "initiation$"):
        compare.load_side(tmp_path, "synthetic", "a", "initiaton")
    with pytest.raises(ResultError, match="'b'.*no evaluation set 'initiation'; it has full, "
                                          "motion_changes$"):
        compare.load_side(tmp_path, "synthetic", "b", "initiation")


def test_an_empty_set_is_said_to_be_empty(tmp_path):
    _store(tmp_path, "a", np.ones(N), unimodal=True, extra={"late_start": slice(0, 0)})
    with pytest.raises(ResultError, match=r"^evaluation set 'late_start' of dataset "
                                          r"'synthetic' is empty \(n = 0\)"):
        compare.load_side(tmp_path, "synthetic", "a", "late_start")

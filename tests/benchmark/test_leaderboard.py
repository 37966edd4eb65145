"""Leaderboard: one value matrix, two renderers, compared exactly against golden files.

Regenerate the golden files after an intended change with
``PEDBENCH_UPDATE_GOLDEN=1 pytest tests/benchmark/test_leaderboard.py`` and review the diff.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from benchmark import leaderboard
from benchmark.errors import ResultError
from tests.records import STORED_REL, calibration_block, groups_of, make_record, typed

GOLDEN = Path(__file__).resolve().parents[1] / "golden"


def render(records: list, **kwargs) -> tuple[str, str]:
    """The leaderboard of hand-made records, each a run group of one seed whose per-instance
    values give exactly its numbers (:func:`tests.records.table_of`)."""
    return leaderboard.render(groups_of(records), **kwargs)


def paper_like_records() -> list:
    """The shape of the paper's Table I and the field's two metrics: two unimodal and three
    multimodal predictors, one of them with K = 6, with a tie at the printed precision (dipa
    and app_net at predRMS 1 s)."""
    records = [
        make_record("cv", {"RMS": [0.20, 0.49, 0.84], "ADE": [0.1, 0.2, 0.3],
                           "FDE": [0.2, 0.4, 0.6]}),
        make_record("da", {"RMS": [0.25, 0.59, 0.98], "ADE": [0.1, 0.3, 0.4],
                           "FDE": [0.3, 0.5, 0.7]}),
    ]
    multimodal = {
        "dipa": ([0.181, 0.42, 0.73], [0.03, 0.08, 0.13], [-1.78, -0.43, 0.58]),
        "app_net": ([0.179, 0.44, 0.75], [0.04, 0.08, 0.14], [-1.75, -0.38, 0.64]),
        "app_pose": ([0.19, 0.47, 0.80], [0.05, 0.12, 0.20], [-1.15, 4.96, None]),
    }
    for name, (pred, ade, nll) in multimodal.items():
        records.append(make_record(name, {
            "predRMS": pred, "minADE": ade, "minFDE": [2 * v for v in ade],
            "expRMS": [v + 0.02 for v in pred], "NLL": nll,
            "brier-minFDE": [2 * v + 0.3 for v in ade], "MR": [0.0, 0.0125, 0.05 + ade[2]],
        }, modes=6 if name == "app_pose" else None))
    return [(Path(f"/records/synthetic/{r['predictor']['name']}.json"), typed(r))
            for r in records]


def eth_ucy_records() -> list:
    out = []
    for i, scene in enumerate(("eth", "hotel", "univ", "zara1", "zara2")):
        name = f"eth-ucy-{scene}"
        horizons = ("1.6", "3.2", "4.8")
        cv = make_record("cv", {"RMS": [0.5, 1.0, 1.5 + i / 10], "ADE": [0.2, 0.4, 0.5 + i / 10],
                                "FDE": [0.4, 0.8, 1.1 + i / 10]}, dataset=name,
                         horizons=horizons, fingerprint=f"{i}" * 64)
        out.append((Path(f"/records/{name}/cv.json"), typed(cv)))
        if scene != "zara2":  # an incomplete predictor gets no average
            dipa = make_record("dipa", {"predRMS": [0.4, 0.9, 1.4], "predADE": [0.2, 0.4, 0.6],
                                        "predFDE": [0.4, 0.8, 1.2], "minADE": [0.1, 0.2, 0.3],
                                        "minFDE": [0.2, 0.4, 0.6], "expRMS": [0.5, 1.0, 1.5],
                                        "NLL": [0.1, 0.2, 0.3]}, dataset=name,
                               horizons=horizons, fingerprint=f"{i}" * 64)
            out.append((Path(f"/records/{name}/dipa.json"), typed(dipa)))
    return out


def _bins(ece: float, spread: float) -> dict:
    """A reliability table with pairs in bins 0, 2, 5 and 9, none elsewhere."""
    count = [30, 0, 10, 0, 0, 8, 0, 0, 0, 2]
    confidence = [0.02, None, 0.22, None, None, 0.55, None, None, None, 0.93]
    accuracy = [None if c is None else min(1.0, c + spread) for c in confidence]
    return calibration_block(ece, count, confidence, accuracy)


def three_set_records() -> list:
    """The records of a dataset built from the synthetic world: Full, Motion changes and
    Initiation, with the mode-weight calibration of the multimodal predictors (dipa has none
    on Initiation, as a record that lacks one set's block)."""
    records = [make_record("cv", {"RMS": [0.20, 0.49, 0.84], "ADE": [0.1, 0.2, 0.3],
                                  "FDE": [0.2, 0.4, 0.6]},
                           extra_sets={"initiation": (113, {"RMS": [0.4, 1.1, 2.0],
                                                            "ADE": [0.2, 0.5, 0.9],
                                                            "FDE": [0.4, 1.0, 1.9]})})]
    for name, scale, ece in (("dipa", 1.0, 0.081), ("app_pose", 0.9, 0.0449)):
        full = {"predRMS": [0.18 * scale, 0.42 * scale, 0.73 * scale],
                "minADE": [0.03, 0.08, 0.13], "minFDE": [0.06, 0.16, 0.26],
                "expRMS": [0.2, 0.44, 0.75], "NLL": [-1.78, -0.43, 0.58]}
        initiation = {m: [2 * v * scale for v in vs] for m, vs in full.items()}
        calibration = {"full": _bins(ece, 0.05), "motion_changes": _bins(2 * ece, 0.1),
                       "initiation": None if name == "dipa" else _bins(ece / 2, 0.02)}
        records.append(make_record(name, full, extra_sets={"initiation": (113, initiation)},
                                   calibration=calibration))
    return [(Path(f"/records/synthetic/{r['predictor']['name']}.json"), typed(r))
            for r in records]


def _check_golden(name: str, text: str) -> None:
    path = GOLDEN / name
    if os.environ.get("PEDBENCH_UPDATE_GOLDEN"):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    assert path.read_text(encoding="utf-8") == text


def test_markdown_and_latex_match_golden_files():
    md, tex = render(paper_like_records() + eth_ucy_records())
    _check_golden("LEADERBOARD.md", md)
    _check_golden("leaderboard.tex", tex)


def test_three_evaluation_sets_and_calibration_match_golden_files():
    md, tex = render(three_set_records())
    _check_golden("LEADERBOARD-three-sets.md", md)
    _check_golden("leaderboard-three-sets.tex", tex)


def test_columns_follow_the_sets_and_ece_fills_the_last_horizon():
    table = leaderboard.dataset_table(groups_of(three_set_records())["synthetic"])
    assert table.sets == ("full", "motion_changes", "initiation")
    assert table.counts == {"full": 100, "motion_changes": 20, "initiation": 113}
    ece = table.blocks[-1]
    assert ece.metric == "ECE" and ece.horizon == "3.0"
    assert [r.predictor for r in ece.rows] == ["app_pose", "dipa"]  # cv is unimodal
    app_pose, dipa = (dict(zip(table.columns, r.values, strict=True)) for r in ece.rows)
    assert app_pose[("full", "3.0")] == 0.0449 and app_pose[("full", "1.0")] is None
    assert dipa[("initiation", "3.0")] is None
    # Records without per-instance mode weights give no ECE verdict, so nothing is bold.
    assert [r.best[2] for r in ece.rows] == [False, False]
    md = leaderboard.markdown([table])
    assert "| ECE | app_pose | 5 |  |  | 0.045 |" in md
    assert "ECE = Σ_b (n_b / N) |acc_b − conf_b|" in md


def test_an_empty_set_shows_dashes_and_n_zero():
    records = [(Path(f"/r/{name}.json"), typed(make_record(
        name, {"RMS": [0.2, 0.5, 0.8], "ADE": [0.1, 0.2, 0.3], "FDE": [0.2, 0.4, 0.6]},
        extra_sets={"late_start": (0, {m: [None] * 3 for m in ("RMS", "ADE", "FDE")})})))
        for name in ("cv", "da")]
    md, tex = render(records)
    assert "Late start: n = 0" in md and "Late start 3 s" in md
    # Equal values: no verdict, so nothing is bold.
    assert "| RMS | cv | 1 | 0.20 | 0.50 | 0.80 | 0.40 | 1.00 | 1.60 | — | — | — |" in md
    assert "{Late start (n = 0)}" in tex and "& -- & -- & --" in tex
    assert "ECE" not in md  # no multimodal predictor, no calibration block or note


@pytest.mark.parametrize(("name", "title"), [("full", "Full"),
                                             ("motion_changes", "Motion changes"),
                                             ("initiation", "Initiation"),
                                             ("late_start", "Late start")])
def test_set_titles(name, title):
    assert leaderboard.set_title(name) == title


def test_output_does_not_depend_on_record_order():
    records = paper_like_records() + eth_ucy_records()
    first = render(records)[:2]
    assert render(list(reversed(records)))[:2] == first


def test_blocks_follow_table_one_and_bold_only_what_a_verdict_supports():
    table = leaderboard.dataset_table(groups_of(paper_like_records())["synthetic"])
    assert [b.metric for b in table.blocks] == ["RMS", "predRMS", "minADE", "minFDE", "expRMS",
                                                "NLL", "brier-minFDE", "MR"]
    # The field's metrics are rows of multimodal predictors only, as minFDE is, each row
    # with its K.
    mr = table.blocks[-1]
    assert [(r.predictor, r.modes) for r in mr.rows] == [("app_net", 5), ("app_pose", 6),
                                                         ("dipa", 5)]
    assert [(r.predictor, r.modes) for r in table.blocks[0].rows] == [("cv", 1), ("da", 1)]
    pred = next(b for b in table.blocks if b.metric == "predRMS")
    # app_net's 0.179 beats dipa's 0.181 and app_pose's 0.19 on every pedestrian: bold. On
    # Motion changes (10 pedestrians) no verdict is given, so nothing there is bold.
    assert [(r.predictor, r.best[0], r.best[3]) for r in pred.rows] == [
        ("app_net", True, False), ("app_pose", False, False), ("dipa", False, False)]
    minade = next(b for b in table.blocks if b.metric == "minADE")
    # dipa and app_net tie at 0.08 at 2 s: no verdict between them, no bold
    assert [r.best[1] for r in minade.rows] == [False, False, False]
    nll = next(b for b in table.blocks if b.metric == "NLL")
    values = [r.values[2] for r in nll.rows]
    assert values[1] is None
    assert [values[0], values[2]] == pytest.approx([0.64, 0.58], rel=STORED_REL)


def test_every_row_states_its_k_and_mr_shows_its_own_decimals():
    md, tex = render(paper_like_records())
    assert "| Metric | Predictor | K | Full 1 s |" in md
    # MR is a fraction with MetricInfo's 3 decimals; app_net's 0.0125 at 2 s is not bold, as
    # it ties dipa's.
    assert "| MR | app_net | 5 | 0.000 | 0.013 | 0.190 |" in md
    assert "|  | app_pose | 6 | 0.000 | 0.013 | 0.250 |" in md
    assert "\\multicolumn{3}{c|}{Dataset}" in tex
    assert "& app\\_pose & 6 & " in tex


def test_a_best_value_that_does_not_beat_the_others_significantly_is_not_bold():
    """Two predictors whose per-instance values differ only by noise: the lower mean is not
    bold, because the paired verdict finds no difference."""
    rng = np.random.default_rng(0)
    (cv,) = groups_of(paper_like_records()[:1])["synthetic"]
    noisy = []
    for name, shift in (("a", 0.0), ("b", 0.001)):
        table = cv.tables[0]
        values = {m: {h: np.abs(v + shift + rng.normal(0, 0.2, v.shape)) for h, v in by_h.items()}
                  for m, by_h in table.values.items()}
        noisy.append(replace(cv, name=name, tables=(replace(table, values=values),)))
    rms = leaderboard.dataset_table(noisy).blocks[0]
    assert not any(any(r.best) for r in rms.rows)


def test_eth_ucy_table_averages_only_complete_predictors():
    table = leaderboard.eth_ucy_table(groups_of(eth_ucy_records()))
    assert table.horizon == "4.8"
    rows = {(row.predictor, row.forecast): row for row in table.rows}
    assert list(rows) == [("cv", "single"), ("dipa", "most probable"), ("dipa", "best of 5")]
    assert rows["cv", "single"].cells[-1] == pytest.approx((0.7, 1.3))
    assert rows["dipa", "best of 5"].cells[-1] == (None, None)
    # the most probable mode is scored by predADE / predFDE, the best of K by minADE / minFDE
    assert rows["dipa", "most probable"].cells[0] == pytest.approx((0.6, 1.2), rel=STORED_REL)
    assert rows["dipa", "best of 5"].cells[0] == pytest.approx((0.3, 0.6), rel=STORED_REL)
    assert rows["dipa", "most probable"].cells[4] == (None, None)  # no zara2 record


def test_eth_ucy_records_without_most_probable_metrics_show_dashes():
    """Records written before predADE / predFDE existed still render, with dashes."""
    old = []
    for path, record in eth_ucy_records():
        data = record.to_json()
        for block in data["evaluations"].values():
            for name in ("predADE", "predFDE"):
                block["metrics"].pop(name, None)
                block["ci95"].pop(name, None)
        old.append((path, typed(data)))
    table = leaderboard.eth_ucy_table(groups_of(old))
    row = next(r for r in table.rows if r.forecast == "most probable")
    assert row.cells[0] == (None, None)


def test_published_eth_ucy_rows_are_consistent_and_sourced():
    from benchmark.published import PUBLISHED_ETH_UCY

    learned = {row.model for row in PUBLISHED_ETH_UCY if row.model != "Linear"}
    assert len(learned) >= 2
    for row in PUBLISHED_ETH_UCY:
        assert set(row.values) <= {"eth", "hotel", "univ", "zara1", "zara2", "avg"}, row.model
        assert row.source and row.checked
        kinds = (("most likely", 1), (f"best of {row.modes}", row.modes))
        assert (row.forecast, row.modes) in kinds
        scenes = [row.values.get(s) for s in ("eth", "hotel", "univ", "zara1", "zara2")]
        if "avg" in row.values and None not in scenes:
            # a published average is the mean of the five scenes, to the printed precision
            for i in (0, 1):
                assert row.values["avg"][i] == pytest.approx(
                    sum(v[i] for v in scenes) / 5, abs=0.006), row.model
        for ade, fde in row.values.values():
            assert 0 < ade < fde, row.model


def test_eth_ucy_table_prints_published_rows_with_their_source():
    md, tex = render(eth_ucy_records())
    assert "| SGAN-1V-1 | most likely | 1 | 1.13 / 2.21 |" in md
    assert "| Trajectron++ | most likely | 1 | 0.71 / 1.66 | 0.22 / 0.46 | — / — |" in md
    assert "arXiv:1803.10892" in md and "not checked in the paper text" in md
    assert "SGAN-1V-1 (Gupta et al. 2018) & most likely & 1 & 1.13 / 2.21" in tex
def test_records_of_two_builds_of_one_dataset_are_refused():
    records = paper_like_records()
    path, stale = records[0]
    stale = replace(stale, dataset=replace(stale.dataset, fingerprint="0" * 64))
    with pytest.raises(ResultError, match="different builds"):
        render([(path, stale)] + records[1:])


def test_no_records_is_a_clear_error():
    with pytest.raises(ResultError, match="pedbench run"):
        render([])

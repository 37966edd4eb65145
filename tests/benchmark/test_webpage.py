"""The leaderboard site: the numbers it embeds and shows are the Markdown leaderboard's, its
verdicts are `pedbench compare`'s, its intervals the records', and it is one deterministic,
self-contained file per dataset. The browser test is tests/benchmark/test_webpage_browser.py."""

from __future__ import annotations

import base64
import json
import re
from html.parser import HTMLParser
from pathlib import Path

import pytest

from benchmark import leaderboard, webpage
from benchmark.cli import main
from benchmark.compare import compare, load_groups
from benchmark.metrics import METRICS
from tests.benchmark.test_leaderboard import paper_like_records, three_set_records
from tests.helpers import write_tiny_dataset
from tests.records import groups_of


@pytest.fixture(scope="module")
def run_results(tmp_path_factory) -> Path:
    """Records of cv and da, run on a small dataset of 200 pedestrians with an extra set."""
    root = tmp_path_factory.mktemp("webpage")
    dataset = write_tiny_dataset(root / "tiny", crop_size=None,
                                 counts={"train": 32, "val": 8, "test": 200},
                                 subsets={"initiation": list(range(0, 200, 3))})
    results = root / "results"
    for name in ("cv", "da"):
        assert main(["--no-progress", "run", "--predictor", name, "--dataset", str(dataset),
                     "--results", str(results)]) == 0
    return results


def embedded(page: bytes) -> dict:
    """The JSON a page embeds."""
    found = re.search(rb'<script type="application/json" id="board-data">(.*?)</script>',
                      page, re.S)
    return json.loads(found.group(1), parse_constant=_no_constant)


def _no_constant(name: str) -> None:
    raise AssertionError(f"the page embeds {name}, which is no JSON (a browser refuses it)")


class _Rows(HTMLParser):
    """(block metric, predictor, [K] + shown value texts) of every predictor row of a
    page: a value's text is its ``.val`` span less the star beside a best value."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[tuple[str, str, list[str]]] = []
        self._metric = ""
        self._depth = 0  # > 0 inside a K cell or a value span; 1 where its text is read

    def handle_starttag(self, tag: str, attrs: list) -> None:
        attrs = dict(attrs)
        kind = attrs.get("class")
        if tag == "tbody":
            self._metric = attrs.get("data-metric", "")
        elif tag == "tr" and kind == "row":
            self.rows.append((self._metric, attrs["data-predictor"], []))
        elif tag == "td" and self.rows and ("data-col" in attrs or kind == "k"):
            self.rows[-1][2].append("")
            self._depth = int(kind == "k")
        elif tag == "span" and (kind == "val" or self._depth):
            self._depth += 1

    def handle_endtag(self, tag: str) -> None:
        if tag in ("span", "td") and self._depth:
            self._depth -= 1

    def handle_data(self, data: str) -> None:
        if self._depth == 1:
            self.rows[-1][2][-1] += data


def markdown_rows(md: str) -> list[tuple[str, str, list[str]]]:
    """(block metric, predictor, [K] + cells without bold) of the Markdown leaderboard's
    first table: the lines from its "| Metric |" header to the next blank line."""
    lines = md.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| Metric |")) + 2
    rows, metric = [], ""
    for line in lines[start:]:
        if not line.strip():
            break
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        metric = cells[0] or metric
        rows.append((metric, cells[1], [c.replace("**", "") for c in cells[2:]]))
    return rows


@pytest.mark.parametrize("records", [paper_like_records, three_set_records],
                         ids=["paper-like", "three-sets"])
def test_shown_and_embedded_values_are_the_markdown_leaderboards(records):
    groups = groups_of(records())
    md, _ = leaderboard.render(groups)
    page = webpage.site(groups, with_figures=False)["synthetic.html"]
    expected = markdown_rows(md)
    parser = _Rows()
    parser.feed(page.decode("utf-8"))
    assert parser.rows == expected
    data = embedded(page)
    from_json = [(b["metric"], r["predictor"], [r["k"]] + ["" if c is None else c["text"]
                                                            for c in r["cells"]])
                 for b in data["blocks"] for r in b["rows"]]
    assert from_json == expected
    table = leaderboard.dataset_table(groups["synthetic"])
    for block, shown in zip(table.blocks, data["blocks"], strict=True):
        for row, row_data in zip(block.rows, shown["rows"], strict=True):
            for value, best, cell in zip(row.values, row.best, row_data["cells"], strict=True):
                if cell is not None:
                    assert (cell["value"], cell["best"]) == (value, best)


def _outcomes(data: dict) -> dict:
    """(row, baseline, block metric, set, horizon) -> outcome of every embedded verdict."""
    return {(row["predictor"], baseline, block["metric"], column["set"], column["horizon"]):
            verdict["outcome"]
            for block in data["blocks"] for row in block["rows"]
            for column, cell in zip(data["columns"], row["cells"], strict=True) if cell
            for baseline, verdict in cell["against"].items()}


def test_verdicts_are_those_of_compare_for_every_ordered_pair():
    groups = groups_of(paper_like_records())["synthetic"]
    data = webpage.page_data(groups)
    outcomes = _outcomes(data)
    by_name = {g.name: g for g in groups}
    checked = set()
    for a in by_name.values():
        for b in by_name.values():
            if a is b:
                continue
            for d in compare(a, b):
                block = d.metric if d.metric_a == d.metric else d.metric_a
                key = (a.name, b.name, block, d.subset, d.horizon)
                judged = block == d.metric or d.metric == METRICS[block].stand_in
                if key in outcomes and judged:
                    assert outcomes[key] == webpage.OUTCOMES[d.outcome], key
                    checked.add(key)
    assert checked == set(outcomes)
    # The table's metrics against every baseline: unimodal rows are judged through the
    # multimodal metric their RMS, ADE, FDE stand for; NLL only between multimodal rows.
    assert outcomes[("cv", "dipa", "RMS", "full", "1.0")] == "worse"
    assert outcomes[("dipa", "cv", "predRMS", "full", "1.0")] == "better"
    assert ("dipa", "cv", "NLL", "full", "1.0") not in outcomes
    # Motion changes has 20 instances of 10 pedestrians: shown, but no verdict.
    assert outcomes[("dipa", "app_net", "predRMS", "motion_changes", "3.0")] == "no verdict"
    assert data["baseline"] == "cv"


def test_verdicts_and_intervals_of_run_records(run_results):
    """On records the runner wrote: each one-seed cell's interval is the record's ci95, its
    seeds and pedestrians are the record's, and the verdicts are compare's."""
    groups = load_groups(run_results)["tiny"]
    data = webpage.page_data(groups)
    records = {g.name: g.record for g in groups}
    assert [s["name"] for s in data["sets"]] == ["full", "motion_changes", "initiation"]
    for block in data["blocks"]:
        for row in block["rows"]:
            record = records[row["predictor"]]
            for column, cell in zip(data["columns"], row["cells"], strict=True):
                estimate = record.evaluations[column["set"]].metrics[block["metric"]][
                    column["horizon"]]
                assert cell["low"] == pytest.approx(estimate.ci95[0], rel=1e-12)
                assert cell["high"] == pytest.approx(estimate.ci95[1], rel=1e-12)
                assert cell["interval"] == [leaderboard.shown(x, block["metric"])
                                            for x in estimate.ci95]
                assert cell["seeds"] == 1
                assert cell["pedestrians"] == record.evaluations[column["set"]].pedestrians
    cv, da = sorted(groups, key=lambda g: g.name)
    outcomes = _outcomes(data)
    for a, b in ((cv, da), (da, cv)):
        for d in compare(a, b):
            if d.metric == "RMS":
                assert outcomes[(a.name, b.name, "RMS", d.subset, d.horizon)] == \
                    webpage.OUTCOMES[d.outcome]
    assert {outcomes[("cv", "da", "RMS", "full", h)] for h in ("1.0", "2.0", "3.0")} <= {
        "better", "worse", "no difference"}


def test_provenance_names_source_inputs_seeds_times_and_hardware(run_results):
    groups = load_groups(run_results)["tiny"]
    cv = next(p for p in webpage.page_data(groups)["predictors"] if p["name"] == "cv")
    assert (cv["distribution"], cv["source"], cv["inputs"]) == ("pedbench", "plugin",
                                                                ["positions"])
    (seed,) = cv["seeds"]
    assert seed["seed"] == 0 and seed["predict_s"] > 0 and seed["hardware"]


def test_the_site_is_deterministic_and_makes_no_request(run_results, tmp_path):
    groups = load_groups(run_results)
    first = webpage.site(groups)
    assert webpage.site(groups) == first
    assert list(first) == ["index.html", "tiny.html"]
    page = first["tiny.html"].decode("utf-8")
    # cv and da: the metrics figure, and no reliability figure (no mode weights)
    assert page.count('<img decoding="async" src="data:image/png;base64,') == 1
    assert not re.search(r"(src|href)=\"(?!data:|#|[\w.-]+\.html\")", page)
    assert not re.search(r"https?:|<link|@import|url\(|fetch\(|XMLHttpRequest", page)
    for name in ("<caption>", '<th scope="col"', '<th scope="row"', 'role="tablist"',
                 'aria-sort="none"'):
        assert name in page
    written = webpage.write_site(groups, tmp_path / "html")
    assert {p.name: p.read_bytes() for p in written} == first


def test_leaderboard_html_writes_the_site_beside_the_tables(run_results, tmp_path, capsys):
    out = tmp_path / "board"
    assert main(["--no-progress", "leaderboard", "--results", str(run_results), "--out",
                 str(out), "--html", "--no-figures"]) == 0
    assert sorted(p.name for p in (out / "html").iterdir()) == ["index.html", "tiny.html"]
    assert b"<img" not in (out / "html" / "tiny.html").read_bytes()
    assert str(out / "html" / "tiny.html") in capsys.readouterr().out


def test_show_figures_beside_the_leaderboard_are_on_the_dataset_page(run_results, tmp_path):
    """``pedbench show`` figures kept in ``<out>/examples/<dataset>/`` are embedded in that
    dataset's page with the predictor and instance from the file name."""
    png = bytes.fromhex("89504e470d0a1a0a") + b"a figure"
    folder = tmp_path / "examples" / "tiny"
    folder.mkdir(parents=True)
    (folder / "cv-17.png").write_bytes(png)
    shown = webpage.show_examples(tmp_path / "examples", "tiny")
    assert [(c.split(":")[1].strip(), data) for c, _, data in shown] == [
        ("cv, instance 17", png)]
    assert webpage.show_examples(tmp_path / "examples", "other") == []
    assert webpage.show_examples(None, "tiny") == []
    groups = load_groups(run_results)
    page = webpage.site(groups, examples=tmp_path / "examples")["tiny.html"]
    assert base64.b64encode(png) in page and b"cv, instance 17" in page

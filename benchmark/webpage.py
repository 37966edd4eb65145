"""The leaderboard as a static web site: one self-contained HTML page per dataset and an index.

Each dataset page shows the value matrix of :func:`benchmark.leaderboard.dataset_table` in the
layout of the paper's Table I (metric blocks of predictor rows; columns evaluation set ×
horizon) with the same printed numbers as LEADERBOARD.md, and adds what a static table
cannot: tabs that narrow the columns to one evaluation set or one horizon, sortable
columns, each cell's 95 % interval, seeds and pedestrians (as a tooltip and in a detail row a
keyboard reaches), each predictor's provenance, the paired verdict of every row against a
baseline chosen on the page, and the figures.

A cell's interval is the two-level bootstrap interval of its run group's value
(:func:`benchmark.bootstrap.intervals` over the group's seeds and the set's pedestrians, the
draws of :data:`benchmark.estimates.SEED`), so for a group of one seed it is the record's own
``ci95``. The verdicts are those of ``pedbench compare A B`` for every ordered pair of
predictors on the page (:func:`benchmark.compare.compare`, every shared cell Holm-adjusted
together), computed here and embedded as JSON; the page's script only looks them up. A row
of block M is judged on M, or on the metric its M stands for against a baseline of the other
kind (:attr:`benchmark.metrics.MetricInfo.stand_in`); ECE, which compare does not test, and
metrics one side lacks are "not compared".

Everything the page needs is inside it: CSS and script inline (``benchmark/web/``), the PNG
figures as data URIs, the data as a JSON script element. It makes no request, so it opens
from disk and serves from any static host. The bytes depend on the records alone (sorted
keys, no time stamps; the figures are deterministic PNGs).
"""

from __future__ import annotations

import base64
import html
import json
import re
import tempfile
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from benchmark import bootstrap, estimates, figures
from benchmark.compare import Difference, RunGroup, compare
from benchmark.errors import ResultError
from benchmark.fileio import write_bytes_atomic
from benchmark.leaderboard import (
    Block,
    DatasetTable,
    dataset_table,
    horizon_label,
    metric_info,
    order_datasets,
    selected,
    set_title,
    shown,
)
from benchmark.metrics import ECE, METRICS
from benchmark.results import FORECASTS

#: The site's folder under ``pedbench leaderboard --out``.
SITE_FOLDER = "html"
INDEX = "index.html"
#: What the page says for each outcome of :attr:`benchmark.compare.Difference.outcome`, seen
#: from the row (A) against the baseline (B).
OUTCOMES = {"a": "better", "b": "worse", "none": "no difference", "no verdict": "no verdict"}
_SAFE_NAME = re.compile(r"[^A-Za-z0-9._-]")


def page_name(dataset: str) -> str:
    """File name of a dataset's page ("synthetic" -> "synthetic.html")."""
    return _SAFE_NAME.sub("_", dataset) + ".html"


def site(groups: Mapping[str, Sequence[RunGroup]], *, first: str = "synthetic",
         datasets: Sequence[str] | None = None, with_figures: bool = True,
         refused: Sequence[tuple[str, str]] = (), examples: Path | None = None
         ) -> dict[str, bytes]:
    """File name -> bytes of the whole site: :data:`INDEX` and one page per dataset, in the
    leaderboard's dataset order; ``refused`` ((archive, reason) of submissions that failed
    validation) are listed on the index. With figures, a dataset's page also shows the
    ``pedbench show`` figures in ``examples/<dataset>/`` (:func:`show_examples`). Raises
    ResultError as :func:`benchmark.leaderboard.render`."""
    groups = selected(groups, datasets)
    names = order_datasets(list(groups), first)
    pages = {}
    summaries = []
    for name in names:
        data = page_data(groups[name])
        art = _figures(groups[name]) + show_examples(examples, name) if with_figures else []
        pages[page_name(name)] = _page(data, art, names).encode("utf-8")
        summaries.append(data)
    return {INDEX: _index(summaries, refused).encode("utf-8"), **pages}


def write_site(groups: Mapping[str, Sequence[RunGroup]], out: Path, **kwargs: Any) -> list[Path]:
    """Write :func:`site` into folder ``out`` (created), each file atomically; returns the
    paths written."""
    written = []
    for name, content in site(groups, **kwargs).items():
        path = Path(out) / name
        write_bytes_atomic(path, content)
        written.append(path)
    return written


# --- the data a page embeds ----------------------------------------------------------------


def page_data(groups: Sequence[RunGroup]) -> dict[str, Any]:
    """What one dataset's page shows, as the JSON it embeds: the table's sets, horizons and
    columns, every block's rows of cells (shown text, value, interval, seeds, pedestrians,
    and the verdict against every other predictor as baseline), the predictors' provenance
    and the default baseline (the table's first row)."""
    groups = sorted(groups, key=lambda g: g.name)
    table = dataset_table(groups)
    by_name = {g.name: g for g in groups}
    verdicts = _verdicts(groups)
    blocks = [_block_data(table, block, by_name, verdicts) for block in table.blocks]
    return {
        "dataset": table.dataset,
        "fingerprint": table.fingerprint,
        "sets": [{"name": s, "title": set_title(s), "n": n,
                  "pedestrians": table.pedestrians.get(s)} for s, n in table.counts.items()],
        "horizons": [{"key": h, "label": horizon_label(h)} for h in table.horizons],
        "columns": [{"set": s, "horizon": h} for s, h in table.columns],
        "blocks": blocks,
        "baseline": table.blocks[0].rows[0].predictor if table.blocks else None,
        "predictors": [_provenance(g) for g in groups],
    }


def _block_data(table: DatasetTable, block: Block, groups: Mapping[str, RunGroup],
                verdicts: Mapping[tuple[str, str], Sequence[Difference]]) -> dict[str, Any]:
    """One row block as the page embeds it: per row one cell per column of the table (None
    in the columns an ECE block leaves empty)."""
    info = metric_info(block.metric)
    rows = []
    for row in block.rows:
        group = groups[row.predictor]
        spread = _group_intervals(group, block.metric, table.horizons)
        cells = []
        for (subset, h), value, best in zip(table.columns, row.values, row.best, strict=True):
            if block.horizon is not None and h != block.horizon:
                cells.append(None)  # the column is not this block's (ECE)
                continue
            low, high = spread.get((subset, h), (None, None)) if value is not None else \
                (None, None)
            evaluation = group.record.evaluations.get(subset)
            against = {}
            for other in groups:
                found = _verdict(verdicts.get((row.predictor, other), ()), block.metric,
                                 subset, h)
                if other != row.predictor and found is not None:
                    against[other] = found
            cells.append({
                "text": shown(value, block.metric), "value": value, "best": bool(best),
                "low": low, "high": high,
                "interval": None if low is None or high is None else
                [shown(low, block.metric), shown(high, block.metric)],
                "seeds": len(group.seeds),
                "n": None if evaluation is None else evaluation.n,
                "pedestrians": None if evaluation is None else evaluation.pedestrians,
                "against": against,
            })
        rows.append({"predictor": row.predictor, "cells": cells,
                     "k": "—" if row.modes is None else str(row.modes)})
    return {"metric": block.metric, "unit": info.unit, "horizon": block.horizon, "rows": rows}


def _verdicts(groups: Sequence[RunGroup]) -> dict[tuple[str, str], list[Difference]]:
    """(A, B) -> ``compare(A, B)`` for every ordered pair of distinct groups, as
    ``pedbench compare --predictor A --predictor B`` computes it (empty where the two share
    no instances)."""
    out = {}
    for a in groups:
        for b in groups:
            if a is b:
                continue
            try:
                out[(a.name, b.name)] = compare(a, b)
            except ResultError:  # no evaluation set with instances in common: no verdicts
                out[(a.name, b.name)] = []
    return out


def _verdict(differences: Sequence[Difference], metric: str, subset: str,
             horizon: str) -> dict[str, Any] | None:
    """The verdict of block ``metric``'s cell in ``differences`` (A against B): the cell of
    ``metric`` itself, else of the metric it stands for where A contributed ``metric``;
    None where compare has no such cell."""
    info = METRICS.get(metric)
    found = None
    for d in differences:
        if d.subset != subset or d.horizon != horizon:
            continue
        if d.metric == metric:
            found = d
            break
        if found is None and info is not None and d.metric == info.stand_in \
                and d.metric_a == metric:
            found = d
    if found is None:
        return None
    difference, low, high, p = (_finite(x) for x in (found.difference, *found.ci95,
                                                      found.p_holm))
    return {"outcome": OUTCOMES[found.outcome], "metric_a": found.metric_a,
            "metric_b": found.metric_b, "difference": difference, "low": low, "high": high,
            "p_holm": p, "pedestrians": found.pedestrians, "n": found.n,
            "summary": f"{found.metric_a} − {found.metric_b} = {_signed(difference)}, 95 % "
                       f"interval [{_signed(low)}, {_signed(high)}], p (Holm) "
                       f"{'—' if p is None else '< 1e-6' if p < 1e-6 else f'{p:.2g}'}, "
                       f"{found.pedestrians} pedestrians"}


def _signed(value: float | None) -> str:
    """A difference as ``pedbench compare`` prints it ("+0.012"); "—" for none."""
    return "—" if value is None else f"{value:+.3f}"


def _group_intervals(group: RunGroup, metric: str, horizons: Sequence[str]
                     ) -> dict[tuple[str, str], tuple[float | None, float | None]]:
    """(set, horizon) -> 95 % interval of the group's value over its seeds and the set's
    pedestrians; ECE only at its calibration horizon."""
    out: dict[tuple[str, str], tuple[float | None, float | None]] = {}
    for subset in group.sets:
        values = group.values(subset)
        if len(values[0].instance_ids) == 0:
            continue
        draws = bootstrap.draw(values[0].pedestrian_ids, len(values), seed=estimates.SEED)
        if metric == ECE.name:
            found = _ece_interval(group, subset, values, draws)
            if found is not None:
                out[(subset, horizons[-1])] = found
            continue
        keys = [h for h in horizons if all(h in v.values.get(metric, {}) for v in values)]
        intervals = bootstrap.intervals(
            [METRICS[metric].aggregate] * len(keys),
            [np.stack([np.asarray(v.of(metric, h), np.float64) for v in values]) for h in keys],
            draws)
        for h, found in zip(keys, intervals, strict=True):
            out[(subset, h)] = (_finite(found.low), _finite(found.high))
    return out


def _ece_interval(group: RunGroup, subset: str, values: Sequence[Any],
                  draws: bootstrap.Draws) -> tuple[float | None, float | None] | None:
    """The ECE's interval from the stored mode weights; a one-seed record upgraded from a
    schema without weights gives its own ``ece_ci95``."""
    if any(v.weights is None for v in values):
        calibration = group.record.evaluations[subset].calibration
        if len(values) == 1 and calibration is not None and calibration.ece_ci95 is not None:
            return calibration.ece_ci95
        return None
    found = bootstrap.ece_interval([np.asarray(v.weights, np.float64) for v in values],
                                   np.stack([v.closest for v in values]), draws)
    return _finite(found.low), _finite(found.high)


def _finite(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def _provenance(group: RunGroup) -> dict[str, Any]:
    """Who made the group's records and how: distribution, version, source, inputs, K,
    parameters, config, seeds with their checkpoints and times, and the hardware."""
    p = group.record.predictor
    return {
        "name": group.name, "distribution": p.distribution, "version": p.version,
        "source": "forecast file" if p.source == FORECASTS else "plugin",
        "inputs": list(p.inputs or ()), "modes": p.modes, "parameters": p.parameters,
        "requires": list(p.requires or ()), "trains": group.trains,
        "config": json.dumps(dict(p.config), sort_keys=True),
        "seeds": [{"seed": seed, "checkpoint": r.predictor.checkpoint_sha256,
                   "train_s": r.runtime.train_s, "predict_s": r.runtime.predict_s,
                   "instances_per_s": r.runtime.instances_per_s,
                   "device": r.runtime.device, "hardware": r.runtime.hardware,
                   "pedbench": r.pedbench_version}
                  for seed, r in zip(group.seeds, group.records, strict=True)],
    }


def _figures(groups: Sequence[RunGroup]) -> list[tuple[str, str, bytes]]:
    """(caption, alt text, PNG bytes) of the dataset's figures, as ``pedbench leaderboard``
    draws them beside LEADERBOARD.md."""
    records = [g.record for g in sorted(groups, key=lambda g: g.name)]
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        drawn = figures.metrics_figure(records, Path(tmp) / "metrics.png")
        out.append(("Every metric against horizon: one colour per predictor, one line style "
                    "per evaluation set.", "Line charts of each metric against the horizon "
                    "for every predictor and evaluation set", drawn.read_bytes()))
        drawn = figures.reliability_figure(records, Path(tmp) / "reliability.png")
        if drawn is not None:
            out.append(("Reliability of the mode weights at the last horizon: how often a "
                        "mode of a given weight is the closest one (top), and the pairs per "
                        "weight bin (bottom).", "Reliability diagrams of the mode weights "
                        "per evaluation set", drawn.read_bytes()))
    return out


#: ``pedbench show`` figures a page embeds: ``<examples>/<dataset>/<predictor>-<instance>.png``.
EXAMPLES_FOLDER = "examples"


def show_examples(folder: Path | None, dataset: str) -> list[tuple[str, str, bytes]]:
    """(caption, alt text, PNG bytes) of every ``pedbench show`` figure saved as
    ``<folder>/<dataset>/<predictor>-<instance>.png``, by file name; none without the
    folder. The figures are made with the predictors and the dataset, which the records
    alone do not hold, so they are drawn once and kept beside the leaderboard."""
    if folder is None or not (Path(folder) / dataset).is_dir():
        return []
    out = []
    for png in sorted((Path(folder) / dataset).glob("*.png")):
        predictor, _, instance = png.stem.rpartition("-")
        label = f"{predictor}, instance {instance}" if predictor else png.stem
        out.append((f"pedbench show: {label}: the history crops and the bird's-eye forecast "
                    "(modes by weight, 1-σ ellipses at each horizon) against the truth.",
                    f"History crops and forecast of {label}", png.read_bytes()))
    return out


# --- HTML ------------------------------------------------------------------------------------


def _asset(name: str) -> str:
    return (resources.files("benchmark") / "web" / name).read_text(encoding="utf-8")


def _e(text: Any) -> str:
    return html.escape(str(text), quote=True)


def _json_script(data: Any) -> str:
    """``data`` as the body of a JSON script element: "<" escaped, so no string in it can
    close the element; a NaN (no JSON) is refused, every number is finite or null."""
    return json.dumps(data, sort_keys=True, ensure_ascii=False, allow_nan=False,
                      separators=(",", ":")).replace("<", "\\u003c")


def _document(title: str, body: str, script: str = "") -> str:
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
            "<meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; "
            "img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'\">\n"
            f"<title>{_e(title)}</title>\n<style>\n{_asset('leaderboard.css')}</style>\n"
            f"</head>\n<body>\n{body}{script}</body>\n</html>\n")


def _nav(names: Sequence[str], current: str | None) -> str:
    links = [f'<a href="{INDEX}"' + (' aria-current="page"' if current is None else "")
             + ">Index</a>"]
    links += [f'<a href="{_e(page_name(n))}"' + (' aria-current="page"' if n == current else "")
              + f">{_e(n)}</a>" for n in names]
    return '<nav aria-label="Datasets">' + " · ".join(links) + "</nav>\n"


def _index(pages: Sequence[Mapping[str, Any]], refused: Sequence[tuple[str, str]] = ()) -> str:
    rows = []
    for data in pages:
        counts = ", ".join(f"{s['title']}: n = {s['n']}" for s in data["sets"])
        names = ", ".join(p["name"] for p in data["predictors"])
        rows.append(f'<tr><th scope="row"><a href="{_e(page_name(data["dataset"]))}">'
                    f'{_e(data["dataset"])}</a></th><td>{_e(counts)}</td><td>{_e(names)}</td>'
                    f'<td><code>{_e(data["fingerprint"][:12])}</code></td></tr>')
    body = (_nav([d["dataset"] for d in pages], None)
            + "<main>\n<h1>pedbench leaderboard</h1>\n"
            "<p>Generated by <code>pedbench leaderboard --html</code> from result records, "
            "as LEADERBOARD.md is. One page per dataset.</p>\n"
            "<table>\n<caption>Datasets</caption>\n<thead><tr><th scope=\"col\">Dataset</th>"
            "<th scope=\"col\">Evaluation sets</th><th scope=\"col\">Predictors</th>"
            "<th scope=\"col\">Fingerprint</th></tr></thead>\n<tbody>\n"
            + "\n".join(rows) + "\n</tbody>\n</table>\n" + _refused_section(refused)
            + "</main>\n")
    return _document("pedbench leaderboard", body)


def _refused_section(refused: Sequence[tuple[str, str]]) -> str:
    """The submissions that did not pass ``pedbench validate``, each with its reason."""
    if not refused:
        return ""
    items = "".join(f"<li><code>{_e(archive)}</code>: {_e(reason)}</li>\n"
                    for archive, reason in refused)
    return ("<section aria-labelledby=\"refused\">\n<h2 id=\"refused\">Refused submissions</h2>"
            "\n<p>These archives did not pass <code>pedbench validate</code> and are not in "
            f"the tables:</p>\n<ul>\n{items}</ul>\n</section>\n")


def _page(data: Mapping[str, Any], art: Sequence[tuple[str, str, bytes]],
          names: Sequence[str]) -> str:
    dataset = data["dataset"]
    counts = "; ".join(f"{s['title']}: n = {s['n']}" + (
        f" ({s['pedestrians']} pedestrians)" if s["pedestrians"] is not None else "")
        for s in data["sets"])
    body = (_nav(names, dataset) + "<main>\n"
            f"<h1>pedbench leaderboard: <code>{_e(dataset)}</code></h1>\n"
            f"<p>Fingerprint <code>{_e(data['fingerprint'])}</code>. {_e(counts)}.</p>\n"
            + _controls(data) + _table(data) + _legend() + _provenance_table(data)
            + _figure_section(art) + "</main>\n")
    script = (f'<script type="application/json" id="board-data">{_json_script(data)}</script>\n'
              f"<script>\n{_asset('leaderboard.js')}</script>\n")
    return _document(f"pedbench leaderboard: {dataset}", body, script)


def _tabs(label: str, kind: str, items: Sequence[tuple[str, str]]) -> str:
    """A tab list of "all" then ``items`` ((value, title)); the first is selected."""
    tabs = [("", f"All {kind}s")] + list(items)
    buttons = "".join(
        f'<button type="button" role="tab" id="tab-{kind}-{i}" data-{kind}="{_e(value)}" '
        f'aria-selected="{"true" if i == 0 else "false"}" aria-controls="board" '
        f'tabindex="{0 if i == 0 else -1}">{_e(title)}</button>'
        for i, (value, title) in enumerate(tabs))
    return f'<div role="tablist" aria-label="{_e(label)}" data-tabs="{kind}">{buttons}</div>\n'


def _controls(data: Mapping[str, Any]) -> str:
    options = "".join(
        f'<option value="{_e(p["name"])}"'
        + (" selected" if p["name"] == data["baseline"] else "") + f">{_e(p['name'])}</option>"
        for p in data["predictors"])
    return ('<div class="controls">\n'
            + _tabs("Evaluation set", "set", [(s["name"], s["title"]) for s in data["sets"]])
            + _tabs("Horizon", "horizon", [(h["key"], h["label"]) for h in data["horizons"]])
            + '<p><label for="baseline">Paired verdict of every row against</label> '
            f'<select id="baseline"><option value="">no baseline</option>{options}</select>'
            "</p>\n</div>\n")


def _table(data: Mapping[str, Any]) -> str:
    columns = data["columns"]
    width = len(columns) + 2  # the predictor, K, the values
    sets = "".join(
        f'<th scope="colgroup" colspan="{len(data["horizons"])}" data-set="{_e(s["name"])}">'
        f'{_e(s["title"])} <span class="count">n = {s["n"]}</span></th>' for s in data["sets"])
    heads = "".join(
        f'<th scope="col" data-col="{c}" data-set="{_e(col["set"])}" '
        f'data-horizon="{_e(col["horizon"])}" aria-sort="none"><button type="button" '
        f'data-sort="{c}" aria-label="{_e(_column_title(data, col))}">'
        f'{_e(horizon_label(col["horizon"]))}</button></th>'
        for c, col in enumerate(columns))
    parts = ['<p id="board-note">Each value is the mean over the predictor\'s training seeds; '
             "lower is better. <strong>Bold</strong> (and ★) where a value beats every other "
             "row of its block and column by a Holm-adjusted paired verdict. Distances in "
             "metres, NLL in nats.</p>\n"
             '<div class="scroll">\n<table id="board" aria-describedby="board-note">\n'
             f'<caption>Table I on <code>{_e(data["dataset"])}</code></caption>\n<thead>\n',
             '<tr><th scope="col" rowspan="2" aria-sort="none" data-col="name">'
             '<button type="button" data-sort="name">Predictor</button></th>'
             '<th scope="col" rowspan="2"><abbr title="modes per forecast">K</abbr></th>'
             f"{sets}</tr>\n<tr>{heads}</tr>\n</thead>\n"]
    for b, block in enumerate(data["blocks"]):
        unit = f" ({block['unit']})" if block["unit"] else ""
        parts.append(f'<tbody data-block="{b}" data-metric="{_e(block["metric"])}">\n'
                     '<tr class="block">'
                     f'<th scope="rowgroup" colspan="{width}">{_e(block["metric"])}{unit}'
                     "</th></tr>\n")
        for r, row in enumerate(block["rows"]):
            parts.append(_row(block, row, r, f"d-{b}-{r}", width))
        parts.append("</tbody>\n")
    parts.append("</table>\n</div>\n")
    return "".join(parts)


def _column_title(data: Mapping[str, Any], column: Mapping[str, str]) -> str:
    title = next(s["title"] for s in data["sets"] if s["name"] == column["set"])
    return f"sort by {title} {horizon_label(column['horizon'])}"


def _row(block: Mapping[str, Any], row: Mapping[str, Any], index: int, detail: str,
         width: int) -> str:
    name = row["predictor"]
    cells = []
    for c, cell in enumerate(row["cells"]):
        if cell is None:
            cells.append(f'<td data-col="{c}"></td>')
            continue
        value = "" if cell["value"] is None else repr(cell["value"])
        text = _e(cell["text"])
        shown_text = f"<strong>{text}</strong><span aria-hidden=\"true\"> ★</span>" \
            if cell["best"] else text
        cells.append(f'<td data-col="{c}" data-value="{value}" title="{_e(_hover(cell))}">'
                     f'<span class="val">{shown_text}</span><span class="verdict"></span></td>')
    return (f'<tr class="row" data-row="{index}" data-predictor="{_e(name)}"><th scope="row">'
            f'<a href="#p-{_e(name)}">{_e(name)}</a> <button type="button" class="more" '
            f'aria-expanded="false" aria-controls="{detail}" aria-label="details of {_e(name)} '
            f'on {_e(block["metric"])}">details</button></th><td class="k">{_e(row["k"])}</td>'
            f'{"".join(cells)}</tr>\n'
            f'<tr class="detail" id="{detail}" hidden><td colspan="{width}"></td></tr>\n')


def _hover(cell: Mapping[str, Any]) -> str:
    """The tooltip of a cell: its interval, seeds, pedestrians and instances."""
    parts = []
    if cell["interval"] is not None:
        parts.append(f"95 % interval [{cell['interval'][0]}, {cell['interval'][1]}]")
    parts.append(f"{cell['seeds']} seed{'s' if cell['seeds'] != 1 else ''}")
    if cell["pedestrians"] is not None:
        parts.append(f"{cell['pedestrians']} pedestrians")
    if cell["n"] is not None:
        parts.append(f"n = {cell['n']}")
    return "; ".join(parts)


def _legend() -> str:
    return ("<p class=\"legend\">Verdicts against the chosen baseline, as <code>pedbench "
            "compare</code> gives them (a paired bootstrap over seeds and pedestrians, "
            "Holm-adjusted over that comparison's cells): <span class=\"v-better\">"
            "✓ better</span>, <span class=\"v-worse\">✗ worse</span>, <span class=\"v-none\">"
            "= no difference</span>, <span class=\"v-open\">? no verdict</span> (fewer than "
            f"{bootstrap.MIN_PEDESTRIANS} pedestrians), – not compared (ECE, or a metric one "
            "side lacks), ◆ the baseline itself. Against a baseline of the other kind, a "
            "unimodal RMS, ADE and FDE stand for predRMS and expRMS, minADE and minFDE.</p>\n")


def _provenance_table(data: Mapping[str, Any]) -> str:
    rows = []
    for p in data["predictors"]:
        seeds = p["seeds"]
        times = "; ".join(
            f"seed {s['seed']}: " + ", ".join(x for x in (
                None if s["train_s"] is None else f"train {s['train_s']:.1f} s",
                f"predict {s['predict_s']:.2f} s") if x) for s in seeds)
        hardware = "; ".join(sorted({f"{s['hardware'] or 'hardware not recorded'} "
                                     f"({s['device'] or 'device not recorded'})"
                                     for s in seeds}))
        checkpoints = ", ".join((s["checkpoint"] or "")[:12] for s in seeds) \
            if p["trains"] else "— (does not learn)"
        seeds_text = str(len(seeds)) if p["trains"] else "— (deterministic)"
        cells = [p["distribution"], p["version"], p["source"], ", ".join(p["inputs"]) or "—",
                 "—" if p["modes"] is None else p["modes"],
                 "—" if p["parameters"] is None else f"{p['parameters']:,}", seeds_text,
                 checkpoints, times, hardware]
        config = f"<details><summary>config</summary><pre>{_e(p['config'])}</pre></details>"
        rows.append(f'<tr id="p-{_e(p["name"])}"><th scope="row">{_e(p["name"])}</th>'
                    + "".join(f"<td>{_e(c)}</td>" for c in cells) + f"<td>{config}</td></tr>")
    heads = ["Predictor", "Distribution", "Version", "Source", "Inputs", "Modes (K)",
             "Parameters", "Seeds", "Checkpoints", "Train / predict time", "Hardware",
             "Config"]
    return ('<h2 id="provenance">Predictors</h2>\n<table class="provenance">\n'
            "<caption>Provenance of each predictor: where it comes from (a plugin pedbench "
            "ran, re-runnable from its package, or a forecast file scored with "
            "<code>pedbench score</code>), what it sees, and how its records were made."
            "</caption>\n<thead><tr>"
            + "".join(f'<th scope="col">{h}</th>' for h in heads)
            + "</tr></thead>\n<tbody>\n" + "\n".join(rows) + "\n</tbody>\n</table>\n")


def _figure_section(art: Sequence[tuple[str, str, bytes]]) -> str:
    if not art:
        return ""
    shown_figures = "".join(
        f'<figure><img decoding="async" src="data:image/png;base64,'
        f'{base64.b64encode(png).decode("ascii")}" '
        f'alt="{_e(alt)}"><figcaption>{_e(caption)}</figcaption></figure>\n'
        for caption, alt, png in art)
    return f'<h2 id="figures">Figures</h2>\n{shown_figures}'

"""The leak experiment's figure: the appearance advantage and the leak against smoothing.

A grid of panels: one row per horizon; columns ``initiation`` predRMS, ``initiation`` NLL,
``motion_changes`` predRMS, ``motion_changes`` NLL (whichever the datasets have), and, in
the top row, the leak (median, with the 90th percentile dashed). x is the smoothing level
(one point, "as annotated", for a real dataroot); one colour per anchor; a line per
appearance predictor (solid, dashed, …); bars are the 95 % intervals (paired bootstrap over
seeds and pedestrians), and with several seeds a thin grey bar beside each point spans the
seeds' differences. Drawn on its own Agg canvas like :mod:`benchmark.figures`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from matplotlib.figure import Figure

from benchmark.experiments.answer import METRIC_NAMES, SETS, Row
from benchmark.figures import DPI, write_png

PANEL_IN = (3.2, 2.4)
ANCHOR_COLOURS = {"all": "tab:red", "keyframe": "tab:blue"}
PREDICTOR_STYLES = ("-", "--", ":", "-.")
_SEED_OFFSET = 0.04


def _x(row: Row) -> float:
    return 0.0 if row.variant.smoothing_s is None else row.variant.smoothing_s


def answer_figure(rows: Sequence[Row], horizons: Sequence[str], out: Path) -> Path:
    """Draw the answer (see the module docstring) into ``out`` (PNG); returns ``out``."""
    columns = [(s, m) for s in SETS for m in METRIC_NAMES if any(r.subset == s for r in rows)]
    ncols = len(columns) + 1
    fig = Figure(figsize=(PANEL_IN[0] * ncols, PANEL_IN[1] * len(horizons)), dpi=DPI,
                 layout="constrained")
    axes = fig.subplots(len(horizons), ncols, squeeze=False, sharex=True)
    predictors = sorted({r.predictor for r in rows})
    anchors = sorted({r.variant.anchor for r in rows})
    for i, horizon in enumerate(horizons):
        for j, (subset, metric) in enumerate(columns):
            ax = axes[i][j]
            for anchor in anchors:
                for k, predictor in enumerate(predictors):
                    _advantage_line(ax, [r for r in rows if r.subset == subset
                                         and r.variant.anchor == anchor
                                         and r.predictor == predictor], metric, horizon,
                                    ANCHOR_COLOURS.get(anchor, "k"),
                                    PREDICTOR_STYLES[k % len(PREDICTOR_STYLES)],
                                    f"{anchor}, {predictor}")
            ax.axhline(0.0, color="0.5", linewidth=0.8)
            ax.set_title(f"{subset} {metric} @ {float(horizon):g} s", fontsize=9)
            if j == 0:
                ax.set_ylabel("difference to dipa")
        if i:
            axes[i][-1].set_visible(False)
    _leak_panel(axes[0][-1], rows, anchors)
    axes[0][-1].tick_params(labelbottom=True)
    axes[0][-1].set_xlabel("annotation smoothing (s)")
    for ax in axes[-1]:
        ax.set_xlabel("annotation smoothing (s)")
    if not all(r.variant.smoothing_s is not None for r in rows):
        for ax in axes[-1]:
            ax.set_xticks([0.0], ["as annotated"])
    axes[0][0].legend(fontsize=7)
    return write_png(fig, out)


def _advantage_line(ax, rows: Sequence[Row], metric: str, horizon: str, colour: str,
                    style: str, label: str) -> None:
    points = sorted((_x(r), r.cells.get((metric, horizon))) for r in rows)
    points = [(x, c) for x, c in points if c is not None]
    if not points:
        return
    xs = [x for x, _ in points]
    ys = [c.difference for _, c in points]
    low = [c.difference - c.ci95[0] for _, c in points]
    high = [c.ci95[1] - c.difference for _, c in points]
    ax.errorbar(xs, ys, yerr=[low, high], color=colour, linestyle=style, marker="o",
                markersize=3, capsize=2, label=label)
    for x, cell in points:
        if cell.seed_range is not None:
            ax.vlines(x + _SEED_OFFSET, *cell.seed_range, color="0.4", linewidth=2.5)


def _leak_panel(ax, rows: Sequence[Row], anchors: Sequence[str]) -> None:
    ax.set_title("leak the anchor shows (s)", fontsize=9)
    drawn = False
    for anchor in anchors:
        points = sorted({(_x(r), r.leak["median_s"], r.leak["p90_s"]) for r in rows
                         if r.variant.anchor == anchor and r.leak is not None})
        if not points:
            continue
        drawn = True
        xs, medians, p90 = zip(*points, strict=True)
        colour = ANCHOR_COLOURS.get(anchor, "k")
        ax.plot(xs, medians, color=colour, marker="o", markersize=3, label=f"{anchor} median")
        ax.plot(xs, p90, color=colour, linestyle="--", label=f"{anchor} p90")
    if drawn:
        ax.legend(fontsize=7)
    else:
        ax.text(0.5, 0.5, "no behaviour truth:\nno onset to measure", ha="center",
                va="center", transform=ax.transAxes)

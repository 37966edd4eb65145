"""Figures: one forecast drawn like the paper's Fig. 5, and every metric against horizon.

Both functions draw on their own Agg canvas (no display needed, and pyplot's global backend
is left alone) into a figure of a fixed pixel size, and write the PNG through a temporary
file and a rename.

Forecast figure: the strip of history crops on top (when the History has crops), and a
bird's-eye view below in world metres with equal aspect: past positions green, true future
red, the prediction point (t0) white with a black edge, each predicted mode blue with its
line width growing with its weight, and its 1-σ ellipses at the reported horizons.

Metrics figure: one panel per metric, value against horizon, one colour per predictor,
solid for the full test split, dashed for motion-changes, dotted, dash-dotted, … for any
further evaluation set (in name order). A unimodal predictor (scored with RMS/ADE/FDE) is
drawn in the panels of the multimodal metrics its scores stand in for (RMS in predRMS and
expRMS, ADE in minADE, FDE in minFDE), as the paper's table compares them.

Reliability figure: one column per evaluation set; on top, the accuracy of each weight bin
(how often a mode of that weight is the closest one at the last horizon) against its
confidence (mean weight), one line per multimodal predictor, with the diagonal of perfect
calibration; below, the number of (instance, mode) pairs per bin (log scale). Both come from
the ``calibration`` blocks of the records (:func:`benchmark.metrics.mode_calibration`).

PNGs carry no time stamp (Agg writes only the Software text chunk), so the same records and
matplotlib give the same bytes.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Ellipse
from matplotlib.ticker import NullFormatter
from numpy.typing import NDArray

from benchmark.data.sets import FULL, MOTION_CHANGES
from benchmark.leaderboard import set_title
from benchmark.metrics import METRICS, UNIMODAL_STAND_INS
from benchmark.protocol import Forecast, History
from benchmark.results import Calibration, Record, ordered_sets

#: Pixel density of every figure, dots per inch.
DPI = 100
#: Forecast figure size in inches (width, bird's-eye height); the crop strip adds its own.
FORECAST_SIZE_IN = (8.0, 6.0)
#: Height of the crop strip, inches.
CROP_STRIP_IN = 1.4
#: Size of one metric panel, inches.
PANEL_SIZE_IN = (4.0, 3.0)
PANEL_COLUMNS = 3
#: Size of one reliability column (diagram above, counts below), inches.
RELIABILITY_PANEL_IN = (4.0, 4.6)
PAST, FUTURE, MODE = "tab:green", "tab:red", "tab:blue"
SET_STYLES = {FULL: "-", MOTION_CHANGES: "--"}
#: Line styles of further evaluation sets, in name order (repeated when they run out).
EXTRA_SET_STYLES = (":", "-.", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 3)))


def forecast_figure(
    history: History,
    future: NDArray,
    forecast: Forecast,
    *,
    index: int = 0,
    horizon_steps: Sequence[int],
    horizons_s: Sequence[float],
    out: Path,
    title: str = "",
) -> Path:
    """Draw instance ``index`` of a batch and write it to ``out`` (PNG); return ``out``.

    Args:
        history: the batch (positions (B, H, 2) world metres; crops (B, H, S, S, 3) or None).
        future: (B, T, 2) true future positions, world metres.
        forecast: the batch's forecast (means (B, K, T, 2), covariances or None, weights).
        index: row of the batch to draw.
        horizon_steps: 1-based future steps at which to draw 1-σ ellipses.
        horizons_s: the same horizons in seconds, for the labels.
        out: PNG path to write.
        title: text above the figure (e.g. predictor and instance id).
    """
    crops = None if history.crops is None else history.crops[index]
    width, height = FORECAST_SIZE_IN
    strip = CROP_STRIP_IN if crops is not None else 0.0
    fig = Figure(figsize=(width, height + strip), dpi=DPI)
    if crops is not None:
        top = 1.0 - strip / (height + strip)
        _draw_crops(fig.add_axes((0.02, top + 0.01, 0.96, strip / (height + strip) - 0.05)),
                    crops, history.timestamps)
        view = fig.add_axes((0.1, 0.08, 0.85, top - 0.14))
    else:
        view = fig.add_axes((0.1, 0.08, 0.85, 0.82))
    _draw_birds_eye(view, history.positions[index], np.asarray(future)[index],
                    forecast, index, horizon_steps, horizons_s)
    fig.suptitle(title or f"instance {int(history.instance_ids[index])}", fontsize=11)
    return write_png(fig, Path(out))


def _draw_crops(ax: Any, crops: NDArray, timestamps: NDArray) -> None:
    """(H, S, S, 3) crops side by side, oldest left, each labelled with its time."""
    size = crops.shape[1]
    ax.imshow(np.concatenate(list(crops), axis=1), interpolation="nearest")
    ax.set_xticks((np.arange(len(crops)) + 0.5) * size)
    ax.set_xticklabels([f"{t:+.1f} s" for t in timestamps], fontsize=7)
    ax.set_yticks([])


def _draw_birds_eye(ax: Any, past: NDArray, future: NDArray, forecast: Forecast, index: int,
                    horizon_steps: Sequence[int], horizons_s: Sequence[float]) -> None:
    weights = forecast.weights[index]
    for k in np.argsort(-weights, kind="stable"):  # legend from the likeliest mode down
        path = np.concatenate([past[-1:], forecast.means[index, k]])
        ax.plot(path[:, 0], path[:, 1], color=MODE, lw=0.6 + 4.0 * weights[k],
                label=f"mode {k + 1} ({weights[k]:.2f})", zorder=3 + weights[k])
        if forecast.covariances is not None:
            for step in horizon_steps:
                _ellipse(ax, forecast.means[index, k, step - 1],
                         forecast.covariances[index, k, step - 1])
    for step, seconds in zip(horizon_steps, horizons_s, strict=True):
        x, y = future[step - 1]
        ax.annotate(f"{seconds:g} s", (x, y), textcoords="offset points", xytext=(4, 4),
                    fontsize=7, color=FUTURE)
    ax.plot(past[:, 0], past[:, 1], "o-", color=PAST, ms=3, lw=1.5, label="past", zorder=4)
    truth = np.concatenate([past[-1:], future])
    ax.plot(truth[:, 0], truth[:, 1], "o-", color=FUTURE, ms=2, lw=1.5, label="future",
            zorder=4)
    ax.plot(*past[-1], "o", mfc="white", mec="black", ms=8, label="prediction point", zorder=5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")


def _ellipse(ax: Any, centre: NDArray, covariance: NDArray) -> None:
    """The 1-σ ellipse of a 2-D Gaussian (semi-axes: square roots of the eigenvalues)."""
    eigenvalues, eigenvectors = np.linalg.eigh(covariance)
    angle = np.degrees(np.arctan2(eigenvectors[1, 1], eigenvectors[0, 1]))
    radii = np.sqrt(np.maximum(eigenvalues, 0.0))
    ax.add_patch(Ellipse(tuple(centre), 2 * radii[1], 2 * radii[0], angle=angle, fill=False,
                         ec=MODE, lw=0.8, alpha=0.6, zorder=2))


def metrics_figure(records: Sequence[Record], out: Path) -> Path:
    """Every metric against horizon, one line per predictor and evaluation set; write the
    PNG to ``out`` and return it.

    Args:
        records: result records; values that are None are skipped.
        out: PNG path to write.
    """
    panels = _panel_metrics(records)
    if not panels:
        raise ValueError("no metrics to draw: no record has a metric")
    rows = -(-len(panels) // PANEL_COLUMNS)
    columns = min(len(panels), PANEL_COLUMNS)
    fig = Figure(figsize=(PANEL_SIZE_IN[0] * columns, PANEL_SIZE_IN[1] * rows), dpi=DPI,
                 layout="constrained")
    axes = fig.subplots(rows, columns, squeeze=False).ravel()
    names = sorted({r.predictor.name for r in records})
    colours = _colours(records)
    styles = _set_styles(ordered_sets(s for r in records for s in r.sets))
    for ax, metric in zip(axes, panels, strict=False):
        drawn = {_plot_record(ax, record, metric, colours[record.predictor.name], styles)
                 for record in sorted(records, key=lambda r: r.predictor.name)}
        stand_ins = sorted(name for name in drawn - {metric, None})
        info = METRICS.get(metric)
        suffix = f" ({', '.join(stand_ins)} of unimodal predictors)" if stand_ins else ""
        ax.set_title(metric + suffix, fontsize=10)
        ax.set_xlabel("horizon (s)")
        ax.set_ylabel(f"{metric} ({info.unit})" if info else metric)
        ax.grid(True, alpha=0.3)
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    handles = [Line2D([], [], color=colours[n], lw=2, label=n) for n in names]
    handles += [Line2D([], [], color="grey", ls=style, label=name.replace("_", "-"))
                for name, style in styles.items()]
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 6),
               fontsize=8)
    dataset = sorted({r.dataset.name for r in records})
    fig.suptitle(f"metrics against horizon — {', '.join(dataset)}", fontsize=11)
    return write_png(fig, Path(out))


def _panel_metrics(records: Sequence[Record]) -> list[str]:
    """Metric names to draw, in the order of :data:`METRICS` (unknown ones last); unimodal
    metrics only get a panel when no multimodal metric they stand in for is present."""
    present = {name for r in records for evaluation in r.evaluations.values()
               for name in evaluation.metrics}
    covered = {UNIMODAL_STAND_INS[m] for m in present if m in UNIMODAL_STAND_INS}
    ordered = [m for m in METRICS if m in present and m not in covered]
    return ordered + sorted(present - set(METRICS))


def _colours(records: Sequence[Record]) -> dict[str, Any]:
    """One tab10 colour per predictor name, in name order (the same in every figure)."""
    names = sorted({r.predictor.name for r in records})
    return {name: matplotlib.colormaps["tab10"](i % 10) for i, name in enumerate(names)}


def _set_styles(sets: Sequence[str]) -> dict[str, Any]:
    """Line style per evaluation set: :data:`SET_STYLES`, then :data:`EXTRA_SET_STYLES`."""
    extra = [s for s in sets if s not in SET_STYLES]
    return {**{s: SET_STYLES[s] for s in sets if s in SET_STYLES},
            **{s: EXTRA_SET_STYLES[i % len(EXTRA_SET_STYLES)] for i, s in enumerate(extra)}}


def _plot_record(ax: Any, record: Record, metric: str, colour: Any,
                 styles: Mapping[str, Any]) -> str | None:
    """Draw one record's lines in a panel; return the metric name drawn (``metric`` or its
    unimodal stand-in), None when the record has neither."""
    drawn = None
    # In name order, which fixes which line is drawn over which (and so the pixels).
    for set_name, evaluation in sorted(record.evaluations.items()):
        values = evaluation.metrics
        name = metric if metric in values else UNIMODAL_STAND_INS.get(metric)
        points = sorted((float(h), e.value) for h, e in values.get(name, {}).items()
                        if e.value is not None)
        if points:
            x, y = zip(*points, strict=True)
            ax.plot(x, y, ls=styles[set_name], marker="o", ms=3, color=colour)
            drawn = name
    return drawn


def reliability_figure(records: Sequence[Record], out: Path) -> Path | None:
    """Reliability of the mode weights, one column per evaluation set and one line per
    multimodal predictor; write the PNG to ``out`` and return it, or return None (writing
    nothing) when no record has a ``calibration`` block (unimodal predictors only, or
    records older than calibration).

    Args:
        records: result records of one dataset.
        out: PNG path to write.
    """
    calibrated = sorted((r for r in records if r.calibrated), key=lambda r: r.predictor.name)
    if not calibrated:
        return None
    sets = ordered_sets(s for r in calibrated for s in r.sets)
    colours = _colours(records)
    width, height = RELIABILITY_PANEL_IN
    fig = Figure(figsize=(width * len(sets), height), dpi=DPI, layout="constrained")
    axes = fig.subplots(2, len(sets), squeeze=False, sharex="col",
                        gridspec_kw={"height_ratios": (3.0, 1.0)})
    horizons = set()
    for column, subset in enumerate(sets):
        top, bottom = axes[0, column], axes[1, column]
        top.plot((0, 1), (0, 1), ls="--", color="grey", lw=1, label="calibrated")
        for i, record in enumerate(calibrated):
            evaluation = record.evaluations.get(subset)
            block = None if evaluation is None else evaluation.calibration
            if block is not None:
                horizons.add(block.horizon)
                _plot_reliability(top, bottom, block, record.predictor.name,
                                  colours[record.predictor.name], i, len(calibrated))
        n = next((r.evaluations[subset].n for r in calibrated if subset in r.evaluations), 0)
        top.set_title(f"{set_title(subset)} (n = {n})", fontsize=10)
        if n == 0:
            top.text(0.5, 0.5, "no instances", ha="center", va="center", color="grey")
        top.set(xlim=(0, 1), ylim=(0, 1), ylabel="accuracy (closest mode)")
        top.grid(True, alpha=0.3)
        top.legend(fontsize=7, loc="upper left")
        bottom.set(xlabel="confidence (mode weight)", ylabel="pairs")
        bottom.grid(True, alpha=0.3)
    at = ", ".join(f"{float(h):g} s" for h in sorted(horizons, key=float))
    dataset = sorted({r.dataset.name for r in records})
    fig.suptitle(f"mode-weight reliability at {at} — {', '.join(dataset)}", fontsize=11)
    return write_png(fig, Path(out))


def _plot_reliability(top: Any, bottom: Any, block: Calibration, name: str,
                      colour: Any, index: int, of: int) -> None:
    """One predictor's bins: accuracy against confidence above, pair counts as bars below
    (the predictors' bars side by side within each bin)."""
    edges = np.linspace(0.0, 1.0, len(block.count) + 1)
    points = [(c, a) for c, a in zip(block.confidence, block.accuracy, strict=True)
              if c is not None and a is not None]
    ece = "—" if block.ece is None else f"{block.ece:.3f}"
    if points:
        x, y = zip(*points, strict=True)
        top.plot(x, y, "o-", ms=3, color=colour, label=f"{name} (ECE {ece})")
    width = (edges[1] - edges[0]) / (of + 1)
    left = edges[:-1] + width * (index + 0.5)
    counts = np.asarray(block.count, dtype=float)
    if counts.any():
        bottom.bar(left, counts, width=width, align="edge", color=colour)
        bottom.set_yscale("log")
        bottom.set_ylim(bottom=0.8)  # a bin of one pair still shows
        bottom.yaxis.set_minor_formatter(NullFormatter())


def write_png(fig: Figure, out: Path) -> Path:
    """Render ``fig`` to ``out`` at :data:`DPI`, atomically (a temporary file, then a
    rename), creating its folder; returns ``out``."""
    FigureCanvasAgg(fig)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{uuid.uuid4().hex}.tmp")
    try:
        fig.savefig(tmp, format="png", dpi=DPI)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out

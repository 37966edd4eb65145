"""Social-GAN windowing of one recording into prediction instances.

This reproduces ``TrajectoryDataset`` of Social-GAN (agrimgupta92/sgan,
``sgan/data/trajectories.py``), the loader behind the published ETH/UCY numbers:

- It works per file. The windows are ``seq_len = history + future`` consecutive entries of
  the file's sorted *distinct* frame ids, starting at every ``stride``-th of them (its
  ``skip``, default 1); the spacing of those frame ids is not looked at.
- A pedestrian gives an instance for a window only when its first and last observation in
  the window are the window's first and last frame, i.e. it is present throughout.
- A window is kept only when it holds more than ``min_ped`` = 1 such pedestrians, so
  windows with a single complete pedestrian are dropped (``min_pedestrians = 2`` here).
  The dropped instances are counted and reported.
- Instances of a window are ordered by pedestrian id; windows by start frame.

Tracks must be unbroken (the published files are): Social-GAN crashes on a pedestrian
missing from a frame where others are annotated, and here that is an error naming the
line. Where *nobody* is annotated for a while (the frame ids of a file have gaps),
Social-GAN's sliding over distinct frame ids would join a track across the gap; with
``frame_step`` set (default 10, the files' spacing), a track's consecutive frame ids must
be exactly ``frame_step`` apart instead, so every window spans 0.4 s per step. On the
published files both give the same instances, because every track is unbroken;
``frame_step=None`` restores Social-GAN's rule for other data.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from benchmark.data.eth_ucy.folds import FRAME_STEP, FUTURE_STEPS, HISTORY_STEPS, MIN_PEDESTRIANS
from benchmark.data.eth_ucy.reader import Recording
from benchmark.errors import DatasetError
from benchmark.protocol import NDArrayI64


@dataclass(frozen=True)
class WindowOptions:
    """How instances are cut; all of it is recorded in the manifest's builder options.

    Attributes:
        history_steps: observed steps per instance (default: the protocol's,
            :mod:`benchmark.data.eth_ucy.folds`).
        future_steps: predicted steps per instance (default: the protocol's).
        stride: windows start at every ``stride``-th distinct frame id (Social-GAN's skip).
        min_pedestrians: fewest complete pedestrians a window needs to be kept (Social-GAN:
            more than ``min_ped`` = 1, so 2); 1 keeps every window.
        frame_step: required frame-id spacing within a track, or None for Social-GAN's
            sliding over distinct frame ids regardless of their spacing.
    """

    history_steps: int = HISTORY_STEPS
    future_steps: int = FUTURE_STEPS
    stride: int = 1
    min_pedestrians: int = MIN_PEDESTRIANS
    frame_step: int | None = FRAME_STEP

    def __post_init__(self) -> None:
        for field in ("history_steps", "future_steps", "stride", "min_pedestrians"):
            if getattr(self, field) < 1:
                raise DatasetError(f"window option {field} must be at least 1")
        if self.history_steps < 2:
            raise DatasetError("window option history_steps must be at least 2")
        if self.frame_step is not None and self.frame_step < 1:
            raise DatasetError("window option frame_step must be at least 1 (or None)")

    @property
    def length(self) -> int:
        return self.history_steps + self.future_steps

    def as_manifest(self) -> dict[str, Any]:
        return {"windowing": "social-gan", **asdict(self)}


@dataclass(frozen=True)
class Windows:
    """The instances of one recording.

    Attributes:
        rows: (N, history + future) rows of the recording's arrays, one instance per row,
            in time order.
        dropped_sparse: instances dropped because their window had fewer than
            ``min_pedestrians`` complete pedestrians.
    """

    rows: NDArrayI64
    dropped_sparse: int


def track_order(rec: Recording, frame_step: int | None) -> NDArrayI64:
    """(M,) rows of ``rec`` sorted by pedestrian, then frame; raises on a broken track."""
    order = np.lexsort((rec.frame_id, rec.ped_id))
    ped, frame = rec.ped_id[order], rec.frame_id[order]
    same = ped[1:] == ped[:-1]
    _raise_first(rec, order, same & (frame[1:] == frame[:-1]),
                 "appears twice in frame {b} (lines {la} and {lb}); remove one of the lines")
    if frame_step is None:
        index = np.searchsorted(np.unique(rec.frame_id), frame)
        broken = same & (np.diff(index) != 1)
        problem = ("jumps from frame {a} (line {la}) to frame {b}, skipping frames where "
                   "others are annotated; every track must be unbroken: give each piece its "
                   "own ped_id")
    else:
        broken = same & (np.diff(frame) != frame_step)
        problem = ("jumps from frame {a} (line {la}) to frame {b}, expected frame "
                   "{a_next}; every track must be unbroken: give each piece its own ped_id, "
                   "or build with frame_step=None to slide over distinct frame ids as "
                   "Social-GAN does")
    _raise_first(rec, order, broken, problem, frame_step or 0)
    return order


def _raise_first(
    rec: Recording, order: NDArrayI64, bad: np.ndarray, problem: str, step: int = 0
) -> None:
    hits = np.flatnonzero(bad)
    if not len(hits):
        return
    before, after = order[hits[0]], order[hits[0] + 1]
    a, b = rec.frame_id[before], rec.frame_id[after]
    detail = problem.format(a=a, b=b, la=rec.line[before], lb=rec.line[after], a_next=a + step)
    raise DatasetError(f"{rec.name}, line {rec.line[after]}: pedestrian {rec.ped_id[after]} "
                       f"{detail}")


def cut_windows(rec: Recording, options: WindowOptions) -> Windows:
    """The Social-GAN instances of one recording (see the module docstring)."""
    order = track_order(rec, options.frame_step)
    ped = rec.ped_id[order]
    start_index = np.searchsorted(np.unique(rec.frame_id), rec.frame_id[order])
    track_start = np.flatnonzero(np.r_[True, ped[1:] != ped[:-1]])
    track_end = np.r_[track_start[1:], len(order)]
    remaining = np.repeat(track_end, np.diff(np.r_[track_start, len(order)])) - np.arange(
        len(order)
    )
    starts = np.flatnonzero(
        (remaining >= options.length) & (start_index % options.stride == 0)
    )
    per_window = np.bincount(start_index[starts])
    dense = per_window[start_index[starts]] >= options.min_pedestrians
    kept = starts[dense]
    kept = kept[np.lexsort((ped[kept], start_index[kept]))]
    rows = order[kept[:, None] + np.arange(options.length)]
    return Windows(rows=rows.astype(np.int64), dropped_sparse=int((~dense).sum()))

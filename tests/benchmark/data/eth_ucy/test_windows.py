"""ETH/UCY windowing (:mod:`benchmark.data.eth_ucy.windows`) on small recordings read by
:func:`~benchmark.data.eth_ucy.read_recording`: Social-GAN's windows, the pedestrians each
keeps, stride, frame-id gaps and instance order. The recording writers here also serve the
builder's tests (``test_builder.py``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from benchmark.data.eth_ucy import WindowOptions, cut_windows, read_recording
from benchmark.errors import DatasetError

# --- small synthetic recordings -----------------------------------------------------------


def walker(ped: int, first_frame: int, steps: int, *, y: float = 0.0, step: int = 10):
    """Rows of one pedestrian walking along x at 1 m per frame step."""
    return [(first_frame + step * i, ped, float(i) + 0.25 * ped, y) for i in range(steps)]


def write_rows(path: Path, rows, *, ints: bool = False) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = sorted(rows, key=lambda r: (r[0], r[1]))
    fmt = "{:.0f}\t{:.1f}\t{}\t{}\n" if ints else "{:.1f}\t{:.1f}\t{}\t{}\n"
    path.write_text("".join(fmt.format(*r) for r in rows))
    return path


def two_walkers(frames: int = 25):
    return walker(1, 0, frames) + walker(2, 0, frames, y=1.0)


# --- windowing on small recordings -----------------------------------------------------------


def test_two_complete_pedestrians_give_one_instance_per_window_each(tmp_path):
    rec = read_recording(write_rows(tmp_path / "a.txt", two_walkers(25)), "a.txt")
    windows = cut_windows(rec, WindowOptions())
    # 25 frames hold 6 windows of 20; each window has both pedestrians.
    assert windows.rows.shape == (12, 20)
    assert windows.dropped_sparse == 0
    first = windows.rows[:2]
    np.testing.assert_array_equal(rec.ped_id[first[:, 0]], [1, 2])
    np.testing.assert_array_equal(rec.frame_id[first[0]], np.arange(0, 200, 10))


def test_windows_with_a_single_complete_pedestrian_are_dropped_and_counted(tmp_path):
    rows = walker(1, 0, 30) + walker(2, 0, 22, y=1.0)  # ped 2 leaves after 22 frames
    rec = read_recording(write_rows(tmp_path / "a.txt", rows), "a.txt")
    windows = cut_windows(rec, WindowOptions())
    # Windows 0-2 hold both; windows 3-10 only ped 1 (Social-GAN needs more than one).
    assert len(windows.rows) == 6
    assert windows.dropped_sparse == 8
    keep_all = cut_windows(rec, WindowOptions(min_pedestrians=1))
    assert len(keep_all.rows) == 14 and keep_all.dropped_sparse == 0


def test_stride_starts_windows_at_every_nth_distinct_frame(tmp_path):
    rec = read_recording(write_rows(tmp_path / "a.txt", two_walkers(25)), "a.txt")
    windows = cut_windows(rec, WindowOptions(stride=2))
    np.testing.assert_array_equal(np.unique(rec.frame_id[windows.rows[:, 0]]), [0, 20, 40])


def test_frame_id_gap_joins_windows_only_with_social_gan_spacing_rule(tmp_path):
    # Nobody is annotated in frames 100-190: both tracks jump from frame 90 to 200.
    rows = [r for r in two_walkers(30) if not 100 <= r[0] < 200]
    rec = read_recording(write_rows(tmp_path / "gap.txt", rows), "gap.txt")
    joined = cut_windows(rec, WindowOptions(frame_step=None))
    assert len(joined.rows) == 2  # 20 distinct frame ids spanning 0..290
    np.testing.assert_array_equal(np.diff(rec.frame_id[joined.rows[0]]).max(), 110)
    message = r"gap\.txt, line 21: pedestrian 1 jumps from frame 90 \(line 19\) to frame 200"
    with pytest.raises(DatasetError, match=message + ", expected frame 100"):
        cut_windows(rec, WindowOptions())


def test_instances_are_ordered_by_window_then_pedestrian(tmp_path):
    rows = walker(7, 0, 21) + walker(3, 0, 21, y=2.0) + walker(5, 10, 21, y=4.0)
    rec = read_recording(write_rows(tmp_path / "a.txt", rows), "a.txt")
    windows = cut_windows(rec, WindowOptions(min_pedestrians=1))
    starts = list(zip(rec.frame_id[windows.rows[:, 0]], rec.ped_id[windows.rows[:, 0]],
                      strict=True))
    assert starts == [(0, 3), (0, 7), (10, 3), (10, 5), (10, 7), (20, 5)]

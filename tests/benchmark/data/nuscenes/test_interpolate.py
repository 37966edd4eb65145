"""2 Hz -> 10 Hz interpolation and the grids of both anchor modes."""

from __future__ import annotations

import numpy as np
import pytest

from benchmark.data.nuscenes.geometry import quaternion_from_yaw, quaternion_yaw
from benchmark.data.nuscenes.interpolate import (
    GRID_STEP_US,
    Boxes,
    Keyframes,
    anchored_grid,
    full_grid,
    keyframe_anchors,
)

# Irregular keyframe times, as in nuScenes (about 0.5 s apart with jitter), microseconds.
TIMES_US = np.array([0, 480_000, 1_010_000, 1_495_000, 2_020_000, 2_500_000, 3_010_000,
                     3_490_000, 4_000_000, 4_530_000], dtype=np.int64)


def linear_keys(times_us=TIMES_US, velocity=(1.3, -0.4, 0.0), yaw=0.7, sizes=None) -> Keyframes:
    t = times_us / 1e6
    centres = np.array([5.0, 2.0, 0.9]) + t[:, None] * np.array(velocity)
    rotations = np.tile(quaternion_from_yaw(yaw), (len(t), 1))
    sizes = np.tile([0.6, 0.7, 1.8], (len(t), 1)) if sizes is None else sizes
    return Keyframes(times_us, Boxes(centres, sizes, rotations))


def test_linear_motion_and_constant_yaw_are_exact() -> None:
    keys = linear_keys()
    grid = full_grid(TIMES_US)
    boxes = keys.interpolate(grid)
    expected = np.array([5.0, 2.0, 0.9]) + (grid / 1e6)[:, None] * np.array([1.3, -0.4, 0.0])
    np.testing.assert_allclose(boxes.centres, expected, atol=1e-12)
    np.testing.assert_allclose(quaternion_yaw(boxes.rotations), 0.7, atol=1e-12)


def test_keyframe_times_return_the_annotation_exactly() -> None:
    keys = linear_keys()
    boxes = keys.interpolate(TIMES_US)
    assert np.array_equal(boxes.centres, keys.boxes.centres)
    assert np.array_equal(boxes.rotations, keys.boxes.rotations)


def test_rotation_interpolates_across_plus_minus_pi() -> None:
    times = np.array([0, 500_000], dtype=np.int64)
    rotations = quaternion_from_yaw(np.radians([170.0, -170.0]))
    keys = Keyframes(times, Boxes(np.zeros((2, 3)), np.ones((2, 3)), rotations))
    yaw = quaternion_yaw(keys.interpolate(np.array([250_000])).rotations)
    assert np.cos(yaw[0] - np.pi) == pytest.approx(1.0, abs=1e-12)


def test_size_comes_from_the_nearer_keyframe() -> None:
    sizes = np.array([[0.5, 0.5, 1.6], [0.7, 0.7, 1.8]])
    keys = linear_keys(TIMES_US[:2], sizes=sizes)
    boxes = keys.interpolate(np.array([100_000, 240_000, 300_000]))
    np.testing.assert_array_equal(boxes.sizes, sizes[[0, 0, 1]])  # 240 ms is the exact middle


def test_no_extrapolation() -> None:
    keys = linear_keys()
    with pytest.raises(ValueError, match="outside the annotated span"):
        keys.interpolate(np.array([TIMES_US[-1] + 1]))
    with pytest.raises(ValueError, match="outside the annotated span"):
        keys.interpolate(np.array([-1]))


def test_full_grid_spans_first_to_last_annotation_in_tenths() -> None:
    grid = full_grid(TIMES_US)
    assert grid[0] == 0 and grid[-1] == 4_500_000 and len(grid) == 46
    assert np.all(np.diff(grid) == GRID_STEP_US)


def test_keyframe_anchors_need_history_and_future_inside_the_span() -> None:
    times = 500_000 * np.arange(12, dtype=np.int64) + np.array([0, 10, -10] * 4) * 1000
    anchors = keyframe_anchors(times, history_steps=10, future_steps=30)
    t0 = times[anchors]
    assert np.all(t0 - 900_000 >= times[0]) and np.all(t0 + 3_000_000 <= times[-1])
    rejected = np.setdiff1d(np.arange(len(times)), anchors)
    assert np.all((times[rejected] - 900_000 < times[0])
                  | (times[rejected] + 3_000_000 > times[-1]))
    grid = anchored_grid(int(t0[0]), 10, 30)
    assert grid[9] == t0[0] and len(grid) == 40
    assert grid[0] == t0[0] - 900_000 and grid[-1] == t0[0] + 3_000_000


def test_history_up_to_a_keyframe_ignores_later_annotations() -> None:
    keys = linear_keys()
    k = 4
    history = anchored_grid(int(TIMES_US[k]), 10, 30)[:10]
    changed = Boxes(keys.boxes.centres.copy(), keys.boxes.sizes.copy(),
                    keys.boxes.rotations.copy())
    changed.centres[k + 1 :] += 7.0
    changed.rotations[k + 1 :] = quaternion_from_yaw(-2.0)
    changed.sizes[k + 1 :] *= 3
    a = keys.interpolate(history)
    b = Keyframes(TIMES_US, changed).interpolate(history)
    for field in ("centres", "sizes", "rotations"):
        assert np.array_equal(getattr(a, field), getattr(b, field))

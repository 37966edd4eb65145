"""Tracks and prediction instances from kept views."""

from __future__ import annotations

import numpy as np

from benchmark.data.nuscenes.plan import plan_tracks

H, T = 10, 30


def table(kept_by_block: dict[tuple[int, int], np.ndarray]):
    """The candidate-view table of blocks (window, camera) -> (G,) kept mask."""
    window, camera, step, kept = [], [], [], []
    for (w, c), mask in kept_by_block.items():
        window.append(np.full(len(mask), w))
        camera.append(np.full(len(mask), c))
        step.append(np.arange(len(mask)))
        kept.append(np.asarray(mask, dtype=bool))
    return tuple(np.concatenate(x) for x in (window, camera, step, kept))


def plan(kept_by_block, window_steps, stride=1):
    w, c, s, k = table(kept_by_block)
    return plan_tracks(w, c, s, k, np.asarray(window_steps), history_steps=H, future_steps=T,
                       stride=stride), (w, c, s)


def test_one_run_gives_every_step_with_history_and_future() -> None:
    p, (_, _, step) = plan({(0, 0): np.ones(60, bool)}, [60])
    assert p.num_tracks == 1
    assert step[p.t0_rows].tolist() == list(range(9, 30))  # 60 steps - 30 future - 1
    assert np.array_equal(step[p.history_rows[0]], np.arange(10))
    assert p.needed_rows().tolist() == list(range(30))


def test_a_gap_splits_tracks_and_short_runs_are_dropped() -> None:
    kept = np.ones(60, bool)
    kept[15] = False
    p, (_, _, step) = plan({(0, 0): kept}, [60])
    # Steps 0-14 hold t0 = 9..14; steps 16-59 hold t0 = 25..29.
    assert step[p.t0_rows].tolist() == [9, 10, 11, 12, 13, 14, 25, 26, 27, 28, 29]
    assert p.num_tracks == 2
    kept[5] = False  # now 6..14 is too short for a 10-step history
    p, (_, _, step) = plan({(0, 0): kept}, [60])
    assert step[p.t0_rows].tolist() == [25, 26, 27, 28, 29] and p.num_tracks == 1


def test_cameras_and_windows_never_join_runs() -> None:
    p, (w, c, _) = plan({(0, 0): np.ones(45, bool), (0, 1): np.ones(45, bool),
                         (1, 0): np.ones(45, bool)}, [45, 45])
    assert p.num_tracks == 3
    assert len(p.t0_rows) == 3 * 6
    for track in range(3):
        rows = p.history_rows[p.instance_track == track]
        assert len(set(zip(w[rows].ravel(), c[rows].ravel(), strict=True))) == 1


def test_stride_is_aligned_on_the_window_grid() -> None:
    kept = np.ones(80, bool)
    p, (_, _, step) = plan({(0, 0): kept}, [80], stride=4)
    assert step[p.t0_rows].tolist() == [9, 13, 17, 21, 25, 29, 33, 37, 41, 45, 49]
    kept[:3] = False  # the track now starts at step 3; aligned t0s stay where they were
    p, (_, _, step) = plan({(0, 0): kept}, [80], stride=4)
    assert step[p.t0_rows].tolist() == [13, 17, 21, 25, 29, 33, 37, 41, 45, 49]


def test_removing_views_only_removes_instances() -> None:
    rng = np.random.default_rng(0)
    for stride in (1, 3, 7):
        kept = rng.random(300) < 0.97
        before, (w, c, s) = plan({(0, 0): kept[:150], (0, 1): kept[150:]}, [150], stride)
        fewer = kept & (rng.random(300) < 0.9)
        after, _ = plan({(0, 0): fewer[:150], (0, 1): fewer[150:]}, [150], stride)
        assert set(after.t0_rows) <= set(before.t0_rows)
        assert set(after.needed_rows()) <= set(before.needed_rows())


def test_keyframe_windows_need_all_history_views() -> None:
    # Causal windows: H view steps, H + T grid steps; one instance at step H - 1 or none.
    full = np.ones(H, bool)
    holed = full.copy()
    holed[3] = False
    p, (w, _, step) = plan({(0, 0): full, (1, 0): holed, (2, 0): full}, [H + T] * 3)
    assert w[p.t0_rows].tolist() == [0, 2]
    assert step[p.t0_rows].tolist() == [H - 1, H - 1]
    assert p.num_tracks == 2


def test_nothing_kept() -> None:
    p, _ = plan({(0, 0): np.zeros(50, bool)}, [50])
    assert p.num_tracks == 0 and p.history_rows.shape == (0, H)

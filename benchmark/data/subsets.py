"""Evaluation subsets of a test split (DESIGN §2).

motion-changes: the instances whose constant-velocity ADE over the full future is at least
``threshold_m``, plus an equal number drawn at random (fixed seed, without replacement) from
the remaining instances; when fewer remain, all of them. Constant velocity uses the last two
history positions, as the ``cv`` predictor does.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from benchmark.protocol import NDArrayF64, NDArrayI64

MOTION_CHANGE_THRESHOLD_M = 0.5
MOTION_CHANGE_SEED = 0


def constant_velocity_ade(
    history: NDArrayF64, future: NDArrayF64, timestamps: NDArrayF64, future_timestamps: NDArrayF64
) -> NDArrayF64:
    """(N,) ADE of constant-velocity extrapolation over the whole future.

    Args:
        history: (N, H, 2) positions in metres, last row t0.
        future: (N, T, 2) true future positions in metres.
        timestamps: (H,) seconds relative to t0.
        future_timestamps: (T,) seconds after t0.
    """
    velocity = (history[:, -1] - history[:, -2]) / (timestamps[-1] - timestamps[-2])
    predicted = history[:, -1, None, :] + velocity[:, None, :] * future_timestamps[None, :, None]
    return np.linalg.norm(predicted - future, axis=-1).mean(axis=1)


def motion_changes(
    history: NDArrayF64,
    future: NDArrayF64,
    timestamps: NDArrayF64,
    future_timestamps: NDArrayF64,
    *,
    threshold_m: float = MOTION_CHANGE_THRESHOLD_M,
    seed: int = MOTION_CHANGE_SEED,
) -> tuple[NDArrayI64, int]:
    """Sorted row indices of the motion-changes subset and how many of them are changes."""
    ade = constant_velocity_ade(history, future, timestamps, future_timestamps)
    changes = np.flatnonzero(ade >= threshold_m)
    rest = np.flatnonzero(ade < threshold_m)
    rng = np.random.default_rng(seed)
    drawn = rng.choice(rest, size=min(len(changes), len(rest)), replace=False)
    return np.sort(np.concatenate([changes, drawn])).astype(np.int64), int(len(changes))


def motion_changes_set(
    history: NDArrayF64, future: NDArrayF64, timestamps: NDArrayF64, future_timestamps: NDArrayF64
) -> tuple[NDArrayI64, dict[str, Any]]:
    """The motion-changes set of a test split at the fixed threshold and seed: its sorted rows
    and the definition a manifest stores for it (threshold, seed, number of changes)."""
    rows, changes = motion_changes(history, future, timestamps, future_timestamps,
                                   threshold_m=MOTION_CHANGE_THRESHOLD_M, seed=MOTION_CHANGE_SEED)
    return rows, {"cv_ade_threshold_m": MOTION_CHANGE_THRESHOLD_M, "seed": MOTION_CHANGE_SEED,
                  "changes": changes}

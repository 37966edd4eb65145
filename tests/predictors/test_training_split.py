"""The training contract is complete: every built-in predictor that learns trains on a split
that implements :class:`benchmark.protocol.TrainingSplit` and nothing more, and forecasts
validly afterwards.

:class:`ProtocolSplit` has exactly the protocol's members (a test checks it against the
protocol's declarations) and slots, so reading anything else of it (``instance_ids``,
``subset``, ``dataset``, ...) raises AttributeError and fails the fit. Training uses the
few epochs of the conformance test's tiny options and small images: what is checked is
what a predictor reads, not how well it learns.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from benchmark import registry
from benchmark.protocol import (
    History,
    NDArrayF32,
    NDArrayF64,
    NDArrayI64,
    NDArrayU8,
    TrainingSplit,
    is_trainable,
    validate_forecast,
)
from tests.helpers import random_walks
from tests.predictors.test_conformance import TINY_OPTIONS

HISTORY_STEPS, FUTURE_STEPS, RATE_HZ, CROP_SIZE = 10, 30, 10.0, 16
#: The conformance test's tiny options, and smaller images for app_net: its CNN dominates
#: the fit (24 pixels instead of 40 take it from about 10 s to 3 s).
OPTIONS = {**TINY_OPTIONS, "app_net": {**TINY_OPTIONS["app_net"], "image_size": 24}}
#: The built-in predictors that learn; the test fails if one of them is not among those fitted.
TRAINABLE = {"dipa", "app_pose", "app_net"}


def protocol_members() -> set[str]:
    """The attributes and methods :class:`TrainingSplit` declares."""
    declared = set(TrainingSplit.__annotations__)
    declared |= {name for name, value in vars(TrainingSplit).items()
                 if callable(value) and (not name.startswith("_") or name == "__len__")}
    return declared - {"_is_protocol"}


class ProtocolSplit:
    """N random-walk instances with one random crop, keypoints and camera view per history
    frame; only the members of :class:`TrainingSplit`."""

    __slots__ = ("name", "timestamps", "future_timestamps", "history", "future", "crop_index",
                 "_crops", "_keypoints", "_views")

    def __init__(self, name: str, n: int, rng: np.random.Generator) -> None:
        dt = 1.0 / RATE_HZ
        walks = random_walks(n, HISTORY_STEPS + FUTURE_STEPS, rng, dt=dt)
        self.name = name
        self.timestamps: NDArrayF64 = np.arange(1 - HISTORY_STEPS, 1) * dt
        self.future_timestamps: NDArrayF64 = np.arange(1, FUTURE_STEPS + 1) * dt
        self.history: NDArrayF64 = walks[:, :HISTORY_STEPS].copy()
        self.future: NDArrayF64 = walks[:, HISTORY_STEPS:].copy()
        frames = n * HISTORY_STEPS
        self.crop_index: NDArrayI64 = np.arange(frames, dtype=np.int64).reshape(n, HISTORY_STEPS)
        self._crops: NDArrayU8 = rng.integers(0, 256, size=(frames, CROP_SIZE, CROP_SIZE, 3),
                                              dtype=np.uint8)
        self._keypoints: NDArrayF32 = rng.random((frames, 17, 3), dtype=np.float32)
        self._views: NDArrayF64 = np.concatenate(
            [rng.uniform(-30, 30, size=(frames, 2)), rng.uniform(-np.pi, np.pi, (frames, 1))],
            axis=1)

    def __len__(self) -> int:
        return len(self.history)

    def batches(self, batch_size: int, *, inputs: frozenset[str] = frozenset({"positions"}),
                shuffle: bool = False, seed: int = 0) -> Iterator[tuple[History, NDArrayF64]]:
        order = np.random.default_rng(seed).permutation(len(self)) if shuffle \
            else np.arange(len(self))
        for start in range(0, len(order), batch_size):
            rows = order[start : start + batch_size]
            index = self.crop_index[rows]
            yield History(
                positions=self.history[rows], timestamps=self.timestamps,
                future_timestamps=self.future_timestamps,
                crops=self._crops[index] if "crops" in inputs else None,
                keypoints=self._keypoints[index] if "keypoints" in inputs else None,
                views=self._views[index] if "views" in inputs else None,
                instance_ids=rows.astype(np.int64),
            ), self.future[rows]

    def crop_table(self) -> tuple[NDArrayI64, NDArrayU8]:
        return self.crop_index, self._crops


def public_members(cls: type) -> set[str]:
    return {name for name in (*cls.__slots__, *vars(cls))
            if not name.startswith("_") or name == "__len__"}


def test_the_fake_split_implements_the_protocol_and_nothing_more() -> None:
    assert public_members(ProtocolSplit) == protocol_members()
    split = ProtocolSplit("train", 4, np.random.default_rng(0))
    for undeclared in ("instance_ids", "pedestrian_ids", "track_ids", "subset", "dataset"):
        with pytest.raises(AttributeError):
            getattr(split, undeclared)


def test_the_built_in_trainable_predictors_are_all_fitted() -> None:
    assert TRAINABLE <= set(registry.names(builtin_only=True))


@pytest.mark.parametrize("name", registry.names(builtin_only=True))
def test_fits_on_a_split_of_only_the_protocol(name: str) -> None:
    _, predictor = registry.create(name, OPTIONS.get(name, {}), builtin_only=True)
    if not is_trainable(predictor):
        assert name not in TRAINABLE
        pytest.skip(f"predictor {name!r} does not train")
    rng = np.random.default_rng(0)
    train, val, test = (ProtocolSplit(split, n, rng)
                        for split, n in (("train", 32), ("val", 16), ("test", 8)))
    predictor.fit(train, val, seed=0, progress=False)
    history, _ = next(test.batches(len(test), inputs=frozenset(predictor.inputs)))
    forecast = validate_forecast(predictor.predict(history), history, name)
    assert forecast.means.shape[::2] == (len(test), FUTURE_STEPS)

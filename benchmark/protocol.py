"""The one contract between the harness and predictors.

A predictor receives a :class:`History` (a batch of prediction instances) and returns a
:class:`Forecast` (a Gaussian mixture per instance and future step). Predictors import
only from this module; the harness never imports a predictor module directly.

Units: positions in world metres on the ground plane, times in seconds relative to the
prediction time t0 (the last history step), covariances in square metres.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from benchmark.errors import PedbenchError

NDArrayF64 = NDArray[np.float64]
NDArrayF32 = NDArray[np.float32]
NDArrayI64 = NDArray[np.int64]
NDArrayU8 = NDArray[np.uint8]

#: Names a predictor may list in ``inputs``.
INPUT_NAMES = frozenset({"positions", "crops", "keypoints", "views"})
#: Most modes a forecast may have.
MAX_MODES = 10
#: Tolerance on the sum of each row of mode weights.
WEIGHT_SUM_TOLERANCE = 1e-6
#: Largest distance of a predicted mean from the instance's last history position, metres:
#: beyond it a forecast is a bug (a unit or frame mistake), and its squared errors would
#: overflow the metrics rather than score.
MAX_FORECAST_DISTANCE_M = 1e6
#: Range of a covariance's variances, m²: below (a standard deviation under a micrometre) or
#: above (over a thousand kilometres) the NLL is dominated by floating-point overflow.
VARIANCE_RANGE_M2 = (1e-12, 1e12)


@dataclass(frozen=True)
class History:
    """One batch of B prediction instances with H history steps.

    Attributes:
        positions: (B, H, 2) world positions in metres; the last row is t0.
        timestamps: (H,) seconds relative to t0 (..., -0.1, 0.0).
        future_timestamps: (T,) seconds after t0 that the forecast must cover (0.1 ... 3.0).
        crops: (B, H, S, S, 3) RGB uint8 image crops, or None unless the predictor asks for
            ``"crops"``.
        keypoints: (B, H, 17, 3) COCO-17 keypoints: x, y in [0, 1] crop coordinates and a
            score, or None unless the predictor asks for ``"keypoints"``.
        views: (B, H, 3) the camera that took each crop: its x, y in world metres and the
            world bearing (radians, 0 = +x, counter-clockwise) of its ray through the crop
            centre, or None unless the predictor asks for ``"views"``. A crop shows which way
            a person faces in the image; with the view that becomes a world direction.
        instance_ids: (B,) dataset-wide prediction-instance ids.
    """

    positions: NDArrayF64
    timestamps: NDArrayF64
    future_timestamps: NDArrayF64
    crops: NDArrayU8 | None
    keypoints: NDArrayF32 | None
    instance_ids: NDArrayI64
    views: NDArrayF64 | None = None

    @property
    def batch_size(self) -> int:
        return int(self.positions.shape[0])


@dataclass(frozen=True)
class Forecast:
    """A K-component Gaussian mixture per instance and future step.

    Attributes:
        means: (B, K, T, 2) world positions in metres.
        covariances: (B, K, T, 2, 2) symmetric positive-definite covariances in m², or None.
        weights: (B, K) non-negative mode weights; each row sums to 1.

    A forecast with K = 1 and no covariances is *unimodal* and is scored with RMS, ADE and
    FDE only.
    """

    means: NDArrayF64
    covariances: NDArrayF64 | None
    weights: NDArrayF64

    @property
    def num_modes(self) -> int:
        return int(self.means.shape[1])

    @property
    def is_unimodal(self) -> bool:
        return self.num_modes == 1 and self.covariances is None


@runtime_checkable
class Predictor(Protocol):
    """What every predictor provides. Optionally also ``parameter_count`` (an int: its
    learned parameters, once trained), which records and submissions state."""

    #: Subset of :data:`INPUT_NAMES`; crops and keypoints are loaded only when listed.
    inputs: frozenset[str]

    def predict(self, history: History) -> Forecast: ...


class TrainingSplit(Protocol):
    """The view of a dataset split that :meth:`TrainablePredictor.fit` receives: all a
    predictor may read of it. Its N instances are in one fixed order, the order of
    ``batches(shuffle=False)``; the whole-split arrays are in that order too."""

    #: Name of the split: "train", "val" or "test".
    name: str
    #: (H,) history timestamps relative to t0, seconds.
    timestamps: NDArrayF64
    #: (T,) future timestamps after t0, seconds.
    future_timestamps: NDArrayF64
    #: (N, H, 2) every instance's history positions, world metres; the last row is t0.
    history: NDArrayF64
    #: (N, T, 2) every instance's future positions, world metres.
    future: NDArrayF64
    #: (N, H) row of each history frame's crop in ``crop_table()``'s crops, -1 for a frame
    #: without one (every frame of a dataset without crops).
    crop_index: NDArrayI64

    def __len__(self) -> int: ...

    def batches(
        self,
        batch_size: int,
        *,
        inputs: frozenset[str] = frozenset({"positions"}),
        shuffle: bool = False,
        seed: int = 0,
    ) -> Iterator[tuple[History, NDArrayF64]]:
        """Yield (history, future) pairs; future is (B, T, 2) world metres."""
        ...

    def crop_table(self) -> tuple[NDArrayI64, NDArrayU8]:
        """(N, H) row of each history frame's crop, and the (M, S, S, 3) RGB crop array those
        rows index (a memory map). Overlapping windows share crops: a predictor that encodes
        images can read and encode each distinct crop once."""
        ...


@runtime_checkable
class TrainablePredictor(Predictor, Protocol):
    """A predictor that learns. The harness calls ``fit`` when no checkpoint exists for the
    dataset, options and seed.

    ``fit`` may also accept ``workdir: Path`` (a folder the harness keeps between runs, for
    resuming an interrupted training) and ``required: Mapping[str, Path]``; the harness
    passes each only when the signature names it.

    A predictor that builds on another one's training declares it in ``requires``
    (:func:`requirements`): a mapping from the required predictor's registered name to the
    options it must be created with, e.g. ``{"dipa": {...}}`` for a network that warm-starts
    from DiPA. The harness trains each required predictor first, on the same dataset with
    the same seed and those options, and passes ``required={name: checkpoint folder}`` to
    ``fit``; the predictor loads what it needs from there with the required predictor's own
    ``load``. No predictor looks for another's checkpoint in the harness's folders.
    """

    def fit(self, train: TrainingSplit, val: TrainingSplit, *, seed: int, progress: bool) -> None:
        ...

    def save(self, directory: Path) -> None: ...

    def load(self, directory: Path) -> None: ...


class ForecastError(PedbenchError, ValueError):
    """A forecast breaks the protocol. The message names the predictor, the first offending
    instance id, what was expected and what arrived."""


class PredictorError(PedbenchError):
    """Base of the errors a predictor raises for its user: a bad option, training that
    cannot go on, an unusable checkpoint or history. The command line prints them as one
    sentence, like the harness's own; a predictor package derives its errors from this one
    and needs nothing else from pedbench."""


def is_trainable(predictor: object) -> bool:
    """True when ``predictor`` implements fit, save and load."""
    return all(callable(getattr(predictor, name, None)) for name in ("fit", "save", "load"))


def requirements(predictor: object) -> dict[str, dict[str, Any]]:
    """The predictor's ``requires``: required predictor name -> the options to create it
    with; ``{}`` when it declares none. A malformed declaration raises PredictorError."""
    declared = getattr(predictor, "requires", None) or {}
    if not isinstance(declared, Mapping) or not all(
            isinstance(k, str) and isinstance(v, Mapping) for k, v in declared.items()):
        raise PredictorError(
            f"predictor {type(predictor).__name__}: requires must map predictor names to "
            f"option dicts, got {declared!r}")
    return {name: dict(options) for name, options in declared.items()}


def validate_forecast(forecast: object, history: History, predictor_name: str, *,
                      subject: str | None = None) -> Forecast:
    """Check ``forecast`` against ``history`` and DESIGN §3; return it unchanged or raise.

    Nothing is reshaped, renormalised or clipped. A message opens with ``subject`` when
    given (e.g. "forecast file 'f.npz'", whose ids are not the dataset's), else with
    "predictor '<predictor_name>'", and names ``history.instance_ids[row]`` of the first
    offending row.
    """
    checker = _ForecastChecker(subject or f"predictor {predictor_name!r}", history)
    if not isinstance(forecast, Forecast):
        checker.fail(None, "a benchmark.protocol.Forecast", type(forecast).__name__)
    checker.check(forecast)
    return forecast


class _ForecastChecker:
    def __init__(self, subject: str, history: History) -> None:
        self.subject = subject
        self.history = history

    def fail(self, row: int | None, expected: str, got: str) -> None:
        where = "" if row is None else f" at instance id {int(self.history.instance_ids[row])}"
        raise ForecastError(
            f"{self.subject}: invalid forecast{where}: expected {expected}, got {got}"
        )

    def check(self, fc: Forecast) -> None:
        batch = self.history.batch_size
        steps = len(self.history.future_timestamps)
        self._check_array("means", fc.means, 4)
        b, k, t, two = fc.means.shape
        if b != batch or t != steps or two != 2 or not 1 <= k <= MAX_MODES:
            self.fail(
                None,
                f"means of shape (B={batch}, K in 1..{MAX_MODES}, T={steps}, 2)",
                f"shape {fc.means.shape}",
            )
        self._check_finite("means", fc.means)
        self._check_reach(fc.means)
        self._check_array("weights", fc.weights, 2)
        if fc.weights.shape != (batch, k):
            self.fail(None, f"weights of shape ({batch}, {k})", f"shape {fc.weights.shape}")
        self._check_finite("weights", fc.weights)
        negative = np.flatnonzero((fc.weights < 0).any(axis=1))
        if negative.size:
            row = int(negative[0])
            self.fail(row, "non-negative weights", f"weights {fc.weights[row].tolist()}")
        sums = fc.weights.sum(axis=1)
        off = np.flatnonzero(np.abs(sums - 1.0) > WEIGHT_SUM_TOLERANCE)
        if off.size:
            row = int(off[0])
            self.fail(
                row,
                f"weights summing to 1 within {WEIGHT_SUM_TOLERANCE:g}",
                f"a sum of {float(sums[row])!r}",
            )
        if fc.covariances is not None:
            self._check_covariances(fc.covariances, (batch, k, steps, 2, 2))

    def _check_array(self, field: str, value: object, ndim: int) -> None:
        if not isinstance(value, np.ndarray):
            self.fail(None, f"{field} as a numpy array", type(value).__name__)
        if not np.issubdtype(value.dtype, np.floating):
            self.fail(None, f"{field} of a floating dtype", f"dtype {value.dtype}")
        if value.ndim != ndim:
            self.fail(None, f"{field} with {ndim} dimensions", f"shape {value.shape}")

    def _check_finite(self, field: str, value: np.ndarray) -> None:
        bad = ~np.isfinite(value.reshape(len(value), -1)).all(axis=1)
        rows = np.flatnonzero(bad)
        if rows.size:
            self.fail(int(rows[0]), f"finite {field}", "NaN or infinity")

    def _check_reach(self, means: np.ndarray) -> None:
        last = np.asarray(self.history.positions, dtype=np.float64)[:, -1]
        far = np.abs(means - last[:, None, None]).max(axis=(1, 2, 3)) > MAX_FORECAST_DISTANCE_M
        rows = np.flatnonzero(far)
        if rows.size:
            row = int(rows[0])
            self.fail(row, f"means within {MAX_FORECAST_DISTANCE_M:g} m of the last history "
                      "position", f"a mean {np.abs(means[row]).max():.3g} m from the origin")

    def _check_covariances(self, cov: object, shape: tuple[int, ...]) -> None:
        self._check_array("covariances", cov, 5)
        if cov.shape != shape:
            self.fail(None, f"covariances of shape {shape}", f"shape {cov.shape}")
        self._check_finite("covariances", cov)
        a, b, c, d = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 0], cov[..., 1, 1]
        scale = np.maximum(np.abs(b), np.abs(c))
        asym = np.abs(b - c) > 1e-9 * np.maximum(scale, 1.0)
        rows = np.flatnonzero(asym.reshape(len(cov), -1).any(axis=1))
        if rows.size:
            row = int(rows[0])
            i = np.argwhere(asym[row])[0]
            self.fail(
                row,
                "symmetric 2x2 covariances",
                f"off-diagonal entries {float(b[row][tuple(i)])!r} and "
                f"{float(c[row][tuple(i)])!r} at mode {i[0]}, step {i[1]}",
            )
        low, high = VARIANCE_RANGE_M2
        absurd = (np.minimum(a, d) < low) & (a > 0) & (d > 0) | (np.maximum(a, d) > high)
        rows = np.flatnonzero(absurd.reshape(len(cov), -1).any(axis=1))
        if rows.size:
            row = int(rows[0])
            i = tuple(np.argwhere(absurd[row])[0])
            self.fail(row, f"variances from {low:g} to {high:g} m²",
                      f"{cov[row][i].tolist()} at mode {i[0]}, step {i[1]}")
        # Sylvester's criterion for a symmetric 2x2 matrix.
        indefinite = (a <= 0) | (a * d - b * c <= 0)
        rows = np.flatnonzero(indefinite.reshape(len(cov), -1).any(axis=1))
        if rows.size:
            row = int(rows[0])
            i = tuple(np.argwhere(indefinite[row])[0])
            self.fail(
                row,
                "positive-definite covariances",
                f"{cov[row][i].tolist()} at mode {i[0]}, step {i[1]}",
            )

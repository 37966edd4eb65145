"""``pedbench score``: a forecast file made by any framework, checked and scored exactly as
a plugin's forecasts are, into an ordinary record.

:func:`score_forecasts` is the library entry point (it writes nothing; ``pedbench
validate`` re-scores submitted files with it): it reads the file
(:mod:`benchmark.exchange.forecast_file`), maps its opaque ids to the test split's rows
(:func:`benchmark.exchange.export.opaque_ids`), checks every forecast with
:func:`benchmark.protocol.validate_forecast` (the plugins' validator, naming the file's
instance ids), and feeds them to :func:`benchmark.runner.scores_of` in the plugin path's
batches and row order, so the same forecasts give the same per-instance values bit for bit
whether a plugin returned them or a file held them. The record says where the forecasts
came from: ``predictor.source`` is ``forecasts``, the distribution ``forecast-file``, the
version the file's SHA-256 (12 digits), the config the file's name and full SHA-256 (under
the keys a submission reads them by), and the inputs what the submitter declares
(pedbench cannot check which inputs another framework used).
"""

from __future__ import annotations

import time
from collections.abc import Collection, Iterator
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from benchmark import __version__, paths, runner
from benchmark.data.format import Dataset, Split
from benchmark.errors import ResultError
from benchmark.exchange.export import opaque_ids
from benchmark.exchange.forecast_file import ForecastFile, ForecastFileError, read_forecast_file
from benchmark.protocol import (
    INPUT_NAMES,
    MAX_MODES,
    Forecast,
    History,
    NDArrayI64,
    validate_forecast,
)
from benchmark.results import (
    FORECASTS,
    DatasetEntry,
    InstanceTable,
    PredictorEntry,
    Record,
    Runtime,
    hardware,
    read_record,
    record_path,
)

#: ``predictor.distribution`` of a record scored from a forecast file.
DISTRIBUTION = "forecast-file"
#: Hex digits of the file's SHA-256 that form ``predictor.version``.
VERSION_DIGITS = 12

#: Keys of a forecast-file record's ``predictor.config``: the forecast file's name and the
#: SHA-256 of its bytes.
FORECASTS_FILE_KEY = "forecasts"
FORECASTS_SHA256_KEY = "forecasts_sha256"


def score_forecasts(path: Path, dataset: Dataset, name: str,
                    inputs: Collection[str] = ("positions",)) -> tuple[Record, InstanceTable]:
    """The record (not yet written: no ``per_instance`` entry) and per-instance table of the
    forecast file at ``path`` on ``dataset``'s test split, under predictor name ``name``
    (checked first, :func:`benchmark.paths.check_name`) with the declared ``inputs``.
    Raises ForecastFileError or ForecastError naming the file, the field and the instance
    id at fault; nothing is reshaped, renormalised or clipped."""
    started = time.perf_counter()
    paths.check_name(name, f"--name {name!r}")
    declared = check_inputs(inputs, dataset)
    dataset.check_readable("test")
    test = dataset.split("test")
    if not len(test):
        raise ForecastFileError(f"dataset {dataset.name!r} has no test instances to score "
                                f"{path} on")
    file = read_forecast_file(Path(path))
    rows = _dataset_rows(file, dataset, test)
    _check_shapes(file, len(dataset.future_timestamps))
    file_row = np.empty(len(rows), dtype=np.int64)
    file_row[rows] = np.arange(len(rows))
    scores = runner.scores_of(_batches(file, file_row, dataset, test),
                              dataset.horizon_steps, name)
    table = runner.instance_table(scores, dataset)
    record = Record(
        predictor=PredictorEntry(
            name=name, distribution=DISTRIBUTION, version=file.sha256[:VERSION_DIGITS],
            config={FORECASTS_FILE_KEY: file.path.name, FORECASTS_SHA256_KEY: file.sha256},
            inputs=tuple(sorted(declared)), modes=scores.modes, source=FORECASTS),
        dataset=DatasetEntry(dataset.name, dataset.fingerprint, "test",
                             horizons_s=tuple(dataset.horizons_s), rate_hz=dataset.rate_hz),
        evaluations=runner.evaluations(table, dataset),
        runtime=Runtime(predict_s=0.0, instances_per_s=None,
                        total_s=round(time.perf_counter() - started, 3), hardware=hardware()),
        seed=0,
        pedbench_version=__version__,
        created=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    )
    return record, table


def check_inputs(inputs: Collection[str], dataset: Dataset) -> frozenset[str]:
    """The declared inputs, refused when one is no input name or the dataset lacks it (a
    forecast cannot have used crops a dataset does not have)."""
    declared = frozenset(inputs)
    unknown = sorted(declared - INPUT_NAMES)
    if unknown or not declared:
        raise ForecastFileError(f"--inputs {','.join(sorted(declared))!r} is not a list of "
                                f"inputs; name some of {', '.join(sorted(INPUT_NAMES))}")
    missing = sorted(declared - dataset.available_inputs())
    if missing:
        raise ForecastFileError(f"--inputs names {', '.join(missing)}, which dataset "
                                f"{dataset.name!r} does not have, so no forecast used them")
    return declared


def record_target(results_dir: Path, dataset: Dataset, name: str) -> Path:
    """Where the record of forecast file ``name`` goes (seed 0); refused when a plugin's
    record is there already, which it would replace."""
    path = record_path(results_dir, dataset.name, name, 0)
    try:
        existing = read_record(path) if path.exists() else None
    except ResultError:
        existing = None  # unreadable: nothing worth keeping is lost by replacing it
    if existing is not None and not existing.predictor.from_forecasts:
        raise ForecastFileError(
            f"{path} holds the record of plugin {name!r} ({existing.predictor.distribution} "
            f"{existing.predictor.version}), which a forecast file's record would replace; "
            "choose another --name")
    return path


def _dataset_rows(file: ForecastFile, dataset: Dataset, test: Split) -> NDArrayI64:
    """(N,) row of the test split that each of the file's N instance ids stands for; each id
    of the split exactly once, else ForecastFileError naming the id."""
    ids = file.instance_ids
    known = opaque_ids(dataset.fingerprint, test.instance_ids)
    by_id = np.argsort(known)
    known_sorted = known[by_id]
    at = np.minimum(np.searchsorted(known_sorted, ids), len(known) - 1)
    found = known_sorted[at] == ids
    where = f"forecast file {file.path}: field 'instance_id'"
    if not found.all():
        row = int(np.flatnonzero(~found)[0])
        hint = (f"none of its ids is an instance of dataset {dataset.name!r} (fingerprint "
                f"{dataset.fingerprint[:12]}…): export that dataset and forecast its ids"
                if not found.any() else
                "forecast only the ids of the export's index.parquet")
        raise ForecastFileError(f"{where} holds instance id {int(ids[row])} (row {row}), "
                                f"which is not in the test split; {hint}")
    rows = by_id[at]
    seen = np.bincount(rows, minlength=len(known))
    if (seen > 1).any():
        twice = np.flatnonzero(rows == np.flatnonzero(seen > 1)[0])
        raise ForecastFileError(f"{where} holds instance id {int(ids[twice[0]])} at rows "
                                f"{int(twice[0])} and {int(twice[1])}; give each instance "
                                "one forecast")
    if (seen == 0).any():
        missing = known[seen == 0]
        raise ForecastFileError(f"{where} lacks instance id {int(missing.min())} and "
                                f"{len(missing) - 1} other(s) of the test split; forecast "
                                "every instance of the export")
    return rows


def _check_shapes(file: ForecastFile, steps: int) -> None:
    """Refuse fields whose shapes do not fit the file's N ids and the export's ``steps``
    (T), naming the field; the values are checked batch by batch by the validator."""
    fc, n = file.forecast, len(file.instance_ids)
    shape = fc.means.shape
    expected = {"means": f"(N={n}, K from 1 to {MAX_MODES}, T={steps}, 2): a row per "
                         f"instance id, K modes, the {steps} future steps, x and y"}
    fits = {"means": len(shape) == 4 and shape[0] == n and 1 <= shape[1] <= MAX_MODES
            and shape[2:] == (steps, 2)}
    if fits["means"]:
        modes = shape[1]
        expected["weights"] = f"(N={n}, K={modes}): a weight per instance id and mode"
        fits["weights"] = fc.weights.shape == (n, modes)
        if fc.covariances is not None:
            expected["covariances"] = (f"(N={n}, K={modes}, T={steps}, 2, 2): a 2x2 matrix "
                                       "per instance id, mode and step")
            fits["covariances"] = fc.covariances.shape == (n, modes, steps, 2, 2)
    for field, fit in fits.items():
        if not fit:
            raise ForecastFileError(
                f"forecast file {file.path}: field {field!r} has shape "
                f"{getattr(fc, field).shape}; expected {expected[field]}")


def _batches(file: ForecastFile, file_row: NDArrayI64, dataset: Dataset,
             test: Split) -> Iterator[tuple[Forecast, np.ndarray, float]]:
    """The file's forecasts in the test split's row order and in the batches the runner
    feeds a positions-only plugin through, each validated as a plugin's is, against the
    history of its instances under the file's ids."""
    fc, subject = file.forecast, f"forecast file {file.path}"
    for start in range(0, len(file_row), runner.POSITION_BATCH):
        rows = file_row[start:start + runner.POSITION_BATCH]
        batch = slice(start, start + len(rows))
        forecast = Forecast(fc.means[rows],
                            None if fc.covariances is None else fc.covariances[rows],
                            fc.weights[rows])
        history = History(test.history[batch], dataset.timestamps, dataset.future_timestamps,
                          None, None, file.instance_ids[rows])
        yield (validate_forecast(forecast, history, "", subject=subject),
               test.future[batch], 0.0)

"""Result records (DESIGN §8): the typed record, its JSON, validation and atomic storage.

One record per predictor × dataset × seed, at ``<results>/<dataset>/<predictor>.json``, with
the per-instance metric values beside it in ``<predictor>.instances.parquet`` (so that paired
comparisons and new intervals need no re-run). The record names the Parquet file and its
SHA-256; reading checks both.

:class:`Record` and its parts are frozen dataclasses that read and write exactly the JSON of
DESIGN §8: ``Record.from_json(data).to_json() == data`` for every valid record, so a record
read and written again has the same bytes. A field that a record written by an older
pedbench lacks (e.g. ``calibration``) reads as None and is left out again when written.
Per-instance values are :class:`InstanceValues`, keyed by metric and horizon; this module
alone knows how the Parquet file names its columns.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import platform
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, ClassVar, NoReturn

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from benchmark import paths
from benchmark.data.sets import EVALUATION_SETS, FULL, ordered_sets
from benchmark.errors import ResultError
from benchmark.fileio import write_bytes_atomic, write_json_atomic

SCHEMA_VERSION = 3
INSTANCES_SUFFIX = ".instances.parquet"
#: Significant bits (of float32's 24) that a stored per-instance value keeps: a relative
#: rounding of at most 2^-13 (1.2e-4), far below the two decimals a table shows, which
#: makes the values compress to about half (DESIGN §8's size budget for 3 seeds).
VALUE_BITS = 12
#: Where a record's forecasts came from (``predictor.source``): a plugin pedbench ran, or a
#: forecast file made elsewhere and scored with ``pedbench score``.
PLUGIN, FORECASTS = "plugin", "forecasts"
SOURCES = (PLUGIN, FORECASTS)
#: Between a predictor's name and its seed in the file name of a record of seed s > 0.
SEED_SEPARATOR = "@seed-"
_HORIZON_KEY = re.compile(r"^\d+\.\d$")
#: Mode weights may exceed 1 by the forecast validator's tolerance on their sum.
_WEIGHT_SLACK = 1e-6
#: Names in the per-instance Parquet file: the identity (JSON in the file's metadata), and
#: columns for every test instance's id and pedestrian, membership of each evaluation set
#: but full ("set/<name>", bool), the values ("value/<metric>/<horizon key>"), and the mode
#: weights ("weight/<k>") and closest mode.
_IDENTITY = b"pedbench.identity"
_IDS = "instance_id"
_PEDESTRIANS = "pedestrian_id"
_SET = "set"
_VALUE = "value"
_WEIGHT = "weight"
_CLOSEST = "closest"
#: zstd at a high level: written once per record, read by every compare and leaderboard.
_ZSTD_LEVEL = 19


def horizon_key(horizon_s: float) -> str:
    """The key of a horizon in records and tables: seconds with one decimal ("3.0")."""
    return f"{horizon_s:.1f}"


def by_horizon(keys: Iterable[str]) -> tuple[str, ...]:
    """Horizon keys in increasing seconds."""
    return tuple(sorted(keys, key=float))


# --- the record --------------------------------------------------------------------------


def _omitted(cls: type, data: Mapping[str, Any]) -> frozenset[str]:
    return frozenset(key for key in cls.OPTIONAL if key not in data)


def _without_omitted(out: dict[str, Any], omitted: frozenset[str]) -> dict[str, Any]:
    """``out`` less the optional fields the source lacked and that are still None."""
    return {k: v for k, v in out.items() if not (k in omitted and v is None)}


_NUMBER = (int, float)


def _is_number(value: Any) -> bool:
    return isinstance(value, _NUMBER) and not isinstance(value, bool)


class _Fields:
    """One JSON object of a record, read field by field, each field checked as it is read:
    the ``from_json`` of the record's dataclasses are the schema's one definition, and an
    error names the source, the field's path (``where``) and what is wrong."""

    def __init__(self, data: Any, where: str, source: str):
        if not isinstance(data, dict):
            raise ResultError(f"{source}: field {where.rstrip('.') or 'record'} must be an "
                              "object")
        self.data, self.where, self.source = data, where, source

    def fail(self, message: str) -> NoReturn:
        raise ResultError(f"{self.source}: {message}")

    def need(self, key: str, kind: type | tuple[type, ...]) -> Any:
        if key not in self.data:
            self.fail(f"field {self.where}{key!r} is missing")
        return self._checked(key, self.data[key], kind)

    def may(self, key: str, kind: type | tuple[type, ...]) -> Any:
        value = self.data.get(key)
        return None if value is None else self._checked(key, value, kind)

    def names(self, key: str) -> tuple[str, ...] | None:
        """An optional list of names."""
        names = self.may(key, list)
        if names is not None and not all(isinstance(n, str) for n in names):
            self.fail(f"field {self.where}{key!r} must list names")
        return None if names is None else tuple(names)

    def child(self, key: str) -> _Fields:
        return _Fields(self.need(key, dict), f"{self.where}{key}.", self.source)

    def _checked(self, key: str, value: Any, kind: type | tuple[type, ...]) -> Any:
        if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
            self.fail(f"field {self.where}{key!r} has the wrong type")
        return value


def _interval(value: Any, fields: _Fields, where: str) -> tuple[float | None, float | None]:
    if not (isinstance(value, list) and len(value) == 2
            and all(v is None or _is_number(v) for v in value)):
        fields.fail(f"{where} is not [lo, hi]")
    return value[0], value[1]


def _horizons(by_horizon: Any, fields: _Fields, where: str) -> dict[str, float | None]:
    """metric -> value by horizon key; null stands for a value that is not finite (JSON
    has no infinity)."""
    if not isinstance(by_horizon, dict) or not by_horizon:
        fields.fail(f"{where} must map horizons to values")
    for key, value in by_horizon.items():
        if not _HORIZON_KEY.match(key):
            fields.fail(f"{where} has horizon key {key!r}; expected e.g. '3.0'")
        if value is not None and not _is_number(value):
            fields.fail(f"{where}.{key} is not a number")
    return by_horizon


@dataclass(frozen=True)
class Estimate:
    """One metric at one horizon over an evaluation set: its value and 95 % bootstrap
    interval; None where the value is not finite or the set is empty (null in JSON)."""

    value: float | None
    ci95: tuple[float | None, float | None]


@dataclass(frozen=True)
class Calibration:
    """Reliability of the mode weights at one horizon (multimodal predictors): per weight
    bin the (instance, mode) pairs, their mean weight and how often that mode was the closest
    (:func:`benchmark.metrics.mode_calibration`); None where a bin is empty."""

    OPTIONAL: ClassVar[tuple[str, ...]] = ("ece_ci95",)

    horizon: str  # horizon key, e.g. "3.0"
    ece: float | None
    count: tuple[int, ...]
    confidence: tuple[float | None, ...]
    accuracy: tuple[float | None, ...]
    ece_ci95: tuple[float | None, float | None] | None = None
    omitted: frozenset[str] = field(default=frozenset(), repr=False, compare=False)

    @classmethod
    def from_json(cls, data: Any, *, source: str = "record",
                  where: str = "calibration") -> Calibration:
        """``{"horizon": "3.0", "ece": x, "ece_ci95": [lo, hi], "bins": {"count": [...],
        "confidence": [...], "accuracy": [...]}}``; ece, confidence and accuracy may be
        null (no pairs)."""
        if not isinstance(data, dict):
            raise ResultError(f"{source}: {where} must be null or an object")
        fields = _Fields(data, f"{where}.", source)
        horizon = data.get("horizon")
        if not isinstance(horizon, str) or not _HORIZON_KEY.match(horizon):
            fields.fail(f"{where}.horizon is {horizon!r}; expected e.g. '3.0'")
        ece = data.get("ece", "missing")
        if ece is not None and not (_is_number(ece) and 0.0 <= ece <= 1.0 + _WEIGHT_SLACK):
            fields.fail(f"{where}.ece is {ece!r}; expected a number in [0, 1]")
        ci = data.get("ece_ci95")
        if ci is not None:
            ci = _interval(ci, fields, f"{where}.ece_ci95")
        bins = data.get("bins")
        if not isinstance(bins, dict):
            fields.fail(f"{where}.bins is missing")
        columns = [bins.get(k) for k in ("count", "confidence", "accuracy")]
        if not all(isinstance(c, list) for c in columns) or len({len(c) for c in columns}) != 1 \
                or not columns[0]:
            fields.fail(f"{where}.bins must hold count, confidence and accuracy lists of one "
                        "length")
        if not all(isinstance(c, int) and not isinstance(c, bool) and c >= 0
                   for c in columns[0]):
            fields.fail(f"{where}.bins.count must hold counts")
        for name, column in zip(("confidence", "accuracy"), columns[1:], strict=True):
            if not all(v is None or _is_number(v) and 0.0 <= v <= 1.0 + _WEIGHT_SLACK
                       for v in column):
                fields.fail(f"{where}.bins.{name} must hold fractions or null")
        return cls(horizon, ece, tuple(columns[0]), tuple(columns[1]), tuple(columns[2]), ci,
                   _omitted(cls, data))

    def to_json(self) -> dict[str, Any]:
        return _without_omitted({
            "horizon": self.horizon, "ece": self.ece,
            "ece_ci95": None if self.ece_ci95 is None else list(self.ece_ci95),
            "bins": {"count": list(self.count), "confidence": list(self.confidence),
                     "accuracy": list(self.accuracy)}}, self.omitted)


@dataclass(frozen=True)
class Evaluation:
    """One evaluation set of a record: its instance count, every metric at every horizon
    (metric -> horizon key -> estimate) and, for multimodal predictors, the calibration."""

    OPTIONAL: ClassVar[tuple[str, ...]] = ("calibration", "pedestrians")

    n: int
    metrics: Mapping[str, Mapping[str, Estimate]]
    calibration: Calibration | None = None
    pedestrians: int | None = None  # the persons the n instances follow
    omitted: frozenset[str] = field(default=frozenset(), repr=False, compare=False)

    @property
    def metric_names(self) -> tuple[str, ...]:
        return tuple(self.metrics)

    @property
    def horizons(self) -> tuple[str, ...]:
        """Horizon keys of the set's metrics, in increasing seconds."""
        return by_horizon({h for by_h in self.metrics.values() for h in by_h})

    def value(self, metric: str, horizon: str) -> float | None:
        """The metric's value at ``horizon``; None when not finite or not in the record."""
        estimate = self.metrics.get(metric, {}).get(horizon)
        return None if estimate is None else estimate.value

    @classmethod
    def from_json(cls, data: Any, *, source: str = "record",
                  where: str = "evaluations.full.") -> Evaluation:
        fields = _Fields(data, where, source)
        n = fields.need("n", int)
        if n < 0:
            fields.fail(f"{where}n is negative")
        pedestrians = fields.may("pedestrians", int)
        if (pedestrians or 0) > n:
            fields.fail(f"{where}pedestrians exceeds n")
        intervals = fields.child("ci95")
        metrics = {}
        for metric, by_h in fields.need("metrics", dict).items():
            _horizons(by_h, fields, f"{where}metrics.{metric}")
            ci = intervals.need(metric, dict)
            if set(ci) != set(by_h):
                fields.fail(f"{where}ci95.{metric} has horizons {sorted(ci)}, its metric "
                            f"{sorted(by_h)}")
            metrics[metric] = {h: Estimate(v, _interval(ci[h], fields,
                                                        f"{where}ci95.{metric}.{h}"))
                               for h, v in by_h.items()}
        calibration = data.get("calibration")
        return cls(n, metrics, None if calibration is None else Calibration.from_json(
            calibration, source=source, where=f"{where}calibration"),
            pedestrians, _omitted(cls, data))

    def to_json(self) -> dict[str, Any]:
        return _without_omitted({
            "n": self.n,
            "pedestrians": self.pedestrians,
            "metrics": {m: {h: e.value for h, e in by_h.items()}
                        for m, by_h in self.metrics.items()},
            "ci95": {m: {h: list(e.ci95) for h, e in by_h.items()}
                     for m, by_h in self.metrics.items()},
            "calibration": None if self.calibration is None else self.calibration.to_json(),
        }, self.omitted)


@dataclass(frozen=True)
class PredictorEntry:
    """Which predictor made the record: its name, the distribution and version that provided
    it, its full config, its checkpoint's hash (None for predictors that do not learn), its
    inputs, its number of modes K, where it says (``parameter_count``) how many learned
    parameters it has, and where the forecasts came from (:data:`SOURCES`: a plugin that
    pedbench ran, or a forecast file scored with ``pedbench score``; None reads as a
    plugin)."""

    OPTIONAL: ClassVar[tuple[str, ...]] = ("checkpoint_sha256", "inputs", "modes", "requires",
                                           "parameters", "source")

    name: str
    distribution: str
    version: str
    config: Mapping[str, Any]
    checkpoint_sha256: str | None = None
    inputs: tuple[str, ...] | None = None
    modes: int | None = None
    requires: tuple[str, ...] | None = None  # predictors whose training this one builds on
    parameters: int | None = None
    source: str | None = None
    omitted: frozenset[str] = field(default=frozenset(), repr=False, compare=False)

    @classmethod
    def from_json(cls, data: Any, *, source: str = "record") -> PredictorEntry:
        fields = _Fields(data, "predictor.", source)
        origin = fields.may("source", str)
        if origin not in (None, *SOURCES):
            fields.fail(f"field predictor.'source' is {origin!r}; expected one of "
                        f"{', '.join(SOURCES)}")
        return cls(fields.need("name", str), fields.need("distribution", str),
                   fields.need("version", str), fields.need("config", dict),
                   fields.may("checkpoint_sha256", str), fields.names("inputs"),
                   fields.may("modes", int), fields.names("requires"),
                   fields.may("parameters", int), origin, _omitted(cls, data))

    @property
    def from_forecasts(self) -> bool:
        """Whether the record scores a forecast file rather than a plugin pedbench ran."""
        return self.source == FORECASTS

    def to_json(self) -> dict[str, Any]:
        return _without_omitted({
            "name": self.name, "distribution": self.distribution, "version": self.version,
            "config": dict(self.config), "checkpoint_sha256": self.checkpoint_sha256,
            "inputs": None if self.inputs is None else list(self.inputs), "modes": self.modes,
            "requires": None if self.requires is None else list(self.requires),
            "parameters": self.parameters, "source": self.source,
        }, self.omitted)


@dataclass(frozen=True)
class DatasetEntry:
    """Which dataset the record is of: name, fingerprint, split scored, horizons (s) and
    sampling rate (Hz)."""

    OPTIONAL: ClassVar[tuple[str, ...]] = ("horizons_s", "rate_hz")

    name: str
    fingerprint: str
    split: str
    horizons_s: tuple[float, ...] | None = None
    rate_hz: float | None = None
    omitted: frozenset[str] = field(default=frozenset(), repr=False, compare=False)

    @classmethod
    def from_json(cls, data: Any, *, source: str = "record") -> DatasetEntry:
        fields = _Fields(data, "dataset.", source)
        horizons = fields.may("horizons_s", list)
        if horizons is not None and not all(_is_number(h) for h in horizons):
            fields.fail("field dataset.'horizons_s' must list seconds")
        return cls(fields.need("name", str), fields.need("fingerprint", str),
                   fields.need("split", str), None if horizons is None else tuple(horizons),
                   fields.may("rate_hz", _NUMBER), _omitted(cls, data))

    def to_json(self) -> dict[str, Any]:
        return _without_omitted({
            "name": self.name, "fingerprint": self.fingerprint, "split": self.split,
            "horizons_s": None if self.horizons_s is None else list(self.horizons_s),
            "rate_hz": self.rate_hz,
        }, self.omitted)


@dataclass(frozen=True)
class Runtime:
    """Seconds inside ``predict``, instances per second, seconds the checkpoint's training
    took (whenever it ran; None for a predictor that does not learn), seconds of the whole
    run, the device, and the hardware (:func:`hardware`)."""

    OPTIONAL: ClassVar[tuple[str, ...]] = ("train_s", "total_s", "device", "hardware")

    predict_s: float
    instances_per_s: float | None
    train_s: float | None = None
    total_s: float | None = None
    device: str | None = None
    hardware: str | None = None
    omitted: frozenset[str] = field(default=frozenset(), repr=False, compare=False)

    @classmethod
    def from_json(cls, data: Any, *, source: str = "record") -> Runtime:
        fields = _Fields(data, "runtime.", source)
        predict_s = fields.need("predict_s", _NUMBER)
        # null: no predict time was measured
        rate = fields.need("instances_per_s", _NUMBER) if data.get("instances_per_s", 0) \
            is not None else None
        return cls(predict_s, rate, fields.may("train_s", _NUMBER),
                   fields.may("total_s", _NUMBER), fields.may("device", str),
                   fields.may("hardware", str), _omitted(cls, data))

    def to_json(self) -> dict[str, Any]:
        return _without_omitted({
            "predict_s": self.predict_s, "instances_per_s": self.instances_per_s,
            "train_s": self.train_s, "total_s": self.total_s, "device": self.device,
            "hardware": self.hardware,
        }, self.omitted)


def hardware() -> str:
    """The machine a run's times were measured on, e.g. "AMD EPYC, 2 cores, x86_64, Linux":
    the processor's model name where the system says it, the usable cores, the
    architecture and the system."""
    model = platform.processor()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as info:
            model = next((line.partition(":")[2].strip() for line in info
                          if line.startswith("model name")), model)
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return ", ".join(part for part in (model, f"{cores} cores", platform.machine(),
                                       platform.system()) if part)


@dataclass(frozen=True)
class PerInstanceFile:
    """The Parquet file of per-instance values beside the record, and its SHA-256."""

    file: str
    sha256: str


@dataclass(frozen=True)
class Record:
    """One result record (DESIGN §8); ``evaluations`` holds the sets in table order."""

    OPTIONAL: ClassVar[tuple[str, ...]] = ("seed", "per_instance")

    predictor: PredictorEntry
    dataset: DatasetEntry
    evaluations: Mapping[str, Evaluation]
    runtime: Runtime
    pedbench_version: str
    created: str  # UTC, e.g. "2026-12-12T10:00:00Z"
    seed: int | None = None
    per_instance: PerInstanceFile | None = None
    schema: int = SCHEMA_VERSION
    omitted: frozenset[str] = field(default=frozenset(), repr=False, compare=False)

    @property
    def sets(self) -> tuple[str, ...]:
        """The evaluation sets, in table order."""
        return tuple(self.evaluations)

    @property
    def full(self) -> Evaluation:
        return self.evaluations[FULL]

    @property
    def is_unimodal(self) -> bool:
        """Scored with the unimodal metrics (RMS, ADE, FDE)."""
        return "RMS" in self.full.metrics

    @property
    def calibrated(self) -> bool:
        """Some evaluation set has a calibration of the mode weights."""
        return any(e.calibration is not None for e in self.evaluations.values())

    def value(self, subset: str, metric: str, horizon: str) -> float | None:
        """A metric's value on an evaluation set; None when not finite or not recorded."""
        evaluation = self.evaluations.get(subset)
        return None if evaluation is None else evaluation.value(metric, horizon)

    @classmethod
    def from_json(cls, data: Any, *, source: str = "record") -> Record:
        """Check ``data`` (the parsed JSON) against DESIGN §8 and build the record; raises
        ResultError naming ``source`` and the first bad field."""
        fields = _Fields(data, "", source)
        schema = fields.need("schema", int)
        if schema != SCHEMA_VERSION:
            hint = ("; rewrite it with 'pedbench upgrade-records --results DIR'"
                    if schema < SCHEMA_VERSION else "")
            fields.fail(f"schema {schema!r}, this pedbench reads schema {SCHEMA_VERSION}{hint}")
        predictor = PredictorEntry.from_json(fields.need("predictor", dict), source=source)
        dataset = DatasetEntry.from_json(fields.need("dataset", dict), source=source)
        sets = fields.child("evaluations")
        for subset in EVALUATION_SETS:
            sets.need(subset, dict)
        evaluations = {s: Evaluation.from_json(sets.need(s, dict), source=source,
                                               where=f"evaluations.{s}.")
                       for s in ordered_sets(sets.data)}
        runtime = Runtime.from_json(fields.need("runtime", dict), source=source)
        seed = fields.may("seed", int)
        entry = fields.may("per_instance", dict)
        if entry is not None:
            files = _Fields(entry, "per_instance.", source)
            entry = PerInstanceFile(files.need("file", str), files.need("sha256", str))
        return cls(predictor, dataset, evaluations, runtime,
                   fields.need("pedbench_version", str), fields.need("created", str), seed,
                   entry, schema, _omitted(cls, data))

    def to_json(self) -> dict[str, Any]:
        per_instance = self.per_instance
        return _without_omitted({
            "schema": self.schema,
            "predictor": self.predictor.to_json(),
            "dataset": self.dataset.to_json(),
            "evaluations": {s: e.to_json() for s, e in self.evaluations.items()},
            "runtime": self.runtime.to_json(),
            "seed": self.seed,
            "pedbench_version": self.pedbench_version,
            "created": self.created,
            "per_instance": None if per_instance is None else
            {"file": per_instance.file, "sha256": per_instance.sha256},
        }, self.omitted)


@dataclass(frozen=True)
class InstanceValues:
    """Per-instance metric contributions of one evaluation set, row for row: squared
    distances (m²) for the RMS metrics, the value itself for the others (DESIGN §6), each
    instance's pedestrian and, for multimodal predictors, its mode weights and the index of
    its closest mode at the last horizon (for the calibration's interval)."""

    instance_ids: NDArray[np.int64]  # (N,)
    values: Mapping[str, Mapping[str, NDArray[np.floating]]]  # metric -> horizon key -> (N,)
    pedestrian_ids: NDArray[np.int64] | None = None  # (N,)
    weights: NDArray[np.float32] | None = None  # (N, K)
    closest: NDArray[np.int64] | None = None  # (N,)

    @property
    def metric_names(self) -> frozenset[str]:
        return frozenset(self.values)

    @property
    def horizons(self) -> tuple[str, ...]:
        """Horizon keys, in increasing seconds."""
        return by_horizon({h for by_h in self.values.values() for h in by_h})

    def of(self, metric: str, horizon: str) -> NDArray[np.floating]:
        """(N,) contributions of ``metric`` at ``horizon``."""
        return self.values[metric][horizon]


@dataclass(frozen=True)
class InstanceTable:
    """Every test instance's values once, as stored beside a record: the evaluation sets
    are rows of it (``None``: every row, as ``full`` is), not copies."""

    instance_ids: NDArray[np.int64]  # (N,)
    pedestrian_ids: NDArray[np.int64]  # (N,)
    values: Mapping[str, Mapping[str, NDArray[np.floating]]]  # metric -> horizon -> (N,)
    sets: Mapping[str, NDArray[np.int64] | None]  # set -> rows, in table order
    weights: NDArray[np.float32] | None = None  # (N, K)
    closest: NDArray[np.int64] | None = None  # (N,)

    def of_set(self, name: str) -> InstanceValues:
        """The values of evaluation set ``name``."""
        rows = self.sets[name]
        if rows is None:
            return InstanceValues(self.instance_ids, self.values, self.pedestrian_ids,
                                  self.weights, self.closest)
        return InstanceValues(
            self.instance_ids[rows],
            {m: {h: v[rows] for h, v in by_h.items()} for m, by_h in self.values.items()},
            self.pedestrian_ids[rows],
            None if self.weights is None else self.weights[rows],
            None if self.closest is None else self.closest[rows])

    def by_set(self) -> dict[str, InstanceValues]:
        return {name: self.of_set(name) for name in self.sets}


# --- storage -------------------------------------------------------------------------------


def record_path(results_dir: Path, dataset_name: str, predictor_name: str,
                seed: int = 0) -> Path:
    """``<results>/<dataset>/<predictor>.json`` for seed 0, ``<predictor>@seed-<s>.json``
    for seed s (the seeds of one predictor form its run group); ResultError when a name
    cannot be a file name (:func:`paths.check_name`) or the path leads out of
    ``results_dir`` (:func:`paths.inside`)."""
    for label, value in (("dataset", dataset_name), ("predictor", predictor_name)):
        paths.check_name(value, f"{label} name {value!r}", error=ResultError)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ResultError(f"seed {seed!r} is not a training seed (a whole number, 0 or more)")
    stem = predictor_name if seed == 0 else f"{predictor_name}{SEED_SEPARATOR}{seed}"
    path = Path(results_dir) / dataset_name / f"{stem}.json"
    return paths.inside(results_dir, path, "result record", error=ResultError)


def parse_record_name(path: Path) -> tuple[str, int] | None:
    """(predictor, seed) that a record file's name stands for, or None for a name that is
    not a record's."""
    stem = Path(path).name.removesuffix(".json")
    if stem == Path(path).name or stem.endswith(INSTANCES_SUFFIX.rpartition(".")[0]):
        return None
    name, sep, seed = stem.partition(SEED_SEPARATOR)
    if not sep:
        return name, 0
    if not seed.isdigit() or seed != str(int(seed)) or int(seed) == 0:
        return None
    return name, int(seed)


def instances_path(path: Path) -> Path:
    return path.with_name(path.name.removesuffix(".json") + INSTANCES_SUFFIX)


def stored(values: NDArray[np.floating]) -> NDArray[np.float32]:
    """``values`` as a per-instance file stores them: float32 rounded to :data:`VALUE_BITS`
    significant bits (to nearest, ties away from zero; idempotent). The runner computes a
    record's numbers from these, so every reader recomputes them exactly."""
    bits = np.asarray(values, dtype=np.float32).view(np.uint32)
    drop = np.uint32(24 - VALUE_BITS)
    half = np.uint32(1 << (24 - VALUE_BITS - 1))
    finite = (bits & np.uint32(0x7F800000)) != np.uint32(0x7F800000)
    rounded = np.where(finite, ((bits + half) >> drop) << drop, bits)
    return rounded.astype(np.uint32).view(np.float32)


def write_record(path: Path, record: Record, table: InstanceTable) -> Record:
    """Write the per-instance values, then the record that names their hash; each through a
    temporary file and a rename, so a reader never sees a record without its values. Returns
    the record as written (with its ``per_instance`` entry).

    The values and weights must already be :func:`stored` (the record's numbers are computed
    from exactly what the file holds). The file is one Parquet table, a row per test
    instance (DESIGN §8), zstd-compressed with float columns byte-stream split, and the
    record's identity (:func:`_identity`) in its metadata, which :func:`read_table` checks
    against the record that names it."""
    validate_record(record.to_json(), source=str(path))
    if list(table.sets) != list(record.evaluations):
        raise ResultError(f"{path}: per-instance sets {list(table.sets)} are not the record's "
                          f"evaluation sets {list(record.evaluations)}")
    n = len(table.instance_ids)
    columns: dict[str, np.ndarray] = {
        _IDS: np.asarray(table.instance_ids, dtype=np.int64),
        _PEDESTRIANS: np.asarray(table.pedestrian_ids, dtype=np.int64),
    }
    for subset, rows in table.sets.items():
        if rows is not None:
            member = np.zeros(n, dtype=bool)
            member[np.asarray(rows, dtype=np.int64)] = True
            columns[f"{_SET}/{subset}"] = member
    floats = {f"{_VALUE}/{metric}/{horizon}": column
              for metric, by_h in table.values.items() for horizon, column in by_h.items()}
    if table.weights is not None:
        weights = np.asarray(table.weights)
        floats.update({f"{_WEIGHT}/{k}": weights[:, k] for k in range(weights.shape[1])})
    for name, column in floats.items():
        column = np.asarray(column, dtype=np.float32)
        if not np.array_equal(stored(column), column, equal_nan=True):
            raise ResultError(f"{path}: per-instance column {name!r} is not rounded as "
                              "results.stored() rounds it; compute the record from stored values")
        columns[name] = column
    if table.weights is not None:
        columns[_CLOSEST] = np.asarray(table.closest, dtype=np.int16)
    ordered = dict(sorted(columns.items()))
    arrow = pa.table(ordered).replace_schema_metadata(
        {_IDENTITY: json.dumps(_identity(record), sort_keys=True)})
    buffer = io.BytesIO()
    pq.write_table(arrow, buffer, compression="zstd", compression_level=_ZSTD_LEVEL,
                   use_dictionary=False, use_byte_stream_split=[c for c in ordered
                                                                 if c in floats],
                   write_statistics=False)
    payload = buffer.getvalue()
    target = instances_path(path)
    write_bytes_atomic(target, payload)
    written = replace(record, per_instance=PerInstanceFile(
        target.name, hashlib.sha256(payload).hexdigest()))
    write_json_atomic(path, written.to_json())
    return written


def _identity(record: Record) -> dict[str, Any]:
    """What binds a per-instance file to its record: predictor, seed, dataset fingerprint
    and the size of every evaluation set."""
    return {"predictor": record.predictor.name, "seed": record.seed or 0,
            "fingerprint": record.dataset.fingerprint,
            "sets": {name: e.n for name, e in record.evaluations.items()}}


def read_record(path: Path) -> Record:
    """Read and validate one record; raises ResultError naming the file and the problem,
    also when the file's name stands for another predictor or seed than the record's."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ResultError(f"{path}: no such result record") from None
    except IsADirectoryError:
        raise ResultError(f"{path}: is a folder, not a result record") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ResultError(f"{path}: not valid JSON ({exc}); re-run the predictor") from None
    record = Record.from_json(data, source=str(path))
    named = parse_record_name(Path(path))
    held = (record.predictor.name, record.seed or 0)
    if named is not None and named != held:
        proper = record_path(Path(path).parent, record.dataset.name, *held).name
        raise ResultError(
            f"{path}: the file name stands for {_label(*named)} but it holds the record of "
            f"{_label(*held)}; rename it to {proper} or re-run the predictor")
    return record


def _label(predictor: str, seed: int) -> str:
    return f"{predictor!r} seed {seed}"


def read_table(path: Path, record: Record) -> InstanceTable:
    """The per-instance values stored beside a record, checked against the record's hash
    and identity (predictor, seed, fingerprint, set sizes)."""
    entry = record.per_instance
    if entry is None:
        raise ResultError(f"{path}: the record names no per-instance file; re-run the predictor")
    target = Path(path).with_name(entry.file)
    if not target.name.endswith(INSTANCES_SUFFIX):
        raise ResultError(f"{target}: per-instance values of an older pedbench; rewrite them "
                          "with 'pedbench upgrade-records --results DIR'")
    try:
        payload = target.read_bytes()
    except FileNotFoundError:
        raise ResultError(f"{target}: per-instance values missing; re-run the predictor") \
            from None
    except IsADirectoryError:
        raise ResultError(f"{target}: is a folder, not per-instance values; re-run the "
                          "predictor") from None
    if hashlib.sha256(payload).hexdigest() != entry.sha256:
        raise ResultError(f"{target}: does not match the SHA-256 in {path}; re-run the "
                          "predictor")
    try:
        arrow = pq.read_table(pa.BufferReader(payload))
        metadata = arrow.schema.metadata or {}
        columns = {name: arrow.column(name).to_numpy() for name in arrow.column_names}
    except (pa.ArrowException, ValueError, OSError) as exc:
        raise ResultError(f"{target}: not a readable per-instance file ({exc}); re-run the "
                          "predictor") from None
    if _IDENTITY not in metadata:
        raise ResultError(f"{target}: carries no record identity; re-run the predictor")
    identity, expected = json.loads(metadata[_IDENTITY]), _identity(record)
    if identity != expected:
        field_name = next(k for k in expected if identity.get(k) != expected[k])
        raise ResultError(
            f"{target}: belongs to another record ({field_name} {identity.get(field_name)!r} "
            f"against {expected[field_name]!r} in {Path(path).name}); re-run the predictor")
    if _IDS not in columns or _PEDESTRIANS not in columns:
        raise ResultError(f"{target}: has no {_IDS} or {_PEDESTRIANS} column; re-run the "
                          "predictor")
    ids, peds = columns.pop(_IDS), columns.pop(_PEDESTRIANS)
    closest = columns.pop(_CLOSEST, None)
    sets: dict[str, np.ndarray] = {}
    values: dict[str, dict[str, np.ndarray]] = {}
    weights: dict[int, np.ndarray] = {}
    for key, column in columns.items():
        kind, _, name = key.partition("/")
        metric, _, horizon = name.partition("/")
        if kind == _SET and column.dtype == bool:
            sets[name] = np.flatnonzero(column)
        elif kind == _WEIGHT and name.isdigit() and column.dtype == np.float32:
            weights[int(name)] = column
        elif kind == _VALUE and _HORIZON_KEY.match(horizon) and column.dtype == np.float32:
            values.setdefault(metric, {})[horizon] = column
        else:
            raise ResultError(f"{target}: column {key!r} is not one of set/<name>, "
                              "value/<metric>/<horizon> or weight/<k>; re-run the predictor")
    ordered = {}
    for name in record.evaluations:
        rows = None if name == FULL else sets.get(name)
        size = len(ids) if rows is None else len(rows)
        if name != FULL and rows is None or size != record.evaluations[name].n:
            raise ResultError(f"{target}: evaluation set {name!r} does not hold the "
                              f"{record.evaluations[name].n} instances {Path(path).name} "
                              "counts; re-run the predictor")
        ordered[name] = rows
    if sorted(weights) != list(range(len(weights))) or bool(weights) != (closest is not None):
        raise ResultError(f"{target}: mode weights weight/0..weight/K-1 and the closest mode "
                          "come together; re-run the predictor")
    stacked = np.stack([weights[k] for k in range(len(weights))], axis=1) if weights else None
    return InstanceTable(ids, peds, values, ordered, stacked,
                         None if closest is None else closest.astype(np.int64))


def read_instances(path: Path, record: Record) -> dict[str, InstanceValues]:
    """The per-instance values of each evaluation set of a record (:func:`read_table`)."""
    return read_table(path, record).by_set()


def load_records(results_dir: Path, dataset_name: str | None = None) -> list[tuple[Path, Record]]:
    """Every record under ``results_dir`` (optionally of one dataset), sorted by path."""
    root = Path(results_dir)
    pattern = f"{dataset_name}/*.json" if dataset_name else "*/*.json"
    return [(p, read_record(p)) for p in sorted(root.glob(pattern))]


def check_dataset(record: Record, dataset_name: str, fingerprint: str, source: str) -> None:
    """Refuse a record whose dataset fingerprint is not the dataset's."""
    claimed = record.dataset
    if claimed.name != dataset_name or claimed.fingerprint != fingerprint:
        raise ResultError(
            f"{source}: recorded for dataset {claimed.name!r} with fingerprint "
            f"{claimed.fingerprint[:12]}…, but dataset {dataset_name!r} has fingerprint "
            f"{fingerprint[:12]}… (it was rebuilt or changed); re-run the predictor"
        )


# --- validation of the JSON ------------------------------------------------------------------


def validate_record(record: Any, *, source: str) -> None:
    """Check the layout of DESIGN §8 (:meth:`Record.from_json`, the schema's one
    definition); raises ResultError naming the first bad field."""
    Record.from_json(record, source=source)

"""The fixed evaluation harness: train if needed, predict, validate, score, record.

Every predictor goes through the same path: the test split is fed in batches of
:class:`~benchmark.protocol.History` (crops and keypoints loaded only when the predictor asks
for them), every Forecast is validated before scoring, per-instance metric values are kept
for bootstrap intervals and paired comparisons, and one result record is written atomically.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from benchmark import __version__, estimates, metrics, paths, registry
from benchmark.checkpoints import CheckpointState, ensure_trained
from benchmark.data.catalog import resolve_dataset
from benchmark.data.format import Dataset, Split
from benchmark.data.sets import FULL
from benchmark.errors import PedbenchError, RegistryError
from benchmark.protocol import Forecast, is_trainable, requirements, validate_forecast
from benchmark.results import (
    PLUGIN,
    DatasetEntry,
    Evaluation,
    InstanceTable,
    PredictorEntry,
    Record,
    Runtime,
    hardware,
    horizon_key,
    record_path,
    stored,
    write_record,
)

#: Instances per predict call for predictors that read images; positions-only ones get more.
CROP_BATCH = 128
POSITION_BATCH = 4096


class SkipPredictor(PedbenchError):
    """The predictor cannot run on this dataset (e.g. it needs crops the dataset lacks)."""


class RequirementFailed(PedbenchError):
    """A predictor that this one requires failed to be created or trained, so this one was
    not run; the message names both and the failure."""


@dataclass(frozen=True)
class RunConfig:
    """What one ``pedbench run`` of one predictor does."""

    predictor: str
    dataset: str | Path | None = None  # None: the embedded default
    results_dir: Path | None = None  # None: $PEDBENCH_HOME/results
    config: Mapping[str, Any] = field(default_factory=dict)
    seed: int = 0
    retrain: bool = False
    progress: bool = True
    builtin_only: bool | None = None


@dataclass(frozen=True)
class RunOutcome:
    record: Record
    path: Path
    checkpoint: CheckpointState | None


def _log(message: str) -> None:
    print(message, file=sys.stderr)


def prepare(cfg: RunConfig, dataset: Dataset | None = None):
    """Open the dataset, create the predictor and make sure it can run on the dataset."""
    dataset = dataset or resolve_dataset(cfg.dataset, progress=cfg.progress)
    plugin, predictor = registry.create(cfg.predictor, cfg.config, builtin_only=cfg.builtin_only)
    missing = set(predictor.inputs) - set(dataset.available_inputs())
    if missing:
        hint = ""
        if "keypoints" in missing and dataset.has_crops:
            hint = (f"; add them with 'pedbench keypoints {dataset.path} --pose oracle' "
                    "(synthetic data) or '--pose blazepose'")
            if plugin.name == "app_net":
                hint += ", or train without pose pretraining: --config pose_epochs=0"
        elif "views" in missing and dataset.has_crops:
            hint = "; rebuild the dataset with this pedbench, or pass --config views=false"
        raise SkipPredictor(
            f"predictor {plugin.name!r} needs {', '.join(sorted(missing))}, which dataset "
            f"{dataset.name!r} does not have{hint}"
        )
    return dataset, plugin, predictor


def check_test_split(dataset: Dataset, inputs: frozenset[str]) -> None:
    """Check every file the evaluation will read, and that there is something to evaluate,
    before any training time is spent."""
    dataset.check_readable("test", inputs)
    if len(dataset.split("test")):
        return
    if dataset.manifest["source"].get("format") == "nuscenes":
        why = ("its test split is made of the official nuScenes val scenes, and none of its "
               "val scenes gave a prediction instance (the dataroot has no val scene, or no "
               "pedestrian in them was seen long enough); build it from a dataroot that "
               "includes val scenes")
    else:
        why = "its test split is empty; rebuild it with test instances"
    raise PedbenchError(f"dataset {dataset.name!r} has no test instances, so there is nothing "
                        f"to evaluate: {why}")


def checkpoint_for(cfg: RunConfig, dataset: Dataset, plugin, predictor) -> CheckpointState | None:
    """Load the predictor's checkpoint for the dataset, options and seed, training it (and
    first every predictor it declares in ``requires``, with the same seed) when there is
    none; None for a predictor that does not learn."""
    if not is_trainable(predictor):
        return None
    return _ensure(cfg, dataset, plugin, predictor, chain=(plugin.name,),
                   default=None if cfg.config else registry.predictor_config(predictor),
                   root=plugin)


def _ensure(cfg: RunConfig, dataset: Dataset, plugin, predictor, *, chain: tuple[str, ...],
            default: dict | None, root) -> CheckpointState:
    required: dict[str, CheckpointState] = {}
    for name, options in requirements(predictor).items():
        if name in chain:
            raise PedbenchError(f"predictor {plugin.describe()} requires {name!r}, which "
                                f"requires it in turn ({' -> '.join((*chain, name))})")
        try:
            needed_plugin, needed = registry.create(name, options, builtin_only=cfg.builtin_only)
            trainable = is_trainable(needed)
            if trainable:
                required[name] = _ensure(cfg, dataset, needed_plugin, needed,
                                         chain=(*chain, name), root=root,
                                         default=registry.default_config(needed_plugin))
        except RequirementFailed:
            raise
        except (Exception, SystemExit) as exc:  # KeyboardInterrupt stays an interrupt
            raise RequirementFailed(_required_failed(root, cfg, chain, name, exc)) from exc
        if not trainable:
            raise PedbenchError(f"predictor {plugin.describe()} requires {name!r}, which "
                                "does not train, so there is no checkpoint to hand over")
    # Options that change nothing trained (threads, device) keep the default folder.
    if default is None:
        default = registry.default_config(plugin)
    return ensure_trained(dataset, plugin, predictor, seed=cfg.seed, progress=cfg.progress,
                          retrain=cfg.retrain and plugin.name == chain[0], log=_log,
                          default_config=default, required=required)


def _required_failed(root, cfg: RunConfig, chain: tuple[str, ...], name: str,
                     exc: BaseException) -> str:
    """``predictor 'a' (dist 1.0) at seed 0 not run: the predictor it requires, 'b' (dist
    1.0), failed: RuntimeError: ...``."""
    try:
        who = registry.resolve(name, builtin_only=cfg.builtin_only).describe()
    except PedbenchError:
        who = repr(name)
    via = f" (through {', '.join(map(repr, chain[1:]))})" if len(chain) > 1 else ""
    cause = exc.__cause__ if isinstance(exc, RegistryError) else None
    if cause is not None:  # the registry's sentence names the plugin once more
        what = registry.one_line(cause)
    else:
        what = " ".join(str(exc).split()) if isinstance(exc, PedbenchError) else \
            registry.one_line(exc)
    return (f"predictor {root.describe()} at seed {cfg.seed} not run: the predictor it "
            f"requires{via}, {who}, failed: {what}")


def forecasts(
    split: Split, predictor: Any, name: str, *, progress: bool
) -> Iterator[tuple[Forecast, np.ndarray, float]]:
    """Validated forecasts over ``split`` in batches: (forecast, future, predict seconds)."""
    inputs = frozenset(predictor.inputs)
    batch = CROP_BATCH if inputs & {"crops", "keypoints"} else POSITION_BATCH
    starts = range(0, len(split), batch)
    for start in tqdm(starts, desc=f"predict {name}", unit="batch", disable=not progress,
                      leave=False):
        rows = np.arange(start, min(start + batch, len(split)))
        history = split.history_batch(rows, inputs)
        began = time.perf_counter()
        forecast = predictor.predict(history)
        elapsed = time.perf_counter() - began
        yield validate_forecast(forecast, history, name), split.future[rows], elapsed


@dataclass(frozen=True)
class Scores:
    """Per-instance scores of one predictor over the test split, row for row."""

    values: dict[str, dict[int, np.ndarray]]  # metric -> horizon step -> (N,) per instance
    predict_s: float  # time spent inside predict
    modes: int  # K of the forecasts
    weights: np.ndarray  # (N, K) mode weights
    closest: np.ndarray  # (N,) int64 index of the mode closest to the truth at the last horizon


def score(dataset: Dataset, predictor: Any, name: str, *, progress: bool = True,
          split: str = "test") -> Scores:
    """Per-instance values of every applicable metric over a split (the test split unless
    told), and the mode weights with the closest mode at the dataset's last horizon (for
    calibration)."""
    if not len(dataset.split(split)):
        raise PedbenchError(f"dataset {dataset.name!r} has an empty {split} split")
    return scores_of(forecasts(dataset.split(split), predictor, name, progress=progress),
                     dataset.horizon_steps, name)


def scores_of(batches: Iterable[tuple[Forecast, np.ndarray, float]],
              horizon_steps: Sequence[int], name: str) -> Scores:
    """:class:`Scores` of validated (forecast, (B, T, 2) future in metres, predict seconds)
    batches, row for row; a plugin's (:func:`forecasts`) and a forecast file's
    (:mod:`benchmark.exchange.scoring`) go through this one path, so the same forecasts
    give the same values whichever way they came. ``name`` names the source in the error
    for batches of different K."""
    last = horizon_steps[-1] - 1
    parts: list[dict[str, dict[int, np.ndarray]]] = []
    weights: list[np.ndarray] = []
    closest: list[np.ndarray] = []
    predict_s, modes = 0.0, 0
    for forecast, future, elapsed in batches:
        predict_s += elapsed
        if modes and forecast.num_modes != modes:
            raise PedbenchError(
                f"predictor {name!r} returned {modes} modes in one batch and "
                f"{forecast.num_modes} in another; K must be the same for every batch"
            )
        modes = forecast.num_modes
        parts.append(metrics.per_instance(forecast, future, horizon_steps))
        weights.append(np.asarray(forecast.weights, dtype=np.float64))
        closest.append(metrics.closest_mode(forecast.means[:, :, last], future[:, last]))
    if not parts:
        raise PedbenchError(f"{name!r}: there are no instances to score")
    values = {m: {h: np.concatenate([p[m][h] for p in parts]) for h in horizon_steps}
              for m in parts[0]}
    return Scores(values, predict_s, modes, np.concatenate(weights), np.concatenate(closest))


def parameter_count(predictor: object) -> int | None:
    """The predictor's ``parameter_count`` (learned parameters, protocol §3) when it gives
    a whole number ≥ 0; None when it gives none or something else (a record field, never a
    reason to fail a run)."""
    try:
        count = getattr(predictor, "parameter_count", None)
    except Exception:  # noqa: BLE001 - a plugin's property may raise anything
        return None
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 0:
        return None
    return int(count)


def instance_table(scores: Scores, dataset: Dataset) -> InstanceTable:
    """The per-instance values of the test split as a record stores them
    (:func:`benchmark.results.stored`: the record's numbers are computed from these, so a
    reader recomputes them exactly), each instance's pedestrian, the evaluation sets as rows,
    and the mode weights with the closest mode for the calibration."""
    split = dataset.split("test")
    values = {metric: {horizon_key(h): stored(by_step[step])
                       for h, step in zip(dataset.horizons_s, dataset.horizon_steps,
                                          strict=True)}
              for metric, by_step in scores.values.items()}
    multimodal = scores.modes > 1
    return InstanceTable(
        split.instance_ids, split.pedestrian_ids, values,
        {subset: dataset.evaluation_rows(subset) for subset in dataset.evaluation_sets},
        stored(scores.weights) if multimodal else None,
        scores.closest if multimodal else None)


def evaluations(table: InstanceTable, dataset: Dataset) -> dict[str, Evaluation]:
    """Every evaluation set of the dataset (:func:`benchmark.estimates.evaluation`); an
    empty set (possible on small data) is recorded with n = 0 and null values."""
    horizon = horizon_key(dataset.horizons_s[-1])
    return {subset: estimates.evaluation(table.of_set(subset), horizon)
            for subset in table.sets}


def run(cfg: RunConfig, dataset: Dataset | None = None) -> RunOutcome:
    """Train if needed, evaluate on every evaluation set of the dataset, write the record."""
    started = time.perf_counter()
    dataset, plugin, predictor = prepare(cfg, dataset)
    check_test_split(dataset, frozenset(predictor.inputs))
    checkpoint = checkpoint_for(cfg, dataset, plugin, predictor)
    scores = score(dataset, predictor, plugin.name, progress=cfg.progress)
    predict_s = scores.predict_s
    table = instance_table(scores, dataset)
    by_set = evaluations(table, dataset)
    n = by_set[FULL].n
    record = Record(
        predictor=PredictorEntry(
            name=plugin.name,
            distribution=plugin.distribution,
            version=plugin.version,
            config=registry.predictor_config(predictor),
            checkpoint_sha256=checkpoint.sha256 if checkpoint else None,
            inputs=tuple(sorted(predictor.inputs)),
            modes=scores.modes,
            requires=tuple(sorted(requirements(predictor))) or None,
            parameters=parameter_count(predictor),
            source=PLUGIN,
        ),
        dataset=DatasetEntry(dataset.name, dataset.fingerprint, "test",
                             horizons_s=tuple(dataset.horizons_s), rate_hz=dataset.rate_hz),
        evaluations=by_set,
        runtime=Runtime(
            predict_s=round(predict_s, 6),
            instances_per_s=round(n / predict_s, 1) if predict_s > 0 else None,
            train_s=None if checkpoint is None or checkpoint.train_s is None
            else round(checkpoint.train_s, 3),
            total_s=round(time.perf_counter() - started, 3),
            device=str(getattr(predictor, "device", "cpu")),
            hardware=hardware(),
        ),
        seed=cfg.seed if checkpoint else 0,
        pedbench_version=__version__,
        created=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    )
    path = record_path(cfg.results_dir or paths.results_dir(), dataset.name, plugin.name,
                       cfg.seed if checkpoint else 0)
    return RunOutcome(write_record(path, record, table), path, checkpoint)


# --- several predictors and seeds --------------------------------------------------------


@dataclass(frozen=True)
class Job:
    """One record to make: a predictor at one training seed, after the jobs it ``needs``
    (the same seed of each requested predictor it requires)."""

    predictor: str
    seed: int
    needs: tuple[Job, ...] = ()
    trains: bool = True
    #: Why the predictor could not be created (one sentence); such a job is never run.
    broken: str | None = None

    @property
    def label(self) -> str:
        return f"{self.predictor} seed {self.seed}" if self.trains else self.predictor


def plan_jobs(names: list[str], seeds: list[int], *, config: Mapping[str, Any] | None = None,
              builtin_only: bool | None = None) -> list[Job]:
    """The jobs of a run of ``names`` at ``seeds``, every job after those it needs. A
    predictor that does not learn gets one job (its record stands for every seed); one
    that cannot be created gets one job that carries the reason (``broken``).

    Each predictor is created once to learn whether it trains and what it requires: in a
    child process (:func:`benchmark.plugin_probe.declare`) when there are several
    predictors or seeds, so that no plugin can end this process; in this process for one
    predictor at one seed, whose one job runs here anyway. What a plugin prints goes to
    stderr."""
    from benchmark import plugin_probe

    unique = list(dict.fromkeys(names))
    declared: dict[str, tuple[bool, tuple[str, ...], str | None]] = {}
    tasks = []
    for name in unique:
        try:
            tasks.append((registry.resolve(name, builtin_only=builtin_only), config or {}))
        except PedbenchError as exc:
            declared[name] = (False, (), str(exc))
    if len(unique) == 1 and len(seeds) == 1:
        with plugin_output_to_stderr():
            rows = [plugin_probe.one(info, options, everything=False)
                    for info, options in tasks]
    else:
        rows = plugin_probe.declare(tasks) if tasks else []
    for row in rows:
        declared[row.plugin.name] = (bool(row.trains), tuple(row.requires or ()), row.detail)
    ordered: list[str] = []
    waiting = list(dict.fromkeys(names))
    while waiting:
        ready = next((n for n in waiting
                      if not set(declared[n][1]) & set(waiting) - {n}), waiting[0])
        ordered.append(ready)
        waiting.remove(ready)
    jobs: dict[tuple[str, int], Job] = {}
    for name in ordered:
        trains, requires, broken = declared[name]
        for seed in (seeds if trains else [0]):
            needs = tuple(jobs[(r, seed)] for r in requires if (r, seed) in jobs)
            jobs[(name, seed)] = Job(name, seed, needs, trains, broken)
    return list(jobs.values())


@contextlib.contextmanager
def plugin_output_to_stderr() -> Iterator[None]:
    """Send what a predictor prints to stdout to stderr, so the tables on stdout stay
    clean."""
    with contextlib.redirect_stdout(sys.stderr):
        yield


def failure_sentence(job: Job, exc: BaseException | None, what: str | None = None, *,
                     debug: bool = False) -> str:
    """One sentence naming the job, the distribution that provides its predictor and what
    went wrong (``exc``, or ``what`` where there is no exception); it points to --debug for
    the traceback of an exception unless ``debug`` already shows it."""
    try:
        who = registry.resolve(job.predictor).describe()
    except PedbenchError:
        who = repr(job.predictor)
    if what is None:
        text = " ".join(str(exc).split())
        what = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    seed = f" at seed {job.seed}" if job.trains else ""
    hint = " (--debug shows the traceback)" if exc is not None and not debug else ""
    return f"predictor {who}{seed} failed: {what}{hint}"


def run_job(cfg: RunConfig, debug: bool = False) -> tuple[str, str]:
    """One job in a worker process: ("ok", record path), ("skip", reason), ("not run", one
    sentence naming the required predictor that failed) or ("error", one sentence); with
    ``debug`` the traceback comes before the sentence. Whatever the predictor raises,
    exits with or prints, the worker answers and its stdout goes to stderr."""
    import traceback

    try:
        sys.stdout.flush()
        os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    except (AttributeError, OSError, ValueError):  # no real file descriptors (tests)
        pass
    job = Job(cfg.predictor, cfg.seed)
    try:
        with plugin_output_to_stderr():
            return "ok", str(run(cfg).path)
    except SkipPredictor as exc:
        return "skip", str(exc)
    except BaseException as exc:  # noqa: B036 - a plugin may raise SystemExit or worse
        trace = traceback.format_exc() if debug else ""
        if isinstance(exc, RequirementFailed):
            return "not run", trace + str(exc)
        if isinstance(exc, PedbenchError):
            return "error", trace + f"{job.label}: {exc}"
        return "error", trace + failure_sentence(job, exc, debug=debug)


def summary_line(outcome: Mapping[Job, str]) -> str:
    """``pedbench: ran 4 of 6; failed: app_pose seed 1; not run: app_net seed 1``."""
    ran = [j for j, state in outcome.items() if state == "ok"]
    parts = [f"pedbench: ran {len(ran)} of {len(outcome)}"]
    for state in ("skipped", "failed", "not run"):
        jobs = [j.label for j, s in outcome.items() if s == state]
        if jobs:
            parts.append(f"{state}: {', '.join(jobs)}")
    return "; ".join(parts)

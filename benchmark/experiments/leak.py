"""``pedbench experiment leak``: the paper's explanation of its result, measured.

Stages, each skipped when its output is already there (so an interrupted run resumes):

1. **render** (synthetic only, once): the world of the plan, images and all
   (:func:`benchmark.data.synthetic.generate`, ``workers`` processes).
2. **annotate** (per smoothing level): an annotation variant of the rendered world that
   shares its images (:func:`benchmark.data.synthetic.variants.write_variant`), and the
   leak measured on it (:mod:`benchmark.experiments.leak_measure`).
3. **variants** (per smoothing level × anchor, in parallel): build the dataset (oracle
   keypoints when a predictor needs them and the dataroot is synthetic), then train and
   evaluate every predictor for every seed through the ordinary runner, which writes
   ordinary records (``results/seed-<N>/<variant>/<predictor>.json``).
4. **answer**: the table and figure of :mod:`benchmark.experiments.answer`.

Variants run as tasks on :func:`benchmark.scaleout.open_executor`: one at a time in this
process (``workers=1``), on a process pool of ``workers`` processes, or on a Dask cluster
(``scheduler``; the experiment folder must then be on a filesystem every worker sees). A
task's finished parts are files written atomically, so a task run twice (Dask retries a task
whose worker died) redoes only what is missing. Each worker trains with one torch thread
(DiPA and app_pose default to one; the initializer also pins torch and OpenCV), so ``workers``
processes use ``workers`` cores. Seconds per stage go to ``timings.json`` as stages finish.
"""

from __future__ import annotations

import importlib.util
import sys
import time
from collections.abc import Callable
from concurrent.futures import as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchmark.data.format import Dataset, open_dataset
from benchmark.errors import SchedulerError
from benchmark.experiments import leak_measure
from benchmark.experiments.leak_plan import LeakPlan, Variant, claim
from benchmark.experiments.timings import Timings
from benchmark.fileio import write_json_atomic

LEAK_FILE = "leak.json"


def _log(message: str) -> None:
    print(f"experiment leak: {message}", file=sys.stderr, flush=True)


@dataclass(frozen=True)
class VariantTask:
    """Everything a worker needs to build one variant and run its predictors (picklable)."""

    variant: Variant
    dataroot: Path
    version: str
    dataset: Path
    stride: int
    pose_backend: str | None
    predictors: tuple[str, ...]
    seeds: int
    training: dict[str, Any]
    results: tuple[Path, ...]  # per seed
    build_workers: int
    timings: Path  # where the task keeps the seconds of what it did, stage by stage


def _limit_threads() -> None:
    """One core per worker process: torch's and OpenCV's own threads would oversubscribe."""
    import cv2
    import torch

    torch.set_num_threads(1)
    cv2.setNumThreads(1)


def _built(task: VariantTask, timings: dict[str, float]) -> Dataset:
    """The variant's dataset: the complete one already there (a dataset folder appears only
    when complete), else built now; keypoints added if a resumed build lacks them."""
    from benchmark.data.nuscenes import build

    if (task.dataset / "manifest.json").is_file():
        dataset = open_dataset(task.dataset)
    else:
        began = time.perf_counter()
        dataset = build(task.dataroot, task.version, task.dataset, anchor=task.variant.anchor,
                        stride=task.stride, workers=task.build_workers,
                        name=task.variant.name, progress=False)
        timings["build_s"] = time.perf_counter() - began
    if task.pose_backend is not None and "keypoints" not in dataset.available_inputs():
        from benchmark.data.keypoints import add_keypoints

        began = time.perf_counter()
        dataset = add_keypoints(dataset, task.pose_backend, dataroot=task.dataroot,
                                progress=False)
        timings["build_s"] = timings.get("build_s", 0.0) + time.perf_counter() - began
    return dataset


def _finished(path: Path, dataset: Dataset, config: dict[str, Any], seed: int) -> bool:
    """Whether the record at ``path`` is this run's: same dataset build, config and seed."""
    from benchmark.errors import ResultError
    from benchmark.results import read_record

    if not path.is_file():
        return False
    try:
        record = read_record(path)
    except ResultError:
        return False
    return (record.dataset.fingerprint == dataset.fingerprint
            and record.predictor.config == config and record.seed == seed)


def run_variant(task: VariantTask) -> dict[str, Any]:
    """Build ``task.variant`` and run every predictor and seed not yet recorded; returns the
    seconds of what was done now: ``build_s`` and, per ``<predictor>/seed-<N>``,
    ``train_s`` and ``evaluate_s``. The same goes to ``task.timings`` after every stage, so
    the seconds of a task that fails or is interrupted half-way are not lost."""
    from benchmark import registry, runner
    from benchmark.protocol import is_trainable
    from benchmark.results import record_path

    done: dict[str, Any] = {}
    runs: dict[str, dict[str, float]] = {}
    done["runs"] = runs
    dataset = _built(task, done)
    write_json_atomic(task.timings, done)
    for seed, results in zip(range(task.seeds), task.results, strict=True):
        for name in task.predictors:
            # The training budget applies to the predictors that learn (cv and da do not).
            trains = is_trainable(registry.create(name)[1])
            options = task.training if trains else {}
            config = registry.predictor_config(registry.create(name, options)[1])
            path = record_path(results, dataset.name, name, seed if trains else 0)
            if _finished(path, dataset, config, seed if trains else 0):
                continue
            cfg = runner.RunConfig(predictor=name, dataset=dataset.path, results_dir=results,
                                   config=options, seed=seed, progress=False)
            outcome = runner.run(cfg, dataset)
            runtime = outcome.record.runtime
            train_s = runtime.train_s  # None: a finished checkpoint was reused
            runs[f"{name}/seed-{seed}"] = {
                "train_s": train_s, "evaluate_s": float(runtime.total_s) - (train_s or 0.0)}
            write_json_atomic(task.timings, done)
    return done


def _needs_keypoints(predictors: tuple[str, ...]) -> bool:
    from benchmark import registry

    return any("keypoints" in registry.create(name)[1].inputs for name in predictors)


def _pose_backend(plan: LeakPlan, dataroot: Path, version: str) -> str | None:
    if not _needs_keypoints(plan.predictors):
        return None
    return "oracle" if (dataroot / version / "synthetic_config.json").is_file() else "blazepose"


def _render(plan: LeakPlan, workers: int, progress: bool, timings: Timings) -> None:
    from benchmark.data.synthetic import CONFIG_FILE, generate

    assert plan.world is not None
    root = plan.render_root()
    if (root / plan.world.version / CONFIG_FILE).is_file():
        return
    from benchmark.data.synthetic.names import scene_names

    scenes = len(scene_names(plan.world.scenes, plan.world.seed, plan.world.test_scenes))
    _log(f"rendering the world ({scenes} scenes) into {root}")
    began = time.perf_counter()
    generate(root, plan.world, workers=workers, progress=progress)
    timings.set("render_s", time.perf_counter() - began)


def _annotate(plan: LeakPlan, timings: Timings) -> None:
    """Every smoothing level's dataroot, and the leak measured on it."""
    from benchmark.data.synthetic import CONFIG_FILE
    from benchmark.data.synthetic.variants import write_variant

    assert plan.world is not None and plan.smoothing_s is not None
    leak_path = plan.out / LEAK_FILE
    leaks = _read_json(leak_path)
    for level in plan.smoothing_s:
        root = plan.dataroot_of(level)
        label = f"s{level:g}"
        if not (root / plan.world.version / CONFIG_FILE).is_file():
            began = time.perf_counter()
            write_variant(plan.render_root(), plan.world, root, smoothing_s=level)
            timings.set(f"annotate_s/{label}", time.perf_counter() - began)
        if label not in leaks:
            began = time.perf_counter()
            leads = leak_measure.measure(plan.world.with_options(smoothing_s=level))
            leaks[label] = {"smoothing_s": level, "left_out": leads.left_out,
                            "keyframes": leak_measure.summarize(leads.keyframes).as_json(),
                            "grid": leak_measure.summarize(leads.grid).as_json()}
            write_json_atomic(leak_path, leaks)
            timings.set(f"leak_s/{label}", time.perf_counter() - began)


def _read_json(path: Path) -> dict[str, Any]:
    import json

    return json.loads(path.read_text("utf-8")) if path.is_file() else {}


def tasks(plan: LeakPlan, build_workers: int) -> list[VariantTask]:
    """The variant tasks, the costliest first (``all`` anchors have about five times the
    instances of ``keyframe`` ones), so a pool finishes them evenly."""
    version = plan.world.version if plan.world is not None else plan.version
    assert version is not None
    out = []
    for variant in sorted(plan.variants, key=lambda v: (v.anchor != "all", v.name)):
        dataroot = plan.dataroot_of(variant.smoothing_s)
        out.append(VariantTask(
            variant=variant, dataroot=dataroot, version=version,
            dataset=plan.dataset_path(variant), stride=plan.stride,
            pose_backend=_pose_backend(plan, dataroot, version), predictors=plan.predictors,
            seeds=plan.seeds, training=plan.training_config,
            results=tuple(plan.results_dir(s) for s in range(plan.seeds)),
            build_workers=build_workers, timings=plan.out / "timings" / f"{variant.name}.json"))
    return out


def run(plan: LeakPlan, *, scheduler: str | None = None, workers: int = 1,
        progress: bool = True, run_task: Callable[[VariantTask], dict] = run_variant) -> Path:
    """Run (or resume) the experiment of ``plan``; returns the answer's Markdown file."""
    from benchmark.experiments import answer
    from benchmark.scaleout import check_scheduler, open_executor

    if scheduler is not None and importlib.util.find_spec("distributed") is None:
        raise SchedulerError("--scheduler needs Dask, which is not installed; install "
                             "pedbench[dask] (pip install 'pedbench[dask]')")
    check_scheduler(scheduler)  # an unreachable cluster is refused before the world renders
    claim(plan)
    timings = Timings(plan.out / "timings.json")
    began = time.perf_counter()
    if plan.synthetic:
        _render(plan, workers, progress, timings)
        _annotate(plan, timings)
    parallel = 1 if scheduler is None and workers == 1 else min(workers, len(plan.variants))
    todo = tasks(plan, build_workers=workers if parallel == 1 else 1)
    for task in todo:  # what an interrupted run's tasks did before it stopped
        timings.take_variant(task.variant.name, task.timings)
    _log(f"{len(todo)} variants ({', '.join(t.variant.name for t in todo)}), "
         f"{len(plan.predictors)} predictors, {plan.seeds} seed(s)")
    with open_executor(scheduler, max(parallel, 1), initializer=_limit_threads,
                       interrupted="letting the running variants finish (re-run to resume)"
                       ) as executor:
        futures = {executor.submit(run_task, task): task for task in todo}
        for count, future in enumerate(as_completed(futures), start=1):
            task = futures[future]
            try:
                done = future.result()
            finally:
                timings.take_variant(task.variant.name, task.timings)
            _log(f"[{count}/{len(todo)}] {task.variant.name} done{_describe(done)}")
    timings.set(f"wall_s/{timings.next_run_label()}", time.perf_counter() - began)
    return answer.write(plan)


def _describe(done: dict[str, Any]) -> str:
    parts = [f"build {done['build_s']:.0f} s"] if "build_s" in done else []
    for key, v in done.get("runs", {}).items():
        trained = "checkpoint reused" if v["train_s"] is None else f"train {v['train_s']:.0f} s"
        parts.append(f"{key} {trained} + evaluate {v['evaluate_s']:.0f} s")
    return f" ({'; '.join(parts)})" if parts else " (already finished)"

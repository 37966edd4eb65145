"""The ``pedbench`` command line: a small set of verbs over the harness.

Errors a user can act on (:class:`benchmark.errors.PedbenchError`) and files the system
refuses (:class:`OSError`: a full or read-only disk, a link loop) are printed as one
sentence; ``--debug`` shows the traceback. Exit status: 0 on success, 1 on an error, 2 on a
usage error, 130 when interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from benchmark import paths
from benchmark.errors import PedbenchError


def _config_pairs(pairs: list[str]) -> dict[str, Any]:
    config: dict[str, Any] = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key:
            raise PedbenchError(f"--config takes KEY=VALUE, got {pair!r}")
        try:
            config[key] = json.loads(raw)
        except json.JSONDecodeError:
            config[key] = raw
    return config


def _predictor_config(args: argparse.Namespace) -> dict[str, Any]:
    config = _config_pairs(getattr(args, "config", None) or [])
    if getattr(args, "epochs", None) is not None:
        config["epochs"] = args.epochs
    return config


def _results_dir(args: argparse.Namespace) -> Path:
    return paths.folder_path(args.results, "--results") if args.results else paths.results_dir()


def _dataset_name(spec: str | None) -> tuple[str, str | None]:
    """(name, fingerprint or None) of ``--dataset`` without building anything."""
    if spec is None:
        return paths.DEFAULT_DATASET, None
    if Path(spec).is_dir():
        from benchmark.data.format import open_dataset

        dataset = open_dataset(spec)
        return dataset.name, dataset.fingerprint
    return spec, None


# --- verbs ----------------------------------------------------------------------------------


def cmd_list(args: argparse.Namespace) -> int:
    from benchmark import registry

    print(registry.format_listing(registry.listing(builtin_only=args.builtin_only)))
    return 0


def _run_names(args: argparse.Namespace) -> list[str]:
    from benchmark import registry

    if args.predictor == ["all"]:
        # Every predictor after those it requires, so that a required checkpoint is trained
        # (and recorded) by its own run first; a plugin that fails to load goes last.
        return registry.run_order(registry.listing(builtin_only=args.builtin_only))
    for name in args.predictor:
        registry.resolve(name, builtin_only=args.builtin_only)  # fail early on a typo
    return args.predictor


def _seeds(args: argparse.Namespace) -> list[int]:
    if args.seed is not None and args.seeds is not None:
        raise PedbenchError("--seed names one training seed and --seeds a count of them "
                            "(seeds 0 to N - 1); give one of the two")
    if args.seed is not None:
        return [args.seed]
    return list(range(args.seeds or 1))


def cmd_run(args: argparse.Namespace) -> int:
    from benchmark import runner
    from benchmark.scaleout import open_executor

    names = _run_names(args)
    config = _predictor_config(args)
    if config and len(names) > 1:
        raise PedbenchError("--config and --epochs apply to one predictor; run the others "
                            "separately")
    base = runner.RunConfig(
        predictor=names[0], dataset=args.dataset, results_dir=_results_dir(args),
        config=config, seed=_seeds(args)[0], retrain=args.retrain,
        progress=not args.no_progress, builtin_only=args.builtin_only,
    )
    # A --scheduler is reached (or refused in one sentence) before any work, and then runs
    # every job, also a lone one.
    with open_executor(args.scheduler, args.workers) if args.scheduler else \
            contextlib.nullcontext() as cluster:
        return _run_planned(names, config, base, args, cluster)


def _run_planned(names: list[str], config: dict[str, Any], base: Any,
                 args: argparse.Namespace, cluster: Any) -> int:
    """Open (and verify) the dataset, plan the jobs and run them: a lone job without a
    cluster in this process, so that --debug tracebacks and a debugger reach the plugin's
    code (a plugin calling ``os._exit`` there ends pedbench with the status it gives);
    every other plan through :func:`_run_jobs`, where no plugin can end pedbench."""
    from benchmark import runner
    from benchmark.data.catalog import resolve_dataset

    dataset = resolve_dataset(args.dataset, progress=base.progress)
    if args.verify:
        problems = dataset.verify(progress=base.progress)
        if problems:
            raise PedbenchError(f"{dataset.path}: {len(problems)} file(s) do not match the "
                                f"manifest ({problems[0]}); rebuild the dataset")
    jobs = runner.plan_jobs(names, _seeds(args), config=config,
                            builtin_only=args.builtin_only)
    if len(jobs) == 1 and cluster is None:
        job = jobs[0]
        if job.broken:
            raise PedbenchError(job.broken)
        try:
            with runner.plugin_output_to_stderr():
                outcome = runner.run(replace(base, predictor=job.predictor, seed=job.seed),
                                     dataset)
        except runner.SkipPredictor as exc:
            print(f"pedbench: skipping {job.label}: {exc}", file=sys.stderr)
            return 0
        except (PedbenchError, KeyboardInterrupt):
            raise
        except BaseException as exc:  # a plugin's own failure, SystemExit included
            if args.debug:
                raise
            raise PedbenchError(runner.failure_sentence(job, exc)) from None
        _print_run(outcome.record, outcome.path, args)
        return 0
    return _run_jobs(jobs, replace(base, dataset=dataset.path), args, cluster)


def _run_jobs(jobs: list[Any], base: Any, args: argparse.Namespace, cluster: Any) -> int:
    """Several predictors or seeds, or any on a cluster. Without one each job runs in a fresh
    process, one after the other, so that none runs in the memory and library state an
    earlier one left; on the Dask ``cluster`` jobs run as soon as the jobs they need are
    done. A plugin that exits, crashes or raises cannot take the others down; a job whose
    predictor could not be created fails without running, and a job whose required job
    failed is not run."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    from benchmark import runner
    from benchmark.results import read_record

    outcome: dict[Any, str] = {}  # job -> "ok", "skipped", "failed" or "not run"

    def finish(job: Any, future: Future) -> None:
        try:
            status, detail = future.result()
        except BrokenProcessPool:
            status, detail = "error", runner.failure_sentence(
                job, None, "the process running it ended without a result")
        if status == "skip":
            outcome[job] = "skipped"
            print(f"pedbench: skipping {job.label}: {detail}", file=sys.stderr)
        elif status == "not run":
            outcome[job] = "not run"
            print(f"pedbench: {detail}", file=sys.stderr)
        elif status == "error":
            outcome[job] = "failed"
            print(f"pedbench: error: {detail}", file=sys.stderr)
        else:
            outcome[job] = "ok"
            _print_run(read_record(Path(detail)), Path(detail), args)

    def submit(executor: Any, job: Any) -> Future:
        return executor.submit(runner.run_job, replace(base, predictor=job.predictor,
                                                       seed=job.seed), args.debug)

    pending, running = list(jobs), {}
    context = multiprocessing.get_context("spawn")
    while pending or running:
        for job in list(pending):
            states = [outcome.get(need) for need in job.needs]
            blocked = next((need for need, state in zip(job.needs, states, strict=True)
                            if state not in (None, "ok")), None)
            if blocked is not None:
                pending.remove(job)
                outcome[job] = "not run"
                why = "failed" if outcome[blocked] == "failed" else f"was {outcome[blocked]}"
                print(f"pedbench: {job.label} not run: it requires {blocked.label}, which "
                      f"{why}", file=sys.stderr)
            elif job.broken:
                pending.remove(job)
                outcome[job] = "failed"
                print(f"pedbench: error: {job.broken}", file=sys.stderr)
            elif all(state == "ok" for state in states) and (cluster or not running):
                pending.remove(job)
                if cluster is not None:
                    running[submit(cluster, job)] = job
                    continue
                with ProcessPoolExecutor(max_workers=1, mp_context=context) as pool:
                    finish(job, submit(pool, job))
        if running:
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in done:
                finish(running.pop(future), future)
    print(runner.summary_line({job: outcome[job] for job in jobs}), file=sys.stderr)
    return 1 if any(state in ("failed", "not run") for state in outcome.values()) else 0


def _print_run(record: Any, path: Path, args: argparse.Namespace) -> None:
    from benchmark import report

    print(report.run_table(record, intervals=not args.no_intervals))
    print(f"record: {path}\n", flush=True)


def cmd_train(args: argparse.Namespace) -> int:
    from benchmark import runner
    from benchmark.checkpoints import require_trainable

    cfg = runner.RunConfig(predictor=args.predictor, dataset=args.dataset,
                           config=_predictor_config(args), seed=args.seed, retrain=args.retrain,
                           progress=not args.no_progress, builtin_only=args.builtin_only)
    dataset, plugin, predictor = runner.prepare(cfg)
    require_trainable(predictor, plugin.name)
    state = runner.checkpoint_for(cfg, dataset, plugin, predictor)
    verb = f"trained in {state.train_s:.1f} s" if state.trained_now else "already trained"
    print(f"{plugin.name}: {verb}; checkpoint {state.directory} (sha256 {state.sha256[:12]})")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from benchmark import bootstrap, compare, report

    if len(args.predictor) != 2:
        raise PedbenchError("compare takes exactly two --predictor options (A and B)")
    name, fingerprint = _dataset_name(args.dataset)
    where_b = paths.folder_path(args.baseline, "--baseline") if args.baseline else \
        _results_dir(args)
    a = compare.load_group(_results_dir(args), name, args.predictor[0])
    b = compare.load_group(where_b, name, args.predictor[1])
    if fingerprint is not None:
        from benchmark.results import check_dataset

        for side in (a, b):
            check_dataset(side.record, name, fingerprint, f"record of {side.name}")
    if args.baseline and a.record.dataset.fingerprint != b.record.dataset.fingerprint:
        raise PedbenchError(
            f"your {a.name!r} was scored on a build of {name!r} with fingerprint "
            f"{a.record.dataset.fingerprint[:12]}, the baseline's {b.name!r} on one with "
            f"fingerprint {b.record.dataset.fingerprint[:12]}, so their instances are not the "
            f"same; build the dataset with the pedbench that made {args.baseline}, or run "
            f"{b.name!r} on yours")
    differences = compare.compare(
        a, b, subsets=args.subset, metric_names=[args.metric] if args.metric else None,
        horizons=[args.horizon] if args.horizon is not None else None,
        resample=args.resample)
    notes = [n for n in (compare.stand_in_note(differences, a.name, b.name),
                         compare.seed_note(a, b)) if n]
    if args.json:
        print(json.dumps([d.as_json() for d in differences]))
        for note in notes:
            print(f"pedbench: note: {note}", file=sys.stderr)
        return 0
    sets = list(dict.fromkeys(d.subset for d in differences))
    by = "seeds and pedestrians" if args.resample == "pedestrians" else "instances"
    # One predictor against its own baseline run group: the sides are named by folder.
    label_a, label_b = ((f"{a.name} (results)", f"{b.name} (baseline)")
                        if a.name == b.name else (a.name, b.name))
    print(f"{label_a} ({len(a.seeds)} seed{'s' * (len(a.seeds) != 1)}) vs {label_b} "
          f"({len(b.seeds)} seed{'s' * (len(b.seeds) != 1)}) on {name}: paired bootstrap over "
          f"{by}, {bootstrap.RESAMPLES} resamples; verdicts Holm-adjusted over the "
          f"{len(differences)} cells below ({', '.join(sets)})")
    print(report.compare_table(differences, label_a, label_b,
                               (a.record.predictor.modes, b.record.predictor.modes)))
    for note in notes:
        print(f"note: {note}")
    return 0


def cmd_leaderboard(args: argparse.Namespace) -> int:
    from benchmark import leaderboard
    from benchmark.compare import load_groups
    from benchmark.fileio import write_text_atomic

    out = paths.folder_path(args.out, "--out")
    refused: list[Any] = []
    if args.submissions:
        groups, refused, args.dataset = _submitted_groups(args)
    else:
        groups = load_groups(_results_dir(args))
    md, tex = leaderboard.render(groups, datasets=args.dataset or None)
    if refused:
        from benchmark.submission import with_refused

        md, tex = with_refused(md, tex, refused)
    write_text_atomic(out / "LEADERBOARD.md", md)
    write_text_atomic(out / "leaderboard.tex", tex)
    written = [out / "LEADERBOARD.md", out / "leaderboard.tex"]
    if not args.no_figures:
        from benchmark import figures

        for name in sorted(args.dataset or groups):
            records = [g.record for g in sorted(groups[name], key=lambda g: g.name)]
            written.append(figures.metrics_figure(records, out / f"metrics-{name}.png"))
            reliability = figures.reliability_figure(records, out / f"reliability-{name}.png")
            if reliability is not None:
                written.append(reliability)
    if args.html:
        from benchmark import webpage

        written += webpage.write_site(groups, out / webpage.SITE_FOLDER,
                                      datasets=args.dataset or None,
                                      with_figures=not args.no_figures,
                                      refused=[(r.archive, r.reason) for r in refused],
                                      examples=out / webpage.EXAMPLES_FOLDER)
    for path in written:
        print(path)
    return 0


def _submitted_groups(args: argparse.Namespace
                      ) -> tuple[dict[str, Any], list[Any], list[str] | None]:
    """The run groups of the archives in ``--submissions`` that validate, the refused ones
    (each also printed to stderr with its reason), and the dataset names to show. With
    submissions, one ``--dataset`` (a folder or a cached name) is the build the archives
    are validated against, and the board shows that dataset alone."""
    from benchmark.submission import load_submissions

    if args.results:
        raise PedbenchError("--submissions builds the leaderboard from archives and "
                            "--results from a records folder; give one of the two")
    if args.dataset and len(args.dataset) > 1:
        raise PedbenchError("--submissions validates the archives against one build: give "
                            "one --dataset (a dataset folder or cached name), or none for "
                            "the default world")
    dataset = None
    if args.dataset:
        from benchmark.data.catalog import resolve_dataset

        dataset = resolve_dataset(args.dataset[0], progress=not args.no_progress)
    folder = paths.folder_path(args.submissions, "--submissions")
    groups, refused = load_submissions(folder, dataset=dataset)
    for entry in refused:
        print(f"pedbench: refused {entry.archive}: {entry.reason}", file=sys.stderr)
    if not groups:
        raise PedbenchError(f"no archive in {folder} passed validation ({len(refused)} "
                            "refused); submit with 'pedbench submit' and check with "
                            "'pedbench validate'")
    return groups, refused, None if dataset is None else [dataset.name]


def cmd_submit(args: argparse.Namespace) -> int:
    from benchmark.submission import submit

    name, fingerprint = _dataset_name(args.dataset)
    description = args.description
    if args.description_file:
        try:
            description = Path(args.description_file).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise PedbenchError(f"--description-file {args.description_file} cannot be read "
                                f"as UTF-8 text ({exc}); name a text file") from None
    done = submit(_results_dir(args), name, args.predictor,
                  paths.file_path(args.out, "--out"), description=description,
                  forecasts=[Path(f) for f in args.forecasts or []], fingerprint=fingerprint)
    seeds = len(done.seeds)
    print(f"{done.path}: {args.predictor} on {name}, {seeds} seed{'s' * (seeds != 1)}, "
          f"{len(done.members)} members (sha256 {done.sha256[:12]}); check it with "
          f"'pedbench validate {done.path}'")
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    from benchmark.submission import validate

    dataset = None
    if args.dataset is not None:
        from benchmark.data.catalog import resolve_dataset

        dataset = resolve_dataset(args.dataset, progress=not args.no_progress)
    print(validate(Path(args.archive), dataset=dataset).summary())
    return 0


def cmd_upgrade_records(args: argparse.Namespace) -> int:
    from benchmark.data.catalog import resolve_dataset
    from benchmark.upgrade import NEEDS_DATASET, old_schema, upgrade_record

    root = _results_dir(args)
    old = [p for p in sorted(root.glob("*/*.json")) if old_schema(p)]
    if not old:
        print(f"{root}: no record of an older schema")
        return 0
    opened: dict[str, Any] = {}
    for path in old:
        dataset = None
        if old_schema(path) == NEEDS_DATASET:
            name = json.loads(path.read_text(encoding="utf-8"))["dataset"]["name"]
            if name not in opened:
                opened[name] = resolve_dataset(args.dataset or name,
                                               progress=not args.no_progress)
            dataset = opened[name]
        record = upgrade_record(path, dataset)
        print(f"{path}: upgraded ({record.full.pedestrians} pedestrians in full)")
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    import numpy as np

    from benchmark import figures, runner
    from benchmark.protocol import validate_forecast

    out = paths.file_path(args.out, "--out")
    cfg = runner.RunConfig(predictor=args.predictor, dataset=args.dataset,
                           config=_predictor_config(args), seed=args.seed,
                           progress=not args.no_progress, builtin_only=args.builtin_only)
    dataset, plugin, predictor = runner.prepare(cfg)
    runner.checkpoint_for(cfg, dataset, plugin, predictor)
    split = dataset.split(args.split)
    rows = np.flatnonzero(split.instance_ids == args.instance)
    if rows.size == 0:
        ids = split.instance_ids
        raise PedbenchError(
            f"no instance {args.instance} in the {args.split} split of {dataset.name!r} "
            f"(ids run from {ids.min()} to {ids.max()})" if len(ids) else "the split is empty"
        )
    inputs = frozenset(predictor.inputs) | (dataset.available_inputs() & {"crops"})
    history = split.history_batch(rows[:1], inputs)
    forecast = validate_forecast(predictor.predict(history), history, plugin.name)
    path = figures.forecast_figure(
        history, split.future[rows[:1]], forecast, index=0, horizon_steps=dataset.horizon_steps,
        horizons_s=dataset.horizons_s, out=out,
        title=f"{plugin.name} on {dataset.name}, instance {args.instance}",
    )
    print(path)
    return 0


def cmd_synth(args: argparse.Namespace) -> int:
    from benchmark.data.synthetic import DEFAULT_CONFIG, generate

    changes = {k: v for k, v in {
        "scenes": args.scenes, "test_scenes": args.test_scenes, "seed": args.seed,
        "smoothing_s": args.smoothing,
        "cue_lead_s": args.cue_lead, "position_noise_m": args.position_noise,
        "keyframe_hz": args.keyframe_hz, "pedestrians_per_scene": args.pedestrians,
    }.items() if v is not None}
    if args.image_size:
        width, _, height = args.image_size.partition("x")
        try:
            changes.update(image_width=int(width), image_height=int(height))
        except ValueError:
            raise PedbenchError(
                f"--image-size takes WIDTHxHEIGHT, got {args.image_size!r}"
            ) from None
    out = generate(Path(args.out), DEFAULT_CONFIG.with_options(**changes), workers=args.workers,
                   progress=not args.no_progress)
    print(out)
    return 0


def cmd_build(args: argparse.Namespace) -> int:
    if args.source == "nuscenes":
        from benchmark.data.info import skipped_images_note
        from benchmark.data.nuscenes import build

        thresholds = {k: v for k, v in (
            ("min_box_height_px", args.min_box_height_px),
            ("min_inside_fraction", args.min_inside_fraction),
            ("min_depth_m", args.min_depth_m)) if v is not None}
        dataset = build(Path(args.dataroot), args.version, Path(args.out), anchor=args.anchor,
                        stride=args.stride, crop_size=args.crop_size, workers=args.workers,
                        scheduler=args.scheduler, seed=args.seed, name=args.name,
                        progress=not args.no_progress, pose_backend=args.pose, **thresholds)
        note = skipped_images_note(dataset)
        if note:
            print(note, file=sys.stderr)
        print(f"{dataset.path} (fingerprint {dataset.fingerprint[:12]})")
        return 0
    from benchmark.data import eth_ucy

    options = eth_ucy.WindowOptions(
        min_pedestrians=args.min_pedestrians,
        frame_step=args.frame_step,
    )
    if args.scene == "all":
        built = eth_ucy.build_all(Path(args.path), Path(args.out), options=options,
                                  progress=not args.no_progress)
        for dataset in built.values():
            print(f"{dataset.path} (fingerprint {dataset.fingerprint[:12]})")
        return 0
    dataset = eth_ucy.build(Path(args.path), args.scene, Path(args.out), options=options,
                            progress=not args.no_progress)
    print(f"{dataset.path} (fingerprint {dataset.fingerprint[:12]})")
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    from benchmark.data.catalog import resolve_dataset

    dataset = resolve_dataset(args.dataset, progress=not args.no_progress)
    problems = dataset.verify(progress=not args.no_progress)
    for problem in problems:
        print(problem)
    if problems:
        print(f"{dataset.path}: {len(problems)} problem(s); rebuild the dataset", file=sys.stderr)
        return 1
    print(f"{dataset.path}: all {len(dataset.manifest['files'])} files match the manifest "
          f"(fingerprint {dataset.fingerprint})")
    return 0


def cmd_keypoints(args: argparse.Namespace) -> int:
    from benchmark import paths as pb_paths
    from benchmark.data.catalog import resolve_dataset
    from benchmark.data.keypoints import add_keypoints
    from benchmark.pose import check_backend

    check_backend(args.pose)
    dataset = resolve_dataset(args.dataset, progress=not args.no_progress)
    dataroot = Path(args.dataroot) if args.dataroot else None
    if dataroot is None and args.pose == "oracle" and dataset.path == \
            pb_paths.datasets_dir() / pb_paths.DEFAULT_DATASET:
        dataroot = pb_paths.dataroots_dir() / pb_paths.DEFAULT_DATASET
    dataset = add_keypoints(dataset, args.pose, dataroot=dataroot,
                            progress=not args.no_progress, workers=args.workers,
                            scheduler=args.scheduler)
    entry = dataset.manifest["keypoints"]
    print(f"{dataset.path}: keypoints from {entry['backend']} ({entry['version']}), "
          f"{entry['crops_without_person']} crops without a person "
          f"(fingerprint {dataset.fingerprint[:12]})")
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    from benchmark.data.catalog import resolve_dataset
    from benchmark.data.info import describe

    print(describe(resolve_dataset(args.dataset, progress=not args.no_progress)))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from benchmark.data.catalog import resolve_dataset
    from benchmark.exchange.export import export_split

    out = paths.folder_path(args.out, "--out")
    dataset = resolve_dataset(args.dataset, progress=not args.no_progress)
    export_split(dataset, out, split=args.split, inputs=_input_list(args.inputs),
                 progress=not args.no_progress)
    print(f"{out}: the {args.split} split of {dataset.name!r} (fingerprint "
          f"{dataset.fingerprint[:12]}), {len(dataset.split(args.split))} instances")
    return 0


def cmd_score(args: argparse.Namespace) -> int:
    from benchmark.data.catalog import resolve_dataset
    from benchmark.exchange.scoring import check_inputs, record_target, score_forecasts
    from benchmark.results import write_record

    paths.check_name(args.name, f"--name {args.name!r}")
    inputs = _input_list(args.inputs) or ["positions"]
    dataset = resolve_dataset(args.dataset, progress=not args.no_progress)
    check_inputs(inputs, dataset)
    path = record_target(_results_dir(args), dataset, args.name)
    record, table = score_forecasts(Path(args.forecasts), dataset, args.name, inputs)
    _print_run(write_record(path, record, table), path, args)
    return 0


def _input_list(text: str | None) -> list[str] | None:
    return None if text is None else [name.strip() for name in text.split(",") if name.strip()]


# --- parser ---------------------------------------------------------------------------------


def _seed(text: str) -> int:
    from benchmark.checkpoints import MAX_SEED

    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"expected a whole number from 0 to {MAX_SEED}, "
                                         f"got {text!r}")
    return value


def _whole(low: int, high: int | None = None):
    """An argparse type: a whole number from ``low`` (to ``high``), so a value out of range
    is a usage error before any work."""
    span = f"from {low} to {high}" if high is not None else f"of at least {low}"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"expected a whole number {span}, got {text!r}")
        return value

    return parse


def _amount(low: float, high: float | None = None, *, above: bool = False):
    """An argparse type: a finite number at least (``above``: more than) ``low``, at most
    ``high``."""
    span = f"{'above' if above else 'at least'} {low:g}" + \
        (f" and at most {high:g}" if high is not None else "")

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and (value > low if above else value >= low)
                and (high is None or value <= high)):
            raise argparse.ArgumentTypeError(f"expected a number {span}, got {text!r}")
        return value

    return parse


def _frame_step(text: str) -> int | None:
    if text == "any":
        return None
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number of at least 1 or 'any', "
                                         f"got {text!r}")
    return value


def _add_scheduler_flag(p: argparse.ArgumentParser, task: str, shared: str,
                        note: str = "") -> None:
    p.add_argument("--scheduler", metavar="ADDRESS|local",
                   help=f"run one task per {task} on Dask (pedbench[dask]): 'local' starts "
                   f"--workers worker processes here; an address such as tcp://host:8786 uses "
                   f"that cluster, whose workers must see {shared} at the same paths{note}")


def _add_global_flags(p: argparse.ArgumentParser) -> None:
    """The global flags, also accepted after the verb, where users tend to put them."""
    p.add_argument("--builtin-only", action="store_true", default=argparse.SUPPRESS,
                   help="use only pedbench's own predictors")
    p.add_argument("--no-progress", action="store_true", default=argparse.SUPPRESS,
                   help="no progress bars")
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                   help="show tracebacks")


def _add_common(p: argparse.ArgumentParser, *, dataset: bool = True, results: bool = False,
                train: bool = False) -> None:
    _add_global_flags(p)
    if dataset:
        p.add_argument("--dataset", help="dataset folder or cached dataset name "
                       "(default: the embedded synthetic dataset)")
    if results:
        p.add_argument("--results", help="result records folder (default: "
                       "$PEDBENCH_HOME/results)")
    if train:
        p.add_argument("--seed", type=_seed, default=0,
                       help="training seed, 0 to 2**32 - 1 (default 0)")
        p.add_argument("--epochs", type=int, help="training epochs (sets config epochs=N)")
        p.add_argument("--config", action="append", metavar="KEY=VALUE",
                       help="predictor option; repeatable; VALUE is read as JSON if it parses")
        p.add_argument("--retrain", action="store_true", help="train again even if a "
                       "matching checkpoint exists")


def build_parser() -> argparse.ArgumentParser:
    from benchmark.data.eth_ucy import folds as eth_ucy_folds
    from benchmark.data.eth_ucy.folds import SCENES as ETH_UCY_SCENES
    from benchmark.pose import BACKENDS as POSE_BACKENDS

    parser = argparse.ArgumentParser(prog="pedbench", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    parser.add_argument("--builtin-only", action="store_true", default=None,
                        help="use only pedbench's own predictors (also "
                        "PEDBENCH_DISABLE_PLUGIN_AUTOLOAD=1)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("list", help="predictors found, with package and version")
    _add_common(p, dataset=False)
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("run", help="train if needed, evaluate, record, print the table")
    p.add_argument("--predictor", action="append", required=True,
                   help="predictor name, repeatable, or 'all'")
    _add_common(p, results=True, train=True)
    p.add_argument("--seeds", type=_whole(1), metavar="N",
                   help="train and score seeds 0 to N - 1 of each learned predictor, one "
                   "record each (default 1; --seed S instead runs the one seed S)")
    p.add_argument("--no-intervals", action="store_true", help="print values only")
    _add_scheduler_flag(p, "predictor and seed (a seed waits for the same seed of what it "
                        "requires)", "the dataset, the cache and --results",
                        "; the cluster is reached before any work, or the run is refused, "
                        "and runs every job, also a lone one")
    p.add_argument("--workers", type=int, default=1,
                   help="worker processes of --scheduler local (default 1)")
    p.add_argument("--verify", action="store_true",
                   help="hash every dataset file first (as 'pedbench verify'), which also "
                   "catches a file changed on disk after an earlier run checked it")
    p.set_defaults(func=cmd_run, seed=None)

    p = sub.add_parser("train", help="train only")
    p.add_argument("--predictor", required=True)
    _add_common(p, train=True)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("compare", help="paired bootstrap differences with 95 %% intervals",
                       description="Paired differences A - B with 95 % intervals and "
                       "Holm-adjusted verdicts, from the stored per-instance values of every "
                       "seed of A and B: a two-level bootstrap over training seeds and "
                       "pedestrians. Each cell states its instances and pedestrians; under 20 "
                       "pedestrians there is no verdict.")
    p.add_argument("--predictor", action="append", required=True, help="A, then B")
    _add_common(p, results=True)
    p.add_argument("--baseline", metavar="DIR",
                   help="read B from this records folder, e.g. the committed "
                   "leaderboard/records, instead of --results")
    p.add_argument("--subset", action="append",
                   help="an evaluation set both records hold (repeatable; default: every "
                   "one): full, motion_changes, or one the dataset declares, e.g. initiation")
    p.add_argument("--metric", help="one metric (default: all shared)")
    p.add_argument("--horizon", type=float, help="one horizon in seconds, e.g. 3.0")
    p.add_argument("--resample", choices=["pedestrians", "instances"], default="pedestrians",
                   help="pedestrians (default): seeds, then pedestrians with all their "
                   "windows; instances: the older interval over independent instances")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("leaderboard", help="regenerate Markdown and LaTeX from the records")
    _add_common(p, dataset=False, results=True)
    p.add_argument("--dataset", action="append", help="only these datasets (repeatable); with "
                   "--submissions, the one build (folder or cached name) they are checked on")
    p.add_argument("--out", default="leaderboard", help="output folder (default ./leaderboard)")
    p.add_argument("--no-figures", action="store_true",
                   help="skip the PNGs (metrics against horizon, mode-weight reliability)")
    p.add_argument("--submissions", metavar="DIR",
                   help="build it from the submission archives in DIR instead of a records "
                   "folder; each is validated, and refused ones are listed with the reason")
    p.add_argument("--html", action="store_true",
                   help="also write the static web site (OUT/html/: a page per dataset and an "
                   "index, opens from disk)")
    p.set_defaults(func=cmd_leaderboard)

    p = sub.add_parser("submit", help="record(s), per-instance values and provenance of a "
                       "predictor's run group, one archive")
    p.add_argument("--predictor", required=True)
    _add_common(p, results=True)
    p.add_argument("--out", required=True, help="archive to write (a zip, e.g. NAME.zip)")
    described = p.add_mutually_exclusive_group()
    described.add_argument("--description", metavar="TEXT", help="the method, in free text")
    described.add_argument("--description-file", metavar="FILE",
                           help="the method, in free text, from a UTF-8 file")
    p.add_argument("--forecasts", action="append", metavar="FILE",
                   help="the forecast file a forecast-file record scored (repeatable, one "
                   "per seed; matched by SHA-256)")
    p.set_defaults(func=cmd_submit)

    p = sub.add_parser("validate", help="recompute and check a submission; refuse tampering")
    p.add_argument("archive", metavar="FILE", help="a submission archive")
    _add_common(p)
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("upgrade-records", help="rewrite records of an older pedbench in the "
                       "current format from their own per-instance values")
    _add_common(p, results=True)
    p.set_defaults(func=cmd_upgrade_records)

    p = sub.add_parser("show", help="history crops and bird's-eye forecast of one instance")
    p.add_argument("--predictor", required=True)
    p.add_argument("--instance", type=int, required=True, help="instance id")
    p.add_argument("--split", default="test", choices=["train", "val", "test"])
    p.add_argument("--out", required=True, help="PNG file to write")
    _add_common(p, train=True)
    p.set_defaults(func=cmd_show)

    p = sub.add_parser("synth", help="write a synthetic nuScenes-format dataroot")
    p.add_argument("--out", required=True)
    p.add_argument("--scenes", type=_whole(1),
                   help="scenes drawn one test scene in four (default: the embedded world's)")
    p.add_argument("--test-scenes", type=_whole(1),
                   help="test scenes in all, the added ones after the --scenes ones (default: "
                        "the embedded world's, or one in four with another --scenes)")
    p.add_argument("--seed", type=_seed)
    p.add_argument("--smoothing", type=_amount(0), metavar="SECONDS",
                   help="retrospective smoothing window of the annotations")
    p.add_argument("--cue-lead", type=_amount(0), metavar="SECONDS",
                   help="body cue lead before motion initiation")
    p.add_argument("--position-noise", type=_amount(0), metavar="METRES")
    p.add_argument("--keyframe-hz", type=_amount(0, above=True))
    p.add_argument("--pedestrians", type=_whole(1), help="pedestrians per scene")
    p.add_argument("--image-size", metavar="WxH")
    p.add_argument("--workers", type=_whole(1), default=max(1, os.cpu_count() or 1))
    _add_global_flags(p)
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("build", help="build a dataset from a source")
    bsub = p.add_subparsers(dest="source", required=True, metavar="SOURCE")
    b = bsub.add_parser("nuscenes", help="NuScenes-Appearance from a nuScenes dataroot")
    b.add_argument("--dataroot", required=True)
    b.add_argument("--version", required=True, help="e.g. v1.0-trainval or v1.0-mini")
    b.add_argument("--out", required=True)
    b.add_argument("--anchor", default="all", choices=["all", "keyframe"],
                   help="keyframe: the causal variant (t0 only at keyframes)")
    b.add_argument("--stride", type=_whole(1), default=1, help="steps between instances")
    b.add_argument("--crop-size", type=_whole(8, 512), default=96,
                   help="side of the stored square crops, 8 to 512 pixels (default 96)")
    b.add_argument("--workers", type=_whole(1), default=max(1, min(os.cpu_count() or 1, 8)),
                   help="processes that decode and cut scenes (default: the cores, at most 8; "
                   "never more than the cores or the scenes); the dataset is identical for any "
                   "number")
    _add_scheduler_flag(b, "scene", "--dataroot and --out")
    b.add_argument("--name", help="dataset name of letters, digits, _ . + - (default: the "
                   "output folder's name made one: 'my set' gives 'my-set')")
    b.add_argument("--seed", type=_seed, default=0, help="seed of the train/val division")
    b.add_argument("--min-box-height-px", type=_amount(0),
                   help="smallest kept box height at 900 px image height (default 20)")
    b.add_argument("--min-inside-fraction", type=_amount(0, 1),
                   help="least share of the box area on the image (default 0.5)")
    b.add_argument("--min-depth-m", type=_amount(0),
                   help="every box corner at least this far in front of the camera (default 0.1)")
    b.add_argument("--pose", choices=POSE_BACKENDS,
                   help="fill keypoints.npy with this pose backend (oracle: the synthetic "
                   "world's true joints; blazepose: needs pedbench[pose])")
    _add_global_flags(b)
    b.set_defaults(func=cmd_build)
    b = bsub.add_parser("eth-ucy", help="ETH/UCY (Social-GAN text format), one fold or all")
    b.add_argument("--path", required=True, help=f"folder holding {'/ '.join(ETH_UCY_SCENES)}/")
    b.add_argument("--scene", required=True,
                   choices=[*ETH_UCY_SCENES, "all"])
    b.add_argument("--out", required=True, help="dataset folder (with --scene all: a parent)")
    b.add_argument("--min-pedestrians", type=_whole(1), default=eth_ucy_folds.MIN_PEDESTRIANS,
                   help="complete pedestrians a window needs (default %(default)s, Social-GAN's; "
                   "1 keeps all)")
    b.add_argument("--frame-step", default=eth_ucy_folds.FRAME_STEP, type=_frame_step,
                   metavar="N|any", help="frame-id spacing required inside a track (default "
                   "%(default)s); 'any' slides over distinct frame ids as Social-GAN does")
    _add_global_flags(b)
    b.set_defaults(func=cmd_build)

    p = sub.add_parser("verify", help="check every file hash of a dataset")
    p.add_argument("dataset", nargs="?", help="dataset folder or name (default: synthetic)")
    _add_global_flags(p)
    p.set_defaults(func=cmd_verify)

    p = sub.add_parser("keypoints", help="add pose keypoints to a built dataset (no image "
                       "is decoded again; resumable)")
    p.add_argument("dataset", nargs="?", help="dataset folder or name (default: synthetic)")
    p.add_argument("--pose", required=True, choices=POSE_BACKENDS)
    p.add_argument("--dataroot", help="the synthetic dataroot the dataset was built from "
                   "(oracle; default for the embedded dataset)")
    p.add_argument("--workers", type=_whole(1), default=1,
                   help="processes that estimate chunks of crops (blazepose; default 1: this "
                   "process); the keypoints are identical for any number")
    _add_scheduler_flag(p, "chunk of crops (blazepose)", "the dataset")
    _add_global_flags(p)
    p.set_defaults(func=cmd_keypoints)

    p = sub.add_parser("info", help="counts per split and subset, source, options")
    p.add_argument("dataset", nargs="?", help="dataset folder or name (default: synthetic)")
    _add_global_flags(p)
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("export", help="what History holds, per instance, for any framework; "
                       "no future or evaluation-set membership in the test split")
    p.add_argument("--split", default="test", choices=["train", "val", "test"],
                   help="split to export (default test; train and val include the future)")
    p.add_argument("--out", required=True, help="folder to write (empty, new, or an earlier "
                   "export, which is replaced)")
    p.add_argument("--inputs", metavar="NAME,...", help="inputs to write, of positions, "
                   "crops, keypoints, views (default: every one the dataset has)")
    _add_common(p)
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("score", help="score a forecast file made by any framework, as a "
                       "plugin's forecasts are scored, into a record")
    p.add_argument("--forecasts", required=True, metavar="FILE",
                   help=".npz of instance_id, means, weights and optionally covariances "
                   "(docs/forecast-files.md)")
    p.add_argument("--name", required=True, help="the record's predictor name")
    p.add_argument("--inputs", metavar="NAME,...", help="inputs the forecasts used, of "
                   "positions, crops, keypoints, views (default positions)")
    p.add_argument("--no-intervals", action="store_true", help="print values only")
    _add_common(p, results=True)
    p.set_defaults(func=cmd_score)

    from benchmark.experiments.command import add_parser as add_experiment_parser

    add_experiment_parser(sub, _add_global_flags)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    interrupted = _watch_interrupts()
    try:
        return args.func(args)
    except PedbenchError as exc:
        if args.debug:
            raise
        print(f"pedbench: error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # the system refused a file: a full or read-only disk, a link loop
        if args.debug:
            raise
        from benchmark.fileio import os_error_sentence

        print(f"pedbench: error: {os_error_sentence(exc, action='use')}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        if not interrupted():  # raised by code, not by Ctrl-C: resuming cannot help
            if args.debug:
                raise
            print("pedbench: error: KeyboardInterrupt raised without an interrupt signal "
                  "(by a predictor plugin?); --debug shows where", file=sys.stderr)
            return 1
        print("pedbench: interrupted; re-run the same command to resume", file=sys.stderr)
        return 130


_SIGINTS: list[int] = []


def _note_interrupt(signum, frame) -> None:
    _SIGINTS.append(signum)
    import signal

    signal.default_int_handler(signum, frame)


def _watch_interrupts():
    """Note each SIGINT before Python turns it into KeyboardInterrupt, so that an interrupt
    from the keyboard can be told from a KeyboardInterrupt a plugin raises; returns a
    function saying whether one came."""
    import signal
    import threading

    _SIGINTS.clear()
    handler = signal.getsignal(signal.SIGINT)
    if handler == signal.SIG_IGN:  # no SIGINT can arrive (e.g. a background job)
        return lambda: False
    if threading.current_thread() is not threading.main_thread() or \
            handler not in (signal.default_int_handler, _note_interrupt):
        return lambda: True  # someone else handles SIGINT: trust every KeyboardInterrupt
    signal.signal(signal.SIGINT, _note_interrupt)
    return lambda: bool(_SIGINTS)


if __name__ == "__main__":
    sys.exit(main())

"""The ``pedbench`` command line: a small set of verbs over the harness.

Errors a user can act on (:class:`benchmark.errors.PedbenchError`) are printed as one
sentence; ``--debug`` shows the traceback. Exit status: 0 on success, 1 on an error, 2 on a
usage error, 130 when interrupted.
"""

from __future__ import annotations

import argparse
import json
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
        # Fewest inputs first: the trajectory predictors (cv, da, dipa) before the
        # appearance ones, so that app_net's warm start finds dipa's checkpoint and does
        # not train the same DiPA again; a plugin that fails to load goes last.
        order: dict[str, int] = {}
        for row in registry.listing(builtin_only=args.builtin_only):
            order[row.plugin.name] = len(row.inputs) if row.inputs is not None else 99
        return sorted(order, key=lambda name: (order[name], name))
    for name in args.predictor:
        registry.resolve(name, builtin_only=args.builtin_only)  # fail early on a typo
    return args.predictor


def cmd_run(args: argparse.Namespace) -> int:
    from benchmark import runner
    from benchmark.data.catalog import resolve_dataset

    names = _run_names(args)
    config = _predictor_config(args)
    if config and len(names) > 1:
        raise PedbenchError("--config and --epochs apply to one predictor; run the others "
                            "separately")
    base = runner.RunConfig(
        predictor=names[0], dataset=args.dataset, results_dir=_results_dir(args),
        config=config, seed=args.seed, retrain=args.retrain,
        progress=not args.no_progress, builtin_only=args.builtin_only,
    )
    dataset = resolve_dataset(args.dataset, progress=base.progress)
    if len(names) == 1:
        try:
            outcome = runner.run(base, dataset)
        except runner.SkipPredictor as exc:
            print(f"pedbench: skipping {names[0]}: {exc}", file=sys.stderr)
            return 0
        _print_run(outcome.record, outcome.path, args)
        return 0
    # Several predictors: each in a fresh process, so that none runs in the memory and
    # library state an earlier one left (after app_net's training in the same process
    # app_pose trained in 302.7 s, after only its evaluation in 227.3 s; perf/RESULTS.md)
    # and each one's memory is returned when it ends.
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from benchmark.results import read_record

    failures = 0
    with ProcessPoolExecutor(max_workers=1, max_tasks_per_child=1,
                             mp_context=multiprocessing.get_context("spawn")) as pool:
        for name in names:
            cfg = replace(base, predictor=name, dataset=dataset.path)
            status, detail = pool.submit(_run_one, cfg).result()
            if status == "skip":
                print(f"pedbench: skipping {name}: {detail}", file=sys.stderr)
            elif status == "error":
                failures += 1
                print(f"pedbench: error: {name}: {detail}", file=sys.stderr)
            else:
                _print_run(read_record(Path(detail)), Path(detail), args)
    return 1 if failures else 0


def _run_one(cfg: Any) -> tuple[str, str]:
    """One predictor's run in a worker process: ("ok", record path), ("skip", reason) or
    ("error", message)."""
    from benchmark import runner

    try:
        return "ok", str(runner.run(cfg).path)
    except runner.SkipPredictor as exc:
        return "skip", str(exc)
    except PedbenchError as exc:
        return "error", str(exc)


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
    state = runner.trained(cfg, dataset, plugin, predictor)
    verb = f"trained in {state.train_s:.1f} s" if state.trained_now else "already trained"
    print(f"{plugin.name}: {verb}; checkpoint {state.directory} (sha256 {state.sha256[:12]})")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from benchmark import compare, report

    if len(args.predictor) != 2:
        raise PedbenchError("compare takes exactly two --predictor options (A and B)")
    name, fingerprint = _dataset_name(args.dataset)
    a, b = (compare.load_side(_results_dir(args), name, p, args.subset) for p in args.predictor)
    if fingerprint is not None:
        from benchmark.results import check_dataset

        for side in (a, b):
            check_dataset(side.record, name, fingerprint, f"record of {side.name}")
    differences = compare.compare(
        a, b, metric_names=[args.metric] if args.metric else None,
        horizons=[args.horizon] if args.horizon is not None else None,
    )
    note = compare.stand_in_note(differences, a.name, b.name)
    if args.json:
        payload: Any = (differences[0].as_json() if len(differences) == 1 else
                        [{"metric": d.metric, "horizon": d.horizon, **d.as_json()}
                         for d in differences])
        print(json.dumps(payload))
        if note:
            print(f"pedbench: note: {note}", file=sys.stderr)
        return 0
    print(f"{a.name} vs {b.name} on {name}, {args.subset}: paired bootstrap over "
          f"{differences[0].n if differences else 0} common test instances")
    print(report.compare_table(differences, a.name, b.name))
    if note:
        print(f"note: {note} (as in the paper's table)")
    if differences and differences[0].n < compare.MIN_PAIRED_INSTANCES:
        print(f"note: no verdict from {differences[0].n} paired instances; a verdict needs at "
              f"least {compare.MIN_PAIRED_INSTANCES}")
    return 0


def cmd_leaderboard(args: argparse.Namespace) -> int:
    from benchmark import leaderboard
    from benchmark.fileio import write_text_atomic
    from benchmark.results import load_records

    out = paths.folder_path(args.out, "--out")
    records = load_records(_results_dir(args))
    md, tex, groups = leaderboard.render(records, datasets=args.dataset or None)
    write_text_atomic(out / "LEADERBOARD.md", md)
    write_text_atomic(out / "leaderboard.tex", tex)
    written = [out / "LEADERBOARD.md", out / "leaderboard.tex"]
    if not args.no_figures:
        from benchmark import figures

        for name, members in sorted(groups.items()):
            records = [r for _, r in sorted(members, key=lambda m: m[0])]
            written.append(figures.metrics_figure(records, out / f"metrics-{name}.png"))
            reliability = figures.reliability_figure(records, out / f"reliability-{name}.png")
            if reliability is not None:
                written.append(reliability)
    for path in written:
        print(path)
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
    runner.trained(cfg, dataset, plugin, predictor)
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
        "scenes": args.scenes, "seed": args.seed, "smoothing_s": args.smoothing,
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
    out = generate(Path(args.out), replace(DEFAULT_CONFIG, **changes), workers=args.workers,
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


def _frame_step(text: str) -> int | None:
    if text == "any":
        return None
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number or 'any', got {text!r}") \
            from None


def _add_scheduler_flag(p: argparse.ArgumentParser, task: str, shared: str) -> None:
    p.add_argument("--scheduler", metavar="ADDRESS|local",
                   help=f"run one task per {task} on Dask (pedbench[dask]): 'local' starts "
                   f"--workers worker processes here; an address such as tcp://host:8786 uses "
                   f"that cluster, whose workers must see {shared} at the same paths")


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
    p.add_argument("--no-intervals", action="store_true", help="print values only")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("train", help="train only")
    p.add_argument("--predictor", required=True)
    _add_common(p, train=True)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("compare", help="paired bootstrap differences with 95 %% intervals",
                       description="Paired bootstrap differences A - B with 95 % intervals, "
                       "from the stored per-instance values. Every verdict states the number n "
                       "of paired instances; with fewer than 30 there is no verdict (the "
                       "difference and interval are still shown).")
    p.add_argument("--predictor", action="append", required=True, help="A, then B")
    _add_common(p, results=True)
    p.add_argument("--subset", default="full",
                   help="an evaluation set both records hold: full (default), motion_changes, "
                        "or one the dataset declares, e.g. initiation")
    p.add_argument("--metric", help="one metric (default: all shared)")
    p.add_argument("--horizon", type=float, help="one horizon in seconds, e.g. 3.0")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("leaderboard", help="regenerate Markdown and LaTeX from the records")
    _add_common(p, dataset=False, results=True)
    p.add_argument("--dataset", action="append", help="only these datasets (repeatable)")
    p.add_argument("--out", default="leaderboard", help="output folder (default ./leaderboard)")
    p.add_argument("--no-figures", action="store_true",
                   help="skip the PNGs (metrics against horizon, mode-weight reliability)")
    p.set_defaults(func=cmd_leaderboard)

    p = sub.add_parser("show", help="history crops and bird's-eye forecast of one instance")
    p.add_argument("--predictor", required=True)
    p.add_argument("--instance", type=int, required=True, help="instance id")
    p.add_argument("--split", default="test", choices=["train", "val", "test"])
    p.add_argument("--out", required=True, help="PNG file to write")
    _add_common(p, train=True)
    p.set_defaults(func=cmd_show)

    p = sub.add_parser("synth", help="write a synthetic nuScenes-format dataroot")
    p.add_argument("--out", required=True)
    p.add_argument("--scenes", type=int)
    p.add_argument("--seed", type=int)
    p.add_argument("--smoothing", type=float, metavar="SECONDS",
                   help="retrospective smoothing window of the annotations")
    p.add_argument("--cue-lead", type=float, metavar="SECONDS",
                   help="body cue lead before motion initiation")
    p.add_argument("--position-noise", type=float, metavar="METRES")
    p.add_argument("--keyframe-hz", type=float)
    p.add_argument("--pedestrians", type=int, help="pedestrians per scene")
    p.add_argument("--image-size", metavar="WxH")
    p.add_argument("--workers", type=int, default=max(1, os.cpu_count() or 1))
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
    b.add_argument("--stride", type=int, default=1, help="steps between instances")
    b.add_argument("--crop-size", type=int, default=96,
                   help="side of the stored square crops, 8 to 512 pixels (default 96)")
    b.add_argument("--workers", type=int, default=max(1, min(os.cpu_count() or 1, 8)),
                   help="processes that decode and cut scenes (default: the cores, at most 8; "
                   "never more than the cores or the scenes); the dataset is identical for any "
                   "number")
    _add_scheduler_flag(b, "scene", "--dataroot and --out")
    b.add_argument("--name", help="dataset name of letters, digits, _ . + - (default: the "
                   "output folder's name made one: 'my set' gives 'my-set')")
    b.add_argument("--seed", type=int, default=0, help="seed of the train/val division")
    b.add_argument("--min-box-height-px", type=float,
                   help="smallest kept box height at 900 px image height (default 20)")
    b.add_argument("--min-inside-fraction", type=float,
                   help="least share of the box area on the image (default 0.5)")
    b.add_argument("--min-depth-m", type=float,
                   help="every box corner at least this far in front of the camera (default 0.1)")
    b.add_argument("--pose", choices=POSE_BACKENDS,
                   help="fill keypoints.npy with this pose backend (oracle: the synthetic "
                   "world's true joints; blazepose: needs pedbench[pose])")
    _add_global_flags(b)
    b.set_defaults(func=cmd_build)
    b = bsub.add_parser("eth-ucy", help="ETH/UCY (Social-GAN text format), one fold or all")
    b.add_argument("--path", required=True, help="folder holding eth/ hotel/ univ/ zara1/ zara2/")
    b.add_argument("--scene", required=True,
                   choices=["eth", "hotel", "univ", "zara1", "zara2", "all"])
    b.add_argument("--out", required=True, help="dataset folder (with --scene all: a parent)")
    b.add_argument("--min-pedestrians", type=int, default=2,
                   help="complete pedestrians a window needs (Social-GAN: 2; 1 keeps all)")
    b.add_argument("--frame-step", default=10, type=_frame_step, metavar="N|any",
                   help="frame-id spacing required inside a track (default 10); 'any' slides "
                   "over distinct frame ids as Social-GAN does")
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
    p.add_argument("--workers", type=int, default=1,
                   help="processes that estimate chunks of crops (blazepose; default 1: this "
                   "process); the keypoints are identical for any number")
    _add_scheduler_flag(p, "chunk of crops (blazepose)", "the dataset")
    _add_global_flags(p)
    p.set_defaults(func=cmd_keypoints)

    p = sub.add_parser("info", help="counts per split and subset, source, options")
    p.add_argument("dataset", nargs="?", help="dataset folder or name (default: synthetic)")
    _add_global_flags(p)
    p.set_defaults(func=cmd_info)

    from benchmark.experiments.command import add_parser as add_experiment_parser

    add_experiment_parser(sub, _add_global_flags)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except PedbenchError as exc:
        if args.debug:
            raise
        print(f"pedbench: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("pedbench: interrupted; re-run the same command to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

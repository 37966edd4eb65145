"""``pedbench experiment leak``: the verb's options and what it prints."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from pathlib import Path

from benchmark.experiments import leak_plan

HELP = ("the annotation-leak experiment: worlds that differ only in annotation smoothing, "
        "each built with each anchor, dipa and the appearance predictors trained and compared "
        "on every variant, and the leak itself measured (DESIGN §10)")


def _whole(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None


def add_parser(sub: argparse._SubParsersAction,
               add_global_flags: Callable[[argparse.ArgumentParser], None]) -> None:
    p = sub.add_parser("experiment", help="run an experiment (a grid of datasets)")
    esub = p.add_subparsers(dest="experiment", required=True, metavar="EXPERIMENT")
    e = esub.add_parser("leak", help=HELP, description=HELP[0].upper() + HELP[1:] + ".")
    default_levels = ",".join(f"{v:g}" for v in leak_plan.DEFAULT_SMOOTHING_S)
    e.add_argument("--smoothing", metavar="S,S,...",
                   help=f"annotation smoothing levels, seconds, each in [0, 5] (default "
                   f"{default_levels}); synthetic world only")
    e.add_argument("--anchors", default="all,keyframe", help="builder anchors (default "
                   "all,keyframe)")
    e.add_argument("--predictors", default=",".join(leak_plan.DEFAULT_PREDICTORS),
                   help="predictors, including dipa, the baseline (default dipa,app_pose)")
    e.add_argument("--seeds", type=_whole, default=1, help="training seeds 0..N-1 (default 1)")
    e.add_argument("--scenes", type=_whole, default=leak_plan.DEFAULT_SCENES,
                   help=f"scenes of the synthetic world (default {leak_plan.DEFAULT_SCENES})")
    e.add_argument("--epochs", type=_whole, default=leak_plan.DEFAULT_EPOCHS,
                   help=f"training epochs of every predictor (default "
                   f"{leak_plan.DEFAULT_EPOCHS}; the same in every variant)")
    e.add_argument("--out", default="leak-experiment",
                   help="experiment folder (default ./leak-experiment); re-run to resume")
    e.add_argument("--dataroot", help="a real nuScenes dataroot: the anchor axis only")
    e.add_argument("--version", help="its table folder, e.g. v1.0-trainval")
    e.add_argument("--workers", type=_whole, default=max(1, min(os.cpu_count() or 1, 8)),
                   help="variants run at once (and rendering processes); default: the cores")
    e.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the variants on the Dask cluster at ADDRESS (tcp://host:8786), "
                   "or 'local' for a LocalCluster; needs pedbench[dask] and a shared --out")
    add_global_flags(e)
    e.set_defaults(func=cmd_experiment)


def cmd_experiment(args: argparse.Namespace) -> int:
    from benchmark import paths
    from benchmark.experiments import leak
    from benchmark.experiments.leak_plan import ExperimentError
    from benchmark.experiments.timings import Timings, stage_totals

    if args.workers < 1:
        raise ExperimentError(f"--workers must be at least 1, got {args.workers}")
    out = paths.folder_path(args.out, "--out")
    plan = leak_plan.make_plan(
        out, smoothing=args.smoothing, anchors=args.anchors, predictors=args.predictors,
        seeds=args.seeds, scenes=args.scenes, epochs=args.epochs,
        dataroot=Path(args.dataroot) if args.dataroot else None, version=args.version,
        builtin_only=args.builtin_only)
    answer = leak.run(plan, scheduler=args.scheduler, workers=args.workers,
                      progress=not args.no_progress)
    print(answer.read_text("utf-8"))
    totals = stage_totals(Timings(plan.out / "timings.json").values)
    print("seconds per stage (all runs): " + ", ".join(f"{k} {v:g}" for k, v in totals.items()),
          file=sys.stderr)
    for name in ("LEAK.md", "leak.tex", "leak.png"):
        print(plan.out / name)
    return 0

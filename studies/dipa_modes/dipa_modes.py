"""How good DiPA's mode weights are: the most probable mode and the weighted modes against
constant velocity (paired 95 % intervals), closest-mode accuracy, calibration and training
time, for one DiPA configuration on one or more datasets.

Usage::

    PEDBENCH_HOME=/tmp/dipa-home python studies/dipa_modes/dipa_modes.py --dataset DATASET
        [--dataset DATASET ...] [--seed 0] [--threads 1] [--save DIR | --trained]
        [key=value ...]

Each ``--dataset`` is a dataset folder or cached name (default: the embedded synthetic
dataset). Trailing ``key=value`` pairs are DiPA options (e.g. ``mode_weight=2``). With
``--trained`` nothing is trained: the checkpoint that ``pedbench run``/``train`` left in
``$PEDBENCH_HOME`` for these options is evaluated. One JSON line per dataset goes to stdout:

- ``train_s``, ``epochs_run``, ``best_epoch``: training on ``--threads`` torch threads
  (``train_s`` is null with ``--trained``).
- per evaluation set and horizon: ``predRMS`` and ``expRMS`` of DiPA minus CV's RMS with
  the paired bootstrap interval of ``pedbench compare`` (2000 resamples, seed 0),
  ``minADE``/``minFDE`` and ``NLL``.
- ``calibration`` at the last horizon: mean top weight and how often the top mode is the
  closest one, and the expected calibration error over every mode's weight (10 equal-width
  bins, frequency that the mode is the closest at the last horizon, weighted by bin count).

The numbers are the same as ``pedbench run`` + ``pedbench compare`` would give for the same
options and seed (same training, same metric code); this script only skips the records so
that many configurations can be tried quickly.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from benchmark import metrics
from benchmark.checkpoints import checkpoint_dir
from benchmark.data.catalog import resolve_dataset
from benchmark.data.format import Dataset
from benchmark.protocol import Forecast
from predictors.cv import ConstantVelocity
from predictors.dipa import DiPA
from predictors.models.losses import MEAN_MODE

RESAMPLES, SEED = 2000, 0  # as benchmark.compare
BINS = 10


def calibration(forecast: Forecast, future: np.ndarray, step: int) -> dict[str, float]:
    """Top-mode confidence and accuracy and the all-mode ECE at 1-based ``step``."""
    final = np.linalg.norm(forecast.means[:, :, step - 1] - future[:, None, step - 1], axis=-1)
    closest = final.argmin(axis=1)
    weights = forecast.weights
    top = weights.argmax(axis=1)
    hit = (np.arange(weights.shape[1])[None] == closest[:, None]).astype(float)
    bins = np.minimum((weights * BINS).astype(int), BINS - 1).ravel()
    count = np.bincount(bins, minlength=BINS)
    confidence = np.bincount(bins, weights.ravel(), minlength=BINS)
    frequency = np.bincount(bins, hit.ravel(), minlength=BINS)
    filled = count > 0
    ece = np.abs(confidence[filled] - frequency[filled]).sum() / count.sum()
    return {"top_weight": float(weights.max(axis=1).mean()),
            "top_is_closest": float((top == closest).mean()), "ece": float(ece),
            "top_is_mean_mode": float((top == MEAN_MODE).mean()),
            "mean_mode_weight": float(weights[:, MEAN_MODE].mean()),
            "mean_mode_is_closest": float((closest == MEAN_MODE).mean())}


def evaluate(dataset: Dataset, predictor: DiPA) -> dict[str, object]:
    out: dict[str, object] = {}
    steps = dataset.horizon_steps
    for name in dataset.evaluation_sets:
        split = dataset.evaluation_set(name)
        history = split.history_batch(np.arange(len(split)), frozenset({"positions"}))
        forecast = predictor.predict(history)
        ours = metrics.per_instance(forecast, split.future, steps)
        cv = metrics.per_instance(ConstantVelocity().predict(history), split.future, steps)
        block: dict[str, object] = {"n": len(split)}
        for horizon_s, step in zip(dataset.horizons_s, steps, strict=True):
            row: dict[str, object] = {}
            for metric in ("predRMS", "expRMS"):
                diff, low, high = metrics.paired_bootstrap(
                    metric, ours[metric][step], cv["RMS"][step], resamples=RESAMPLES, seed=SEED)
                row[metric] = round(metrics.aggregate(metric, ours[metric][step]), 4)
                row[f"{metric}-cv"] = [round(float(v), 4) for v in (diff, low, high)]
            row["cvRMS"] = round(metrics.aggregate("RMS", cv["RMS"][step]), 4)
            mean_mode = forecast.means[:, MEAN_MODE, step - 1] - split.future[:, step - 1]
            row["mode0RMS"] = round(float(np.sqrt(np.square(mean_mode).sum(-1).mean())), 4)
            for metric in ("minADE", "minFDE", "NLL"):
                row[metric] = round(metrics.aggregate(metric, ours[metric][step]), 4)
            block[f"{horizon_s:.1f}"] = row
        block["calibration"] = calibration(forecast, split.future, steps[-1])
        out[name] = block
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", action="append", default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--save", type=Path, default=None,
                        help="folder to write each dataset's checkpoint into (one per dataset)")
    parser.add_argument("--trained", action="store_true",
                        help="evaluate the checkpoint in $PEDBENCH_HOME instead of training")
    parser.add_argument("options", nargs="*", help="DiPA options as key=value")
    args = parser.parse_args()
    options = dict(pair.split("=", 1) for pair in args.options)
    for name in args.dataset or [None]:
        dataset = resolve_dataset(name)
        predictor = DiPA(threads=args.threads, **options)
        if args.trained:
            predictor.load(checkpoint_dir(dataset, predictor.name))
            train_s = None
        else:
            start = time.perf_counter()
            # The checkpoint folder also gets the per-epoch train_log.csv (and resume.pt).
            workdir = None if args.save is None else args.save / dataset.name
            predictor.fit(dataset.split("train"), dataset.split("val"), seed=args.seed,
                          progress=False, workdir=workdir)
            train_s = round(time.perf_counter() - start, 1)
            if args.save is not None:
                predictor.save(args.save / dataset.name)
        line = {"dataset": dataset.name, "options": options, "seed": args.seed,
                "train_s": train_s, "load": round(os.getloadavg()[0], 2),
                **predictor.training, **evaluate(dataset, predictor)}
        print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()

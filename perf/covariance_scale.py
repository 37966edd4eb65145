"""What a per-step covariance scale fitted on val would do to a trained predictor's NLL.

A post-hoc remedy for over- or under-confident mixtures: for each future step t, one number
s_t that multiplies every mode's covariance, chosen to minimise the mean NLL of the val
split at that step (a bounded search over log s in [-3, 3]). This script fits it on a
checkpoint's val forecasts and prints, per horizon, s_t and the NLL on val and test before
and after. Nothing is written and no predictor applies it: it was measured to decide
whether pedbench's predictors should (perf/RESULTS.md, "A covariance scale fitted on val").

Usage::

    python perf/covariance_scale.py --predictor dipa --dataset DATASET --checkpoint DIR
        [--predictor ... --dataset ... --checkpoint ...]

``--predictor`` is the registered name of the checkpoint's predictor (``dipa``,
``app_pose``, ``app_net``): its own ``load`` reads the folder, gain included.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy.optimize import minimize_scalar

from benchmark import registry
from benchmark.data.format import open_dataset
from benchmark.errors import PedbenchError
from benchmark.metrics import mixture_nll

_BOUNDS = (-3.0, 3.0)


def forecasts(predictor, split) -> tuple[np.ndarray, ...]:
    """(means, covariances, weights, future) of a whole split, batched by what it reads."""
    inputs = frozenset(predictor.inputs)
    batch = 256 if inputs & {"crops", "keypoints"} else 8192
    parts = [(f.means, f.covariances, f.weights, future)
             for history, future in split.batches(batch, inputs=inputs)
             for f in [predictor.predict(history)]]
    return tuple(np.concatenate(column) for column in zip(*parts, strict=True))


def step_nll(data: tuple[np.ndarray, ...], step: int, scale: float) -> float:
    means, covariances, weights, future = data
    return float(np.mean(mixture_nll(means[:, :, step], scale * covariances[:, :, step],
                                     weights, future[:, step])))


def fitted_scale(val: tuple[np.ndarray, ...], step: int) -> float:
    result = minimize_scalar(lambda log_s: step_nll(val, step, float(np.exp(log_s))),
                             bounds=_BOUNDS, method="bounded")
    return float(np.exp(result.x))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--predictor", action="append", required=True)
    parser.add_argument("--dataset", action="append", required=True)
    parser.add_argument("--checkpoint", action="append", type=Path, required=True)
    args = parser.parse_args()
    if not len(args.predictor) == len(args.dataset) == len(args.checkpoint):
        parser.error("give one --dataset and one --checkpoint per --predictor")
    print("| predictor | dataset | horizon (s) | s on val | val NLL before → after "
          "| test NLL before → after |\n|---|---|---:|---:|---|---|")
    for name, dataset_path, checkpoint in zip(args.predictor, args.dataset, args.checkpoint,
                                              strict=True):
        dataset = open_dataset(dataset_path)
        _, predictor = registry.create(name)
        predictor.load(checkpoint)
        val, test = (forecasts(predictor, dataset.split(s)) for s in ("val", "test"))
        for horizon, step in zip(dataset.horizons_s, dataset.horizon_steps, strict=True):
            index = step - 1
            s = fitted_scale(val, index)
            print(f"| {name} | {dataset.name} | {horizon:g} | {s:.2f} "
                  f"| {step_nll(val, index, 1.0):+.3f} → {step_nll(val, index, s):+.3f} "
                  f"| {step_nll(test, index, 1.0):+.3f} → {step_nll(test, index, s):+.3f} |",
                  flush=True)


if __name__ == "__main__":
    try:
        main()
    except PedbenchError as exc:  # a missing or damaged dataset or checkpoint: one line
        raise SystemExit(f"covariance_scale.py: {exc}") from None

"""What a per-step covariance scale fitted on val would do to a trained predictor's NLL.

A post-hoc remedy for over- or under-confident mixtures: for each future step t, one number
s_t that multiplies every mode's covariance, chosen to minimise the mean NLL of the val
split at that step (a bounded search over log s in [-3, 3]). This script fits it on a
checkpoint's val forecasts and prints, per horizon, s_t and the NLL on val and test before
and after. Nothing is written and no predictor applies it: it was measured to decide
whether pedbench's predictors should (studies/covariance_scale).

Usage::

    python studies/covariance_scale/covariance_scale.py --dataset DATASET --checkpoint DIR
        [--dataset ... --checkpoint ...]

The checkpoint's ``config.json`` names its predictor (``dipa``, ``app_pose``, ``app_net``)
and the options it was trained with; that predictor is created with them and its own
``load`` reads the folder, gain included.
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
from predictors.models.mean_gain import batch_size
from predictors.models.modelfile import saved_config

_BOUNDS = (-3.0, 3.0)


def forecasts(predictor, split) -> tuple[np.ndarray, ...]:
    """(means, covariances, weights, future) of a whole split, batched by what it reads."""
    inputs = frozenset(predictor.inputs)
    parts = [(f.means, f.covariances, f.weights, future)
             for history, future in split.batches(batch_size(inputs), inputs=inputs)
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


def trained(checkpoint: Path):
    """The predictor a checkpoint folder was trained as, created with its saved options and
    loaded from it (also used by ``studies/gain_covariance/gain_covariance.py`` and
    ``studies/initiation_starts/initiation_starts.py``)."""
    saved = saved_config(checkpoint)
    _, predictor = registry.create(str(saved.get("predictor")), saved.get("config", {}))
    if not hasattr(predictor, "load"):
        raise PedbenchError(f"{checkpoint}: predictor {saved.get('predictor')!r} has no "
                            "trained mixture")
    predictor.load(checkpoint)
    return predictor


def with_val_and_test(dataset_path: str):
    """The dataset at ``dataset_path``; a :class:`PedbenchError` if its val or test split is
    empty (nothing to fit on or to score)."""
    dataset = open_dataset(dataset_path)
    empty = [s for s in ("val", "test") if len(dataset.split(s)) == 0]
    if empty:
        raise PedbenchError(f"dataset {dataset.name!r} has an empty {empty[0]} split: "
                            "nothing to fit on or to score")
    return dataset


def checkpoint_pairs(description: str) -> list[tuple[str, Path]]:
    """(dataset, checkpoint) pairs from repeated ``--dataset D --checkpoint DIR`` arguments."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--dataset", action="append", required=True)
    parser.add_argument("--checkpoint", action="append", type=Path, required=True)
    args = parser.parse_args()
    if len(args.dataset) != len(args.checkpoint):
        parser.error("give one --checkpoint per --dataset")
    return list(zip(args.dataset, args.checkpoint, strict=True))


def rows(dataset_path: str, checkpoint: Path) -> list[str]:
    dataset = with_val_and_test(dataset_path)
    predictor = trained(checkpoint)
    val, test = (forecasts(predictor, dataset.split(s)) for s in ("val", "test"))
    out = []
    for horizon, step in zip(dataset.horizons_s, dataset.horizon_steps, strict=True):
        index = step - 1
        s = fitted_scale(val, index)
        out.append(f"| {predictor.name} | {dataset.name} | {horizon:g} | {s:.2f} "
                   f"| {step_nll(val, index, 1.0):+.3f} → {step_nll(val, index, s):+.3f} "
                   f"| {step_nll(test, index, 1.0):+.3f} → {step_nll(test, index, s):+.3f} |")
    return out


def main() -> None:
    table = [row for pair in checkpoint_pairs(__doc__.splitlines()[0]) for row in rows(*pair)]
    print("| predictor | dataset | horizon (s) | s on val | val NLL before → after "
          "| test NLL before → after |\n|---|---|---:|---:|---|---|")
    print("\n".join(table))

if __name__ == "__main__":
    try:
        main()
    except PedbenchError as exc:  # a missing or damaged dataset or checkpoint: one line
        raise SystemExit(f"covariance_scale.py: {exc}") from None

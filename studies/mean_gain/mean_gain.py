"""The mean mode's gain of a trained DiPA checkpoint: the one fitted on val (what the
predictor applies) and, for explanation only, the same least-squares fit on the test split.

Usage::

    python studies/mean_gain/mean_gain.py --dataset DATASET --checkpoint DIR \\
        [--dataset ... --checkpoint ...]

Both are unclipped (``predictors.models.mean_gain.fit_gain(..., clip=False)``) and computed
from the network's own forecast (gain 1); nothing is written.

``--axes`` adds a second table: the same least-squares gains split into the component of
the correction along each agent's heading and the one across it (the agent frame of
:mod:`predictors.models.frames`), on val and on test, and the test split's RMS distance at the
last step for constant velocity, the one val gain and the two val gains: whether a gain per
axis would reach what one gain cannot.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from benchmark.data.format import open_dataset
from benchmark.errors import PedbenchError
from predictors.cv import velocities
from predictors.dipa import DiPA
from predictors.models import frames
from predictors.models.mean_gain import cv_path, fit_gain
from predictors.models.modelfile import saved_config

#: Walkers, for the error decomposition of ``--axes``: last observed speed above this (m/s).
WALKING_MPS = 0.3


def agent_axes(predictor: DiPA, split) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, T, 2) mode-0 correction to constant velocity and (N, T, 2) true residual from it,
    both rotated into each agent's frame (x along the heading, y across it), and (N,) last
    observed speeds (m/s)."""
    corrections, residuals, speeds = [], [], []
    for history, future in split.batches(8192):
        velocity = velocities(history.positions[:, -2:], history.timestamps[-2:])[:, 0]
        speeds.append(np.hypot(velocity[:, 0], velocity[:, 1]))
        anchor = cv_path(history)
        rotation = frames.rotations(frames.estimate_heading(history.positions,
                                                            history.timestamps))
        zero = np.zeros((len(anchor), 2))
        corrections.append(frames.to_agent(predictor.predict(history).means[:, 0] - anchor,
                                           zero, rotation))
        residuals.append(frames.to_agent(future - anchor, zero, rotation))
    return np.concatenate(corrections), np.concatenate(residuals), np.concatenate(speeds)


def walker_errors(correction: np.ndarray, residual: np.ndarray, speed: np.ndarray,
                  gain: float) -> str:
    """Mean along-track error, RMS along and RMS across at the last step of the walkers'
    forecasts CV + gain × correction, metres."""
    error = (gain * correction[:, -1] - residual[:, -1])[speed > WALKING_MPS]
    if len(error) == 0:
        return "— / — / —"
    return (f"{np.mean(error[:, 0]):+.2f} / {np.sqrt(np.mean(error[:, 0] ** 2)):.2f} / "
            f"{np.sqrt(np.mean(error[:, 1] ** 2)):.2f}")


def axis_gains(correction: np.ndarray, residual: np.ndarray) -> tuple[float, float]:
    return tuple(float(np.sum(correction[..., a] * residual[..., a])
                       / np.sum(correction[..., a] ** 2)) for a in (0, 1))


def last_step_rms(correction: np.ndarray, residual: np.ndarray, gains) -> float:
    error = np.asarray(gains) * correction[:, -1] - residual[:, -1]
    return float(np.sqrt(np.mean(np.sum(error**2, axis=-1))))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", action="append", required=True)
    parser.add_argument("--checkpoint", action="append", type=Path, required=True)
    parser.add_argument("--axes", action="store_true",
                        help="also the gains along and across the heading")
    args = parser.parse_args()
    if len(args.dataset) != len(args.checkpoint):
        parser.error("give one --checkpoint per --dataset")
    rows, axes, walkers = [], [], []
    for dataset_path, checkpoint in zip(args.dataset, args.checkpoint, strict=True):
        dataset = open_dataset(dataset_path)
        empty = [s for s in ("val", "test") if len(dataset.split(s)) == 0]
        if empty:  # fit_gain would report 1 for it, which says nothing
            raise SystemExit(f"mean_gain.py: dataset {dataset.name!r} has an empty {empty[0]} "
                             "split: no gain to fit on it")
        saved = saved_config(checkpoint)
        if saved.get("predictor") != "dipa":
            raise SystemExit(f"mean_gain.py: {checkpoint} holds a {saved.get('predictor')!r} "
                             "checkpoint, not a dipa one")
        predictor = DiPA(**saved.get("config", {}))  # the options it was trained with
        predictor.load(checkpoint)
        predictor.mean_gain = 1.0
        gains = [fit_gain(predictor.predict, dataset.split(s), predictor.inputs, clip=False)
                 for s in ("val", "test")]
        rows.append(f"| {dataset.name} | {gains[0]:.2f} | {gains[1]:.2f} |")
        if args.axes:
            (val_c, val_r, _), (test_c, test_r, speed) = (
                agent_axes(predictor, dataset.split(s)) for s in ("val", "test"))
            along, across = axis_gains(val_c, val_r)
            test_gains = axis_gains(test_c, test_r)
            rms = [last_step_rms(test_c, test_r, g) for g in ((0.0, 0.0), (gains[0],) * 2,
                                                              (along, across))]
            axes.append(f"| {dataset.name} | {along:.2f} / {across:.2f} | {test_gains[0]:.2f} /"
                        f" {test_gains[1]:.2f} | {rms[0]:.3f} | {rms[1]:.3f} | {rms[2]:.3f} |")
            walkers.append(f"| {dataset.name} | {int(np.sum(speed > WALKING_MPS))} | "
                           f"{walker_errors(test_c, test_r, speed, 0.0)} | "
                           f"{walker_errors(test_c, test_r, speed, gains[0])} |")
    print("| dataset | gain on val | gain on test (not used) |\n|---|---:|---:|")
    print("\n".join(rows))
    if axes:
        print("\n| dataset | val gain along / across | test gain along / across (not used) "
              "| test RMS at the last step: CV | one val gain | two val gains |\n"
              "|---|---|---|---:|---:|---:|")
        print("\n".join(axes))
        print(f"\nTest walkers (last observed speed > {WALKING_MPS} m/s), error at the last "
              "step, metres: mean along-track / RMS along / RMS across\n\n"
              "| dataset | walkers | CV | mode 0 with the val gain |\n|---|---:|---|---|")
        print("\n".join(walkers))


if __name__ == "__main__":
    try:
        main()
    except PedbenchError as exc:  # a missing or damaged dataset or checkpoint: one line
        raise SystemExit(f"{Path(__file__).name}: {exc}") from None

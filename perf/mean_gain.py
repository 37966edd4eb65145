"""The mean mode's gain of a trained DiPA checkpoint: the one fitted on val (what the
predictor applies) and, for explanation only, the same least-squares fit on the test split.

Usage::

    python perf/mean_gain.py --dataset DATASET --checkpoint DIR [--dataset ... --checkpoint ...]

Both are unclipped (``predictors.calibration.fit_gain(..., clip=False)``) and computed
from the network's own forecast (gain 1); nothing is written.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from benchmark.data.format import open_dataset
from benchmark.errors import PedbenchError
from predictors.calibration import fit_gain
from predictors.dipa import DiPA


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", action="append", required=True)
    parser.add_argument("--checkpoint", action="append", type=Path, required=True)
    args = parser.parse_args()
    if len(args.dataset) != len(args.checkpoint):
        parser.error("give one --checkpoint per --dataset")
    print("| dataset | gain on val | gain on test (not used) |\n|---|---:|---:|")
    for dataset_path, checkpoint in zip(args.dataset, args.checkpoint, strict=True):
        dataset = open_dataset(dataset_path)
        predictor = DiPA()
        predictor.load(checkpoint)
        predictor.mean_gain = 1.0
        gains = [fit_gain(predictor.predict, dataset.split(s), predictor.inputs, clip=False)
                 for s in ("val", "test")]
        print(f"| {dataset.name} | {gains[0]:.2f} | {gains[1]:.2f} |")


if __name__ == "__main__":
    try:
        main()
    except PedbenchError as exc:  # a missing or damaged dataset or checkpoint: one line
        raise SystemExit(f"{Path(__file__).name}: {exc}") from None

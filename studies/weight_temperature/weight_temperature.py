"""What a post-hoc temperature on DiPA's mode weights would trade: calibration against
expected error.

Loads a trained DiPA checkpoint, predicts the val and test splits once, and rescales the
log mode weights by 1/T for a few temperatures T (the most probable mode, so predRMS, minADE
and minFDE, do not change). Prints per T: the expected calibration error (ECE) of the
weights and the cross-entropy of the closest mode at the last horizon on val and test, and
the test split's expRMS and NLL at 1 s and 3 s.

    PEDBENCH_HOME=/tmp/fresh python studies/weight_temperature/weight_temperature.py \
        --dataset /tmp/fresh/datasets/synthetic \
        --checkpoint /tmp/fresh/checkpoints/synthetic-18f941e9d63b/dipa
"""

from __future__ import annotations

import argparse

import numpy as np

from benchmark import metrics
from benchmark.data.format import open_dataset
from benchmark.protocol import Forecast
from predictors.dipa import DiPA

TEMPERATURES = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0)


def tempered(weights: np.ndarray, temperature: float) -> np.ndarray:
    logw = np.log(np.clip(weights, 1e-300, None)) / temperature
    w = np.exp(logw - logw.max(axis=1, keepdims=True))
    return w / w.sum(axis=1, keepdims=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--checkpoint", required=True)
    args = parser.parse_args()
    dataset = open_dataset(args.dataset)
    predictor = DiPA(threads=1)
    predictor.load(args.checkpoint)
    steps = dataset.manifest["horizon_steps"] if "horizon_steps" in dataset.manifest else None
    forecasts = {}
    for name in ("val", "test"):
        split = dataset.split(name)
        history = split.history_batch(np.arange(len(split)), frozenset({"positions"}))
        forecasts[name] = (predictor.predict(history), split.future)
    last = forecasts["test"][1].shape[1]
    steps = steps or (last // 3, 2 * last // 3, last)
    print("T     val ECE  val CE   test ECE test CE  test expRMS(1s, 3s)  test NLL(1s, 3s)")
    for t in TEMPERATURES:
        row = [f"{t:<5}"]
        for name in ("val", "test"):
            fc, future = forecasts[name]
            w = tempered(fc.weights, t)
            closest = metrics.closest_mode(fc.means[:, :, -1], future[:, -1])
            ece = metrics.mode_calibration(w, closest).ece
            ce = -np.log(w[np.arange(len(w)), closest] + 1e-12).mean()
            row += [f"{ece:.4f} ", f"{ce:.4f} "]
        fc, future = forecasts["test"]
        s = metrics.summarize(Forecast(fc.means, fc.covariances, tempered(fc.weights, t)),
                              future, (steps[0], steps[-1]))
        row += [f"{s['expRMS'][steps[0]]:.3f}, {s['expRMS'][steps[-1]]:.3f}       ",
                f"{s['NLL'][steps[0]]:.3f}, {s['NLL'][steps[-1]]:.3f}"]
        print("  ".join(row))


if __name__ == "__main__":
    main()

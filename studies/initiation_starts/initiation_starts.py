"""How often a trained predictor's most probable mode sees a pedestrian set off.

    python studies/initiation_starts/initiation_starts.py --dataset DATASET --checkpoint DIR \\
        [--checkpoint DIR ...]
        [--moved 0.3]

On the test split's ``initiation`` set (t0 inside a cue window, so the pedestrian is about to
start), per horizon: of the instances whose true displacement from the t0 position exceeds
``--moved`` metres, the share whose most probable mode has moved at least half as far
*towards* the truth ("sees the start": its displacement is at least half the true one and
within 90° of it), the share that moves as far the *other way* (more than 90° off), and the
median ratio of the mode's displacement to the true one. A predictor that reads only the
track sees a standing pedestrian and seldom moves; the metric tables say how much better
the forecasts are, this says how often the start was seen at all. Nothing is written.

The checkpoint's ``config.json`` names its predictor; it is created with its saved options
and loaded, as in ``studies/covariance_scale``; rows are labelled by the checkpoint folder's
name (``app_net``, ``app_net@…`` for other options or seeds).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "covariance_scale"))

from covariance_scale import forecasts, trained  # noqa: E402

from benchmark.data.format import open_dataset  # noqa: E402
from benchmark.errors import PedbenchError  # noqa: E402


def start_shares(means: np.ndarray, weights: np.ndarray, future: np.ndarray,
                 origin: np.ndarray, step: int, moved: float) -> tuple[int, float, float, float]:
    """(n moved, share seen, share the wrong way, median displacement ratio) at ``step``.

    Args:
        means: (N, K, T, 2) mode means; weights: (N, K); future: (N, T, 2) truth;
        origin: (N, 2) the t0 positions; all world metres.
    """
    truth = future[:, step] - origin
    top = means[np.arange(len(means)), np.argmax(weights, axis=1), step] - origin
    true_len = np.linalg.norm(truth, axis=1)
    keep = true_len > moved
    if not keep.any():
        return 0, float("nan"), float("nan"), float("nan")
    truth, top, true_len = truth[keep], top[keep], true_len[keep]
    far = np.linalg.norm(top, axis=1) >= 0.5 * true_len
    towards = np.sum(truth * top, axis=1) > 0
    ratio = np.linalg.norm(top, axis=1) / true_len
    return int(keep.sum()), float(np.mean(far & towards)), float(np.mean(far & ~towards)), \
        float(np.median(ratio))


def rows(dataset_path: str, checkpoints: list[Path], moved: float) -> list[str]:
    dataset = open_dataset(dataset_path)
    if "initiation" not in dataset.evaluation_sets:
        raise SystemExit(f"initiation_starts.py: dataset {dataset.name!r} has no initiation "
                         "set (only datasets built from the synthetic world have one)")
    wanted = dataset.evaluation_rows("initiation")
    if wanted is None or len(wanted) == 0:
        raise SystemExit(f"initiation_starts.py: dataset {dataset.name!r} has an empty "
                         "initiation set: nothing to count")
    split = dataset.split("test").subset(wanted)
    origin = split.history[:, -1]
    out = []
    for checkpoint in checkpoints:
        predictor = trained(checkpoint)
        means, _, weights, future = forecasts(predictor, split)
        for horizon, step in zip(dataset.horizons_s, dataset.horizon_steps, strict=True):
            n, seen, wrong, ratio = start_shares(means, weights, future, origin, step - 1, moved)
            out.append(f"| {checkpoint.name} | {horizon:g} | {n} | {seen:.2f} | {wrong:.2f} "
                       f"| {ratio:.2f} |")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--checkpoint", action="append", type=Path, required=True)
    parser.add_argument("--moved", type=float, default=0.3,
                        help="count instances whose true displacement exceeds this (m)")
    args = parser.parse_args()
    if args.moved < 0:
        parser.error("--moved must be at least 0")
    table = rows(args.dataset, args.checkpoint, args.moved)
    print("| checkpoint | horizon (s) | moved | sees the start | the other way "
          "| median displacement ratio |\n|---|---:|---:|---:|---:|---:|")
    print("\n".join(table))


if __name__ == "__main__":
    try:
        main()
    except PedbenchError as exc:  # a missing or damaged dataset or checkpoint: one line
        raise SystemExit(f"initiation_starts.py: {exc}") from None

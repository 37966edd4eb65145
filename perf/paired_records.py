"""Paired differences between two records' per-instance values, for pairs that
``pedbench compare`` cannot name: the same predictor trained with two seeds, or records in
two result folders.

    python perf/paired_records.py A.instances.npz B.instances.npz [--sets full,initiation]
        [--metrics NLL,minADE] [--resamples 1000]

Prints A − B with the paired 95 % bootstrap interval of :func:`benchmark.metrics.
paired_bootstrap` (the one ``pedbench compare`` uses, seed 0) per evaluation set, metric
and horizon, as Markdown rows.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmark import metrics  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path)
    parser.add_argument("b", type=Path)
    parser.add_argument("--sets", default="full,motion_changes,initiation")
    parser.add_argument("--metrics", default="predRMS,expRMS,minADE,minFDE,NLL")
    parser.add_argument("--resamples", type=int, default=1000)
    args = parser.parse_args()
    a, b = np.load(args.a), np.load(args.b)
    for subset in args.sets.split(","):
        if not np.array_equal(a[f"{subset}/instance_id"], b[f"{subset}/instance_id"]):
            raise SystemExit(f"{args.a} and {args.b} hold other instances in {subset!r}")
        for metric in args.metrics.split(","):
            keys = sorted((k for k in a.files if k.startswith(f"{subset}/{metric}/")),
                          key=lambda k: float(k.rsplit("/", 1)[1]))
            cells = []
            for key in keys:
                diff, low, high = metrics.paired_bootstrap(metric, a[key], b[key],
                                                           resamples=args.resamples)
                cells.append(f"{diff:+.3f} [{low:+.3f}, {high:+.3f}]")
            print(f"| {subset} | {metric} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()

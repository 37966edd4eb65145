"""Paired differences between records in two result folders, for pairs that ``pedbench
compare`` cannot name in one folder: the same predictor trained with two seeds.

    python studies/paired_records/paired_records.py A_RESULTS B_RESULTS --predictor dipa \\
        [--predictor-b NAME]
        [--dataset synthetic] [--sets full,initiation] [--metrics NLL,minADE]

Prints A − B per evaluation set, metric and horizon as Markdown rows, with the paired 95 %
bootstrap interval, through ``pedbench compare``'s own code
(:func:`benchmark.compare.load_side` and :func:`benchmark.compare.compare`: the same
resamples and seed, the same checks that both records are on one build of the dataset).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from benchmark.compare import compare, load_side  # noqa: E402
from benchmark.errors import PedbenchError  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path, help="result folder of A")
    parser.add_argument("b", type=Path, help="result folder of B")
    parser.add_argument("--predictor", required=True)
    parser.add_argument("--predictor-b", help="B's predictor (default: --predictor)")
    parser.add_argument("--dataset", default="synthetic")
    parser.add_argument("--sets", default="full,motion_changes,initiation")
    parser.add_argument("--metrics", default="predRMS,expRMS,minADE,minFDE,NLL")
    args = parser.parse_args()
    for subset in args.sets.split(","):
        try:
            a = load_side(args.a, args.dataset, args.predictor, subset)
            b = load_side(args.b, args.dataset, args.predictor_b or args.predictor, subset)
            differences = compare(a, b, metric_names=args.metrics.split(","))
        except PedbenchError as exc:
            raise SystemExit(f"paired_records: {exc}") from None
        for metric in dict.fromkeys(d.metric for d in differences):
            cells = [f"{d.difference:+.3f} [{d.ci95[0]:+.3f}, {d.ci95[1]:+.3f}]"
                     for d in differences if d.metric == metric]
            n = differences[0].n
            print(f"| {subset} | {metric} | " + " | ".join(cells) + f" | n = {n} |")


if __name__ == "__main__":
    main()

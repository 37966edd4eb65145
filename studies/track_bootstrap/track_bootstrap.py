"""``pedbench compare``'s paired intervals with pedestrians resampled instead of instances.

    python studies/track_bootstrap/track_bootstrap.py RESULTS DATASET --predictor A --predictor B
        [--sets full,motion_changes,initiation] [--metrics predRMS,NLL]

``pedbench compare`` resamples test instances independently (DESIGN §8). With stride-1
windows one pedestrian gives many overlapping instances whose errors are correlated, so the
iid interval is narrower than the spread one would see over new pedestrians. This script
prints, per evaluation set, metric and horizon, A − B with compare's own interval (same
code, resamples and seed) beside a cluster bootstrap over the dataset's tracks: each
resample draws as many tracks as the set has, with replacement, and keeps every instance
of each drawn track as often as the track was drawn; the statistic is aggregated as the
metric is (mean, or root mean square). ``DATASET`` is the dataset folder the records were
scored on (its test split gives each instance's track); the records' fingerprint must be
that folder's. Without ``--sets`` every evaluation set of A's record is used and an empty
one is skipped with a note; a set with fewer than :data:`FEW_TRACKS` tracks gets a note
that its by-track interval is not to be trusted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from benchmark import metrics  # noqa: E402
from benchmark.compare import RESAMPLES, SEED, compare, load_side, stand_in  # noqa: E402
from benchmark.data.format import open_dataset  # noqa: E402
from benchmark.errors import PedbenchError  # noqa: E402

# Resamples per block of weights (bounds the (block, N) weight matrix).
_BLOCK = 200
#: Below this many tracks in a set the script says its by-track interval is not to be trusted.
FEW_TRACKS = 30


def track_bootstrap(metric: str, a: np.ndarray, b: np.ndarray, tracks: np.ndarray,
                    resamples: int = RESAMPLES, seed: int = SEED,
                    level: float = 0.95) -> tuple[float, float]:
    """Percentile interval of aggregate(A) − aggregate(B) over resampled tracks.

    Args:
        metric: a name in :data:`benchmark.metrics.METRICS` (how values aggregate).
        a, b: (N,) per-instance contributions of A and B, row for row.
        tracks: (N,) track id of each row.
    """
    rms = metrics.METRICS[metric].aggregate == "rms"
    _, index = np.unique(tracks, return_inverse=True)
    count = int(index.max()) + 1
    rng = np.random.default_rng(seed)
    stats = np.empty(resamples)
    for start in range(0, resamples, _BLOCK):
        size = min(_BLOCK, resamples - start)
        drawn = rng.multinomial(count, np.full(count, 1.0 / count), size=size)
        weights = drawn[:, index].astype(np.float64)  # (size, N) times each row is kept
        total = weights.sum(axis=1)
        mean_a, mean_b = weights @ a / total, weights @ b / total
        if rms:
            mean_a, mean_b = np.sqrt(mean_a), np.sqrt(mean_b)
        stats[start:start + size] = mean_a - mean_b
    return metrics.percentile_interval(stats, level)  # compare's own percentile rule


def rows(results: Path, dataset_dir: Path, a_name: str, b_name: str, sets: list[str] | None,
         metric_names: list[str]) -> tuple[list[str], list[str]]:
    """(Markdown rows, notes): every check passes before anything is printed. ``sets``
    None: every evaluation set of A's record, an empty one skipped with a note."""
    dataset = open_dataset(dataset_dir)
    test = dataset.split("test")
    order = np.argsort(test.instance_ids)
    out, notes = [], []
    name = dataset.manifest["name"]
    record = load_side(results, name, a_name, "full").record
    for subset in sets or record.sets:
        if sets is None and record.evaluations[subset].n == 0:
            notes.append(f"{subset}: empty (n = 0), skipped")
            continue
        a = load_side(results, name, a_name, subset)
        b = load_side(results, name, b_name, subset)
        if a.record.dataset.fingerprint != dataset.fingerprint:
            raise SystemExit(f"track_bootstrap: the records were not scored on {dataset_dir} "
                             "(fingerprints differ)")
        common, rows_a, rows_b = np.intersect1d(a.values.instance_ids, b.values.instance_ids,
                                                assume_unique=True, return_indices=True)
        at = order[np.searchsorted(test.instance_ids, common, sorter=order) % len(order)]
        if not np.array_equal(test.instance_ids[at], common):
            raise SystemExit(f"track_bootstrap: {subset}: the records hold instances that "
                             f"are not in {dataset_dir}'s test split")
        tracks = test.track_ids[at]
        count = len(np.unique(tracks))
        if count < FEW_TRACKS:
            notes.append(f"{subset}: {count} tracks; a bootstrap over so few is not to be "
                         "trusted")
        for d in compare(a, b, metric_names=metric_names):
            va = a.values.of(stand_in(d.metric, a), d.horizon)[rows_a]
            vb = b.values.of(stand_in(d.metric, b), d.horizon)[rows_b]
            low, high = track_bootstrap(d.metric, va, vb, tracks)
            out.append(f"| {subset} | {d.metric} | {d.horizon} s | {d.difference:+.3f} | "
                       f"[{d.ci95[0]:+.3f}, {d.ci95[1]:+.3f}] | [{low:+.3f}, {high:+.3f}] | "
                       f"{d.n} | {count} |")
    return out, notes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path, help="result records folder")
    parser.add_argument("dataset", type=Path, help="the dataset folder the records scored")
    parser.add_argument("--predictor", action="append", required=True)
    parser.add_argument("--sets", help="comma-separated (default: every set of A's record)")
    parser.add_argument("--metrics", default="predRMS,NLL")
    args = parser.parse_args()
    if len(args.predictor) != 2:
        raise SystemExit("track_bootstrap: give --predictor twice (A, then B)")
    try:
        table, notes = rows(args.results, args.dataset, *args.predictor,
                            args.sets.split(",") if args.sets else None,
                            args.metrics.split(","))
    except PedbenchError as exc:
        raise SystemExit(f"track_bootstrap: {exc}") from None
    print("| set | metric | horizon | A − B | iid (compare) | by track | n | tracks |")
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(table))
    for note in notes:
        print(f"\n{note}")


if __name__ == "__main__":
    main()

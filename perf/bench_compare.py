"""Time `pedbench compare` of two 3-seed run groups, every cell it prints, against the iid
compare of the same records in the same run.

The committed default-world records have one seed; seeds 1 and 2 are made by writing each
record again under those seeds (same values), which gives the size and shape of a 3-seed
comparison. Timed: reading both groups (records, per-instance files, summary checks) and
comparing every evaluation set, metric and horizon, 2,000 resamples.

    python perf/bench_compare.py [--records leaderboard/records] [--a app_net] [--b dipa]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmark import compare  # noqa: E402
from benchmark.results import read_record, read_table, record_path, write_record  # noqa: E402
from perf.timing import timed  # noqa: E402


def seeded_copy(records: Path, dataset: str, names: list[str], seeds: int, out: Path) -> None:
    for name in names:
        path = record_path(records, dataset, name)
        record, table = read_record(path), None
        table = read_table(path, record)
        for seed in range(seeds):
            write_record(record_path(out, dataset, name, seed), replace(record, seed=seed),
                         table)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=Path, default=Path("leaderboard/records"))
    parser.add_argument("--dataset", default="synthetic")
    parser.add_argument("--a", default="app_net")
    parser.add_argument("--b", default="dipa")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        seeded_copy(args.records, args.dataset, [args.a, args.b], args.seeds, out)

        def run(resample: str):
            a, b = (compare.load_group(out, args.dataset, n) for n in (args.a, args.b))
            return compare.compare(a, b, resample=resample)

        two_level, cells = timed(lambda: run("pedestrians"), args.repeats)
        iid, _ = timed(lambda: run("instances"), args.repeats)
    n = max(d.n for d in cells)
    print(f"{args.a} vs {args.b}, {args.seeds} seeds each, {len(cells)} cells, "
          f"{n} instances in full, best of {args.repeats}")
    print(f"two-level (seeds, pedestrians): {two_level:.3f} s")
    print(f"iid over instances:             {iid:.3f} s")


if __name__ == "__main__":
    main()

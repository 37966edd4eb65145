"""Time `pedbench validate` of a 3-seed submission on the default world (target: 5 s).

The committed default-world records have one seed; seeds 1 and 2 are made by writing each
record again under those seeds (same values, as perf/bench_compare.py does), which gives
the size and shape of a 3-seed submission. Timed: everything validate does (member checks,
unpacking, record and per-instance reads with their hashes and identities, every number and
interval recomputed, provenance rebuilt, member digests), best of --repeats; the archive is
written once, untimed.

    python perf/bench_validate.py [--records leaderboard/records] [--predictor dipa]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmark import submission  # noqa: E402
from perf.bench_compare import seeded_copy  # noqa: E402
from perf.timing import timed  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=Path, default=Path("leaderboard/records"))
    parser.add_argument("--dataset", default="synthetic")
    parser.add_argument("--predictor", default="dipa")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        results, archive = Path(tmp) / "results", Path(tmp) / "submission.zip"
        seeded_copy(args.records, args.dataset, [args.predictor], args.seeds, results)
        submission.submit(results, args.dataset, args.predictor, archive)
        best, found = timed(lambda: submission.validate(archive), args.repeats)
        size = archive.stat().st_size
    print(f"{args.predictor}, {len(found.group.seeds)} seeds, "
          f"{found.group.record.full.n} instances in full, archive {size / 2**20:.1f} MB, "
          f"{found.numbers} numbers recomputed, best of {args.repeats}")
    print(f"validate: {best:.3f} s")


if __name__ == "__main__":
    main()

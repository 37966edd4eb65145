"""The leak of the synthetic world at each smoothing level (a measurement script, not a test).

For each level, the leak distribution of ``benchmark.experiments.leak_measure`` over the test
initiations of the world: keyframes (what ``--anchor keyframe`` shows) and the 10 Hz grid
(what ``--anchor all`` shows). No image is rendered: the motion and annotations are
recomputed from the generator, so this takes about a second per level.

Usage::

    python studies/leak_levels/leak_levels.py [--scenes 20] [--levels 0,0.5,1,1.5,2,3,4,5]

Prints a Markdown table.
"""

from __future__ import annotations

import argparse

from benchmark.data.synthetic import DEFAULT_CONFIG
from benchmark.experiments.leak_measure import measure, summarize


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=DEFAULT_CONFIG.scenes)
    parser.add_argument("--levels", default="0,0.5,1,1.5,2,3,4,5")
    args = parser.parse_args()
    print("| smoothing (s) | n | left out | keyframes median [p90] (s) | keyframes leaking "
          "| grid median [p90] (s) | grid leaking |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for level in (float(v) for v in args.levels.split(",")):
        leads = measure(DEFAULT_CONFIG.with_options(scenes=args.scenes, smoothing_s=level))
        k, g = summarize(leads.keyframes), summarize(leads.grid)
        print(f"| {level:g} | {k.n} | {leads.left_out} | {k.median_s:.2f} [{k.p90_s:.2f}] "
              f"| {k.share_leaking:.0%} | {g.median_s:.2f} [{g.p90_s:.2f}] "
              f"| {g.share_leaking:.0%} |")


if __name__ == "__main__":
    main()

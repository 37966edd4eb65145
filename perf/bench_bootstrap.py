"""Time a compare-shaped workload through `benchmark.bootstrap` (two-level: seeds and
pedestrians) against `benchmark.metrics.paired_bootstrap` (iid over instances, one seed)
for the same cells, on the same seeded synthetic arrays in the same run.

    python perf/bench_bootstrap.py [--instances 46000] [--pedestrians 600] [--seeds 3]
        [--resamples 2000] [--repeats 3]

Workload: two run groups of ``--seeds`` seeds each, 3 evaluation sets (see
:func:`make_sets`), 9 metrics x 3 horizons per set: 81 paired cells, then Holm over
them, plus one paired ECE per set. Each set's pedestrians are drawn once and shared by
its cells, as compare does. The two-level compare is timed twice: the cells of a set in
one `bootstrap.paired_cells` call (one matrix product per set), and one `bootstrap.paired`
call per cell. Target: the two-level compare within 2 s on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable

import numpy as np

from benchmark import bootstrap, metrics

METRIC_COUNT, HORIZON_COUNT, MODES = 9, 3, 5


def make_sets(group: np.ndarray, pedestrians: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Three evaluation sets as sorted instance indices: all instances; a random third of
    them (motion-changes-like); a fifth of the instances of two thirds of the pedestrians
    (initiation-like: fewer instances per pedestrian)."""
    n = len(group)
    changes = np.sort(rng.choice(n, size=n // 3, replace=False))
    chosen = rng.choice(pedestrians, size=2 * pedestrians // 3, replace=False)
    initiation = np.flatnonzero(np.isin(group, chosen) & (rng.random(n) < 0.2))
    return [np.arange(n), changes, initiation]


def make_values(n: int, seeds: int, shift: float, rng: np.random.Generator,
                person_effect: np.ndarray, group: np.ndarray) -> np.ndarray:
    """(cells, S, N) per-seed per-instance contributions with a per-pedestrian effect."""
    cells = METRIC_COUNT * HORIZON_COUNT
    base = person_effect[group] + shift
    noise = rng.gamma(2.0, 0.3, size=(cells, seeds, n))
    return base[None, None] + noise + rng.normal(0.0, 0.05, size=(cells, seeds, 1))


def make_weights(n: int, seeds: int, rng: np.random.Generator) -> tuple[list, np.ndarray]:
    weights = [rng.dirichlet(np.ones(MODES), size=n) for _ in range(seeds)]
    closest = np.stack([(w.cumsum(1) < rng.random((n, 1))).sum(1) for w in weights])
    return weights, np.minimum(closest, MODES - 1)


def two_level(sets, group, a, b, ece_a, ece_b, seeds, resamples, batched: bool) -> int:
    """Every cell through benchmark.bootstrap; returns the number of Holm-significant cells."""
    p_values = []
    cells = METRIC_COUNT * HORIZON_COUNT
    aggregates = ["rms" if c // HORIZON_COUNT % 3 == 0 else "mean" for c in range(cells)]
    for rows in sets:
        draws = bootstrap.draw(group[rows], seeds, resamples, seed=0)
        draws_b = draws.with_seeds(seeds)
        side_a = [a[cell][:, rows] for cell in range(cells)]
        side_b = [b[cell][:, rows] for cell in range(cells)]
        if batched:
            results = bootstrap.paired_cells(aggregates, side_a, side_b, draws, draws_b)
        else:
            results = [bootstrap.paired(*cell, draws, draws_b)
                       for cell in zip(aggregates, side_a, side_b, strict=True)]
        p_values += [result.p for result in results]
        bootstrap.paired_ece([w[rows] for w in ece_a[0]], ece_a[1][:, rows],
                             [w[rows] for w in ece_b[0]], ece_b[1][:, rows], draws, draws_b)
    return int(bootstrap.holm_significant(np.asarray(p_values)).sum())


def iid(sets, a, b, resamples) -> None:
    """The same cells through metrics.paired_bootstrap on seed 0 (today's compare)."""
    names = ["predRMS" if m % 3 == 0 else "minADE" for m in range(METRIC_COUNT)]
    metrics._cached_counts.cache_clear()
    for rows in sets:
        for cell in range(METRIC_COUNT * HORIZON_COUNT):
            metrics.paired_bootstrap(names[cell // HORIZON_COUNT], a[cell][0, rows],
                                     b[cell][0, rows], resamples=resamples, seed=0)


def best_of(repeats: int, call: Callable[[], object]) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        began = time.perf_counter()
        out = call()
        times.append(time.perf_counter() - began)
    return min(times), out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=46_000)
    parser.add_argument("--pedestrians", type=int, default=600)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--resamples", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    n, seeds = args.instances, args.seeds
    group = np.sort(rng.integers(0, args.pedestrians, size=n))  # windows of one person adjacent
    effect = rng.normal(0.0, 0.3, size=args.pedestrians)
    sets = make_sets(group, args.pedestrians, rng)
    a = make_values(n, seeds, 0.0, rng, effect, group)
    b = make_values(n, seeds, 0.02, rng, effect, group)
    ece_a, ece_b = make_weights(n, seeds, rng), make_weights(n, seeds, rng)
    cells = len(sets) * METRIC_COUNT * HORIZON_COUNT
    t_two, significant = best_of(args.repeats, lambda: two_level(
        sets, group, a, b, ece_a, ece_b, seeds, args.resamples, batched=True))
    t_cell, _ = best_of(args.repeats, lambda: two_level(
        sets, group, a, b, ece_a, ece_b, seeds, args.resamples, batched=False))
    t_iid, _ = best_of(args.repeats, lambda: iid(sets, a, b, args.resamples))
    print(f"{cells} cells, {n} instances, {len(np.unique(group))} pedestrians, "
          f"sets of {', '.join(str(len(s)) for s in sets)} instances, {seeds} seeds per side, "
          f"{args.resamples} resamples; best of {args.repeats}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores visible, Python "
          f"{platform.python_version()}, numpy {np.__version__}")
    print(f"two-level, paired_cells x {len(sets)} sets + paired_ece x {len(sets)} + holm: "
          f"{t_two:.3f} s ({significant} of {cells} cells significant after Holm)")
    print(f"two-level, paired x {cells} cells + paired_ece x {len(sets)} + holm: {t_cell:.3f} s")
    print(f"iid metrics.paired_bootstrap x {cells} (seed 0 only): {t_iid:.3f} s")


if __name__ == "__main__":
    main()

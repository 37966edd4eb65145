"""Time `benchmark.metrics` against the least numpy work its metrics need and against the
nuscenes-devkit's min_ade_k / min_fde_k, on the same seeded arrays in the same run.

    python perf/bench_metrics.py [--instances 100000] [--repeats 5] [--out FILE.md]

Targets: `summarize` at most 2x the yardstick; bootstrap intervals of 8 metrics x 3 horizons
x 2 evaluation sets of 10^4 instances well under a second.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from benchmark import metrics
from benchmark.protocol import Forecast

MODES, STEPS, HORIZONS = 5, 30, (10, 20, 30)
BOOTSTRAP_INSTANCES, BOOTSTRAP_SETS = 10_000, 2


def make_arrays(n: int, seed: int = 0) -> tuple[Forecast, np.ndarray]:
    """A seeded forecast of n instances x 5 modes x 30 steps with covariances, and its truth."""
    rng = np.random.default_rng(seed)
    future = np.cumsum(rng.normal(0.0, 0.1, size=(n, STEPS, 2)), axis=1)
    means = future[:, None] + rng.normal(0.0, 0.5, size=(n, MODES, STEPS, 2))
    factor = rng.normal(0.0, 0.4, size=(n, MODES, STEPS, 2, 2))
    cov = factor @ np.swapaxes(factor, -1, -2) + 0.01 * np.eye(2)
    return Forecast(means, cov, rng.dirichlet(np.ones(MODES), size=n)), future


def least_work(forecast: Forecast, future: np.ndarray) -> None:
    """The yardstick: every distance once, one Gaussian quadratic form and log-det per
    horizon step over (N, K), written as plainly as numpy allows."""
    diff = forecast.means - future[:, None]
    np.sqrt(np.einsum("nktc,nktc->nkt", diff, diff))
    for h in HORIZONS:
        e = future[:, None, h - 1] - forecast.means[:, :, h - 1]
        s = forecast.covariances[:, :, h - 1]
        det = s[..., 0, 0] * s[..., 1, 1] - s[..., 0, 1] * s[..., 1, 0]
        ex, ey = e[..., 0], e[..., 1]
        (s[..., 1, 1] * ex * ex - 2 * s[..., 0, 1] * ex * ey + s[..., 0, 0] * ey * ey) / det
        np.log(det)


def least_work_norm(forecast: Forecast, future: np.ndarray) -> None:
    """The same with np.linalg.norm for the distances (for context)."""
    np.linalg.norm(forecast.means - future[:, None], axis=-1)


def devkit_min_ade_fde(forecast: Forecast, future: np.ndarray) -> dict[str, dict[int, np.ndarray]]:
    """min_ade_k / min_fde_k over all K modes (their last column) at each horizon; the
    devkit takes [batch, modes, horizon, 2] trajectories and a ground truth of that shape."""
    from nuscenes.eval.prediction.metrics import min_ade_k, min_fde_k

    out: dict[str, dict[int, np.ndarray]] = {"minADE": {}, "minFDE": {}}
    for h in HORIZONS:
        trajs = forecast.means[:, :, :h]
        truth = np.broadcast_to(future[:, None, :h], trajs.shape)
        out["minADE"][h] = min_ade_k(trajs, truth, forecast.weights)[:, -1]
        out["minFDE"][h] = min_fde_k(trajs, truth, forecast.weights)[:, -1]
    return out


def best_of(repeats: int, call: Callable[[], object]) -> float:
    """Best wall time of ``repeats`` calls, seconds."""
    times = []
    for _ in range(repeats):
        began = time.perf_counter()
        call()
        times.append(time.perf_counter() - began)
    return min(times)


def runner_bootstraps(per: dict[str, dict[int, np.ndarray]], interval: Callable) -> None:
    """One interval per metric, horizon and evaluation set, the way the runner asks."""
    for _ in range(BOOTSTRAP_SETS):
        metrics._cached_counts.cache_clear()  # each evaluation set draws its own resamples
        for name, by_step in per.items():
            for values in by_step.values():
                interval(name, values)


def naive_interval(name: str, values: np.ndarray) -> tuple[float, float]:
    """Textbook percentile bootstrap: gather 1000 resamples of indices, re-aggregate."""
    picks = np.random.default_rng(0).integers(0, len(values), size=(1000, len(values)))
    stats = values[picks].mean(axis=1)
    if metrics.METRICS[name].aggregate == "rms":
        stats = np.sqrt(stats)
    return tuple(np.quantile(stats, [0.025, 0.975]))


def check_equal(ours: dict, theirs: dict, tolerance: float = 1e-9) -> float:
    """Largest per-instance difference; raises when above ``tolerance``."""
    worst = max(float(np.abs(ours[m][h] - theirs[m][h]).max()) for m in theirs for h in HORIZONS)
    if worst > tolerance:
        raise SystemExit(f"devkit and pedbench disagree by {worst:g} (> {tolerance:g})")
    return worst


def measure(n: int, repeats: int) -> list[tuple[str, float, str]]:
    forecast, future = make_arrays(n)
    no_cov = Forecast(forecast.means, None, forecast.weights)
    rows = []
    t_sum = best_of(repeats, lambda: metrics.summarize(forecast, future, HORIZONS))
    t_base = best_of(repeats, lambda: least_work(forecast, future))
    t_norm = best_of(repeats, lambda: least_work_norm(forecast, future))
    rows += [
        ("summarize, all 5 metrics x 3 horizons", t_sum, f"{t_sum / t_base:.2f}x yardstick"),
        ("yardstick: sqrt(einsum) distances + 3 Gaussian forms", t_base, "1.00x"),
        ("np.linalg.norm distances alone", t_norm, f"{t_norm / t_base:.2f}x yardstick"),
    ]
    worst = check_equal(metrics.per_instance(no_cov, future, HORIZONS),
                        devkit_min_ade_fde(forecast, future))  # fmt: skip
    t_dev = best_of(max(1, repeats // 2), lambda: devkit_min_ade_fde(forecast, future))
    t_nc = best_of(repeats, lambda: metrics.summarize(no_cov, future, HORIZONS))
    rows += [
        ("devkit min_ade_k + min_fde_k, 3 horizons", t_dev, f"max abs difference {worst:.1e} m"),
        ("summarize without covariances (4 metrics)", t_nc, f"devkit {t_dev / t_nc:.1f}x slower"),
    ]
    small_fc, small_future = make_arrays(BOOTSTRAP_INSTANCES, seed=1)
    # All 8 metrics, as a unimodal and a multimodal predictor's runs have together.
    one_mode = Forecast(small_fc.means[:, :1], None, np.ones((BOOTSTRAP_INSTANCES, 1)))
    per = metrics.per_instance(one_mode, small_future, HORIZONS)
    per |= metrics.per_instance(small_fc, small_future, HORIZONS)
    calls = BOOTSTRAP_SETS * sum(len(v) for v in per.values())
    t_boot = best_of(repeats, lambda: runner_bootstraps(per, metrics.bootstrap_ci))
    t_naive = best_of(1, lambda: runner_bootstraps(per, naive_interval))
    rows += [
        (f"bootstrap_ci x {calls} (N = {BOOTSTRAP_INSTANCES}, 1000 resamples)", t_boot,
         f"naive gather {t_naive / t_boot:.0f}x slower"),
        (f"naive gather bootstrap x {calls}", t_naive, ""),
    ]  # fmt: skip
    return rows


def table(rows: list[tuple[str, float, str]]) -> str:
    lines = ["| what | best time (s) | vs |", "|---|---:|---|"]
    lines += [f"| {what} | {seconds:.3f} | {note} |" for what, seconds, note in rows]
    return "\n".join(lines)


def write_results(path: Path, command: str, n: int, repeats: int, body: str) -> None:
    text = (
        "# Metrics performance (provisional: shared CPU cores)\n\n"
        f"Command: `{command}`\n\n"
        f"Arrays: {n} instances x {MODES} modes x {STEPS} steps with covariances, horizons "
        f"{', '.join(map(str, HORIZONS))}; best of {repeats} (devkit: best of "
        f"{max(1, repeats // 2)}, naive bootstrap: one run). Machine: {platform.machine()}, "
        f"{os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}.\n\n"
        f"{body}\n"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", type=Path, default=None, help="Markdown file for the figures")
    args = parser.parse_args(argv)
    body = table(measure(args.instances, args.repeats))
    print(body)
    if args.out is not None:
        command = "python perf/bench_metrics.py " + " ".join(sys.argv[1:] if argv is None else argv)
        write_results(args.out, command.strip(), args.instances, args.repeats, body)


if __name__ == "__main__":
    main()

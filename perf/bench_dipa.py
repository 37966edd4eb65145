"""DiPA training time, batched inference rate and single-instance latency, with baselines
measured in the same run, plus the trained model's accuracy against constant velocity.

Usage::

    PEDBENCH_HOME=/tmp/dipa-home python perf/bench_dipa.py [--dataset DATASET]
        [--walks N] [--threads 1] [--batch 20000] [--repeats 10] [--single 2000]
        [--checkpoint DIR] [config=value ...]

``--dataset`` is a dataset folder or cached name (default: the embedded synthetic dataset,
built on first use); ``--walks N`` instead writes a random-walk dataset with N training
instances (``tests.helpers.write_tiny_dataset``) into a temporary folder. Trailing
``key=value`` pairs are DiPA options (e.g. ``epochs=20``).

Baselines, on the same machine in the same run: for training, one forward pass of the
network over the training split without gradients (the floor of an epoch's cost); for
inference, the registered ``cv`` predictor on the same History and DiPA's bare network
forward pass (no frame transforms) on the same rows.

Targets (issue 4): training on the default dataset ≤ 5 min; ≥ 20,000 instances/s batched;
≤ 2 ms for a single instance; predRMS@3 s below CV's RMS@3 s and minADE@3 s below CV's
ADE@3 s on Full and Motion-changes, with NLL finite.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from bench_predictors import rate  # perf/ is on sys.path when this script runs

from benchmark import metrics
from benchmark.data.format import Dataset, open_dataset
from benchmark.protocol import History
from predictors.cv import ConstantVelocity
from predictors.dipa import DiPA


def _dataset(args: argparse.Namespace) -> Dataset:
    if args.walks:
        # The test helpers live in the repository, not in the installed package.
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        from tests.helpers import write_tiny_dataset

        out = Path(tempfile.mkdtemp(prefix="dipa-walks-")) / "walks"
        counts = {"train": args.walks, "val": max(args.walks // 7, 1),
                  "test": max(args.walks // 4, 1)}
        return open_dataset(write_tiny_dataset(out, seed=0, counts=counts, crop_size=None,
                                               with_keypoints=False, name="walks"))
    from benchmark.data.catalog import resolve_dataset

    return resolve_dataset(args.dataset)


def _median_s(run: Callable[[], object], repeats: int) -> float:
    """Median seconds of ``repeats`` calls after a warm-up (the kinematic script's timer)."""
    return 1.0 / rate(run, 1, repeats)[0]


def _rows(dataset: Dataset, batch: int) -> History:
    """A History of ``batch`` test rows (cycling through the test split)."""
    test = dataset.split("test")
    rows = np.arange(batch) % len(test)
    return test.history_batch(rows, frozenset({"positions"}))


def _train(dataset: Dataset, args: argparse.Namespace, options: dict) -> tuple[DiPA, float]:
    predictor = DiPA(threads=args.threads, **options)
    start = time.perf_counter()
    predictor.fit(dataset.split("train"), dataset.split("val"), seed=0, progress=True)
    return predictor, time.perf_counter() - start


def _forward_pass_s(predictor: DiPA, dataset: Dataset, threads: int) -> float:
    motion, _ = predictor.agent_tensors(dataset.split("train"))
    torch.set_num_threads(threads)
    with torch.inference_mode():
        return _median_s(lambda: [predictor.network(m) for m in motion.split(256)], 3)


def _speed_rows(predictor: DiPA, dataset: Dataset, args: argparse.Namespace) -> list[str]:
    batch = _rows(dataset, args.batch)
    cv = ConstantVelocity()
    dipa_s = _median_s(lambda: predictor.predict(batch), args.repeats)
    cv_s = _median_s(lambda: cv.predict(batch), args.repeats)
    motion = torch.as_tensor(predictor.agent_tensors(dataset.split("test"))[0][: args.batch])
    with torch.inference_mode():
        net_s = _median_s(lambda: predictor.network(motion), args.repeats)
    single = _rows(dataset, 1)
    latencies = []
    predictor.predict(single)
    for _ in range(args.single):
        start = time.perf_counter()
        predictor.predict(single)
        latencies.append(time.perf_counter() - start)
    cv_single = _median_s(lambda: cv.predict(single), args.single)
    gain, predictor.mean_gain = predictor.mean_gain, 1.0  # the same network, no gain
    plain_s = _median_s(lambda: predictor.predict(batch), args.repeats)
    plain_single = _median_s(lambda: predictor.predict(single), args.single)
    predictor.mean_gain = gain
    return [
        f"| batched inference, {args.batch} instances | {args.batch / dipa_s:,.0f} instances/s "
        f"| cv: {args.batch / cv_s:,.0f} /s; bare network on {len(motion)} rows: "
        f"{len(motion) / net_s:,.0f} /s | ≥ 20,000 /s |",
        f"| single instance (median of {args.single}) | {1e3 * np.median(latencies):.2f} ms "
        f"(p90 {1e3 * np.percentile(latencies, 90):.2f} ms) | cv: {1e3 * cv_single:.3f} ms "
        "| ≤ 2 ms |",
        f"| the same without the mean-mode gain (g = 1 instead of {gain:.3f}) "
        f"| batched {args.batch / plain_s:,.0f} instances/s, single {1e3 * plain_single:.2f} ms "
        "| (the cost of applying the gain) | |",
    ]


def _accuracy_rows(predictor: DiPA, dataset: Dataset) -> list[str]:
    lines = []
    steps = dataset.horizon_steps
    last = steps[-1]
    for name in ("full", "motion_changes"):
        split = dataset.evaluation_set(name)
        history = split.history_batch(np.arange(len(split)), frozenset({"positions"}))
        ours = metrics.per_instance(predictor.predict(history), split.future, steps)
        cv = metrics.per_instance(ConstantVelocity().predict(history), split.future, steps)
        diff, low, high = metrics.paired_bootstrap("predRMS", ours["predRMS"][last],
                                                   cv["RMS"][last])
        nll = ", ".join(f"{metrics.aggregate('NLL', ours['NLL'][h]):.2f}" for h in steps)
        lines.append(
            f"| {name} | {len(split)} | {metrics.aggregate('predRMS', ours['predRMS'][last]):.3f}"
            f" | {metrics.aggregate('RMS', cv['RMS'][last]):.3f}"
            f" | {diff:+.3f} [{low:+.3f}, {high:+.3f}]"
            f" | {metrics.aggregate('minADE', ours['minADE'][last]):.3f}"
            f" | {metrics.aggregate('ADE', cv['ADE'][last]):.3f} | {nll} |"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", default=None)
    parser.add_argument("--walks", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (DiPA's default 1)")
    parser.add_argument("--batch", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--single", type=int, default=2000)
    parser.add_argument("--save", type=Path, default=None, help="checkpoint folder to write")
    parser.add_argument("--checkpoint", type=Path, default=None,
                        help="load this trained checkpoint instead of training (speed and "
                             "accuracy rows only)")
    parser.add_argument("options", nargs="*", help="DiPA options as key=value")
    args = parser.parse_args()
    options = dict(pair.split("=", 1) for pair in args.options)
    dataset = _dataset(args)
    if args.checkpoint is not None:
        predictor, train_s = DiPA(threads=args.threads, **options), None
        predictor.load(args.checkpoint)
    else:
        predictor, train_s = _train(dataset, args, options)
    if args.save is not None:
        predictor.save(args.save)
    epochs = predictor.training["epochs_run"]
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"torch {torch.__version__}, {args.threads} threads, load average "
          f"{os.getloadavg()[0]:.2f}")
    print(f"dataset: {dataset.name} ({dataset.fingerprint[:12]}), train "
          f"{len(dataset.split('train'))}, val {len(dataset.split('val'))}, test "
          f"{len(dataset.split('test'))}; options {options or 'defaults'}\n")
    print("| step | dipa | baseline in the same run | target |\n|---|---|---|---|")
    if train_s is not None:
        forward_s = _forward_pass_s(predictor, dataset, args.threads)
        print(f"| training ({epochs} epochs, best {predictor.training['best_epoch']}) "
              f"| {train_s:.1f} s ({train_s / epochs:.2f} s/epoch) "
              f"| one forward pass over train, no gradients: {forward_s:.2f} s | ≤ 300 s |")
    print("\n".join(_speed_rows(predictor, dataset, args)))
    h = dataset.horizons_s[-1]
    print(f"\n| set | n | predRMS@{h:g} | CV RMS@{h:g} | difference [95 % CI] | minADE@{h:g} "
          f"| CV ADE@{h:g} | NLL at {', '.join(f'{x:g}' for x in dataset.horizons_s)} s |")
    print("|---|---:|---:|---:|---|---:|---:|---|")
    print("\n".join(_accuracy_rows(predictor, dataset)))


if __name__ == "__main__":
    main()

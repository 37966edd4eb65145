"""app_net inference speed on 96² crops: windows that share no crops, a stride-1 test split
(where consecutive windows share nine of ten crops), and one instance; plus the speed-up of
encoding each distinct crop once against encoding every window's crops, in the same run.

Usage::

    PEDBENCH_HOME=/tmp/home python perf/bench_app_net.py [--dataset DATASET] [--threads 2]
        [--batch 128] [--repeats 3] [--single 200] [--checkpoint DIR]

The network's cost does not depend on its weights, so without ``--checkpoint`` (an app_net
checkpoint folder, e.g. ``$PEDBENCH_HOME/checkpoints/<dataset>-<fingerprint>/app_net``) a
freshly initialised network is timed. Batches come from the dataset's test split through
``Split.history_batch`` exactly as the harness makes them (128 instances per call); the time
is that of ``predict`` alone. Baselines, same run: the same predict with the distinct-crop
search replaced by "every frame is its own crop", and DiPA's predict on the same rows.

Targets (issue 8): ≥ 200 instances/s for windows that share no crops; ≥ 1,000 instances/s
over a stride-1 test split; ≤ 15 ms for one instance.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from benchmark.data.catalog import resolve_dataset
from predictors import app_net as app_net_module
from predictors.app_net import AppNet
from predictors.dipa import DiPA
from predictors.models.backbone import DiPANetwork
from predictors.models.modelfile import TimeGrid


def _every_frame(crops: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    b, h = crops.shape[:2]
    return crops.reshape(b * h, *crops.shape[2:]), np.arange(b * h).reshape(b, h)


def _rate(predictor, split, rows: np.ndarray, batch: int, repeats: int) -> float:
    """Median instances/s of predict over ``rows`` in batches (History building excluded)."""
    histories = [split.history_batch(rows[i : i + batch], frozenset(predictor.inputs))
                 for i in range(0, len(rows), batch)]
    predictor.predict(histories[0])  # warm-up
    rates = []
    for _ in range(repeats):
        began = time.perf_counter()
        for history in histories:
            predictor.predict(history)
        rates.append(len(rows) / (time.perf_counter() - began))
    return float(np.median(rates))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset")
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--single", type=int, default=200)
    parser.add_argument("--rows", type=int, default=4096, help="stride-1 rows timed")
    parser.add_argument("--checkpoint")
    args = parser.parse_args()

    dataset = resolve_dataset(args.dataset)
    test = dataset.split("test")
    grid = TimeGrid.of(test)
    predictor = AppNet(threads=args.threads)
    if args.checkpoint:
        predictor.load(args.checkpoint)
    else:
        torch.manual_seed(0)
        predictor.network, predictor.grid = predictor.build_network(grid).eval(), grid
    dipa = DiPA(threads=1)
    dipa.network, dipa.grid = DiPANetwork(dipa.settings, grid).eval(), grid

    stride1 = np.arange(min(args.rows, len(test)))
    # Rows ten apart on a stride-1 track share no crop (a window holds ten frames).
    disjoint = np.arange(0, len(test), 10)[: len(stride1) // 4]
    print(f"dataset {dataset.name} [{dataset.fingerprint[:12]}], threads {args.threads}, "
          f"batch {args.batch}, image {predictor.options.image_size}² of the centre "
          f"{predictor.options.image_crop:g} of {dataset.manifest['crop_size']}² crops")
    results = {}
    for label, rows in (("stride-1 split", stride1), ("no shared crops", disjoint)):
        once = _rate(predictor, test, rows, args.batch, args.repeats)
        original = app_net_module.distinct_crops
        app_net_module.distinct_crops = _every_frame
        try:
            every = _rate(predictor, test, rows, args.batch, args.repeats)
        finally:
            app_net_module.distinct_crops = original
        results[label] = once
        print(f"{label:16s}: {once:8.1f} instances/s encoding each distinct crop once; "
              f"{every:8.1f}/s encoding every window's crops (speed-up {once / every:.2f} x); "
              f"DiPA {_rate(dipa, test, rows, args.batch, args.repeats):,.0f}/s")
    latencies = []
    single = [test.history_batch(np.array([i]), frozenset(predictor.inputs))
              for i in range(args.single)]
    predictor.predict(single[0])
    for history in single:
        began = time.perf_counter()
        predictor.predict(history)
        latencies.append(time.perf_counter() - began)
    print(f"single instance : median {1e3 * np.median(latencies):.2f} ms, "
          f"p90 {1e3 * np.percentile(latencies, 90):.2f} ms over {args.single}")


if __name__ == "__main__":
    main()

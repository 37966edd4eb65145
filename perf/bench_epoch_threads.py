"""Seconds per training epoch of ``dipa`` and ``app_pose`` on the default dataset with 1
and 2 torch threads: every optimisation step of one epoch (batch 256, the split's own
shuffle), without validation, after five warm-up steps.

Usage::

    PEDBENCH_HOME=... python perf/bench_epoch_threads.py [--dataset synthetic]
        [--predictors dipa,app_pose] [--threads 1,2]
"""

from __future__ import annotations

import argparse
import time

import torch

from benchmark.data.catalog import resolve_dataset
from predictors.app_pose import AppPose
from predictors.dipa import DiPA
from predictors.models.backbone import MixtureObjective
from predictors.models.training import TensorBatches, seeded


def epoch_seconds(name: str, dataset, threads: int) -> tuple[float, int]:
    """(seconds, steps) of one training epoch of ``name`` on ``threads`` threads."""
    predictor = AppPose(threads=threads) if name == "app_pose" else DiPA(threads=threads)
    train = dataset.split("train")
    with seeded(0, threads):
        grid = predictor._check_splits(train, dataset.split("val"))
        data = predictor.split_tensors(train) if name == "app_pose" \
            else predictor.agent_tensors(train)
        network = predictor.build_network(grid).train()
        objective = MixtureObjective(predictor.settings.schedule())
        optimizer = torch.optim.Adam(network.parameters(), lr=predictor.settings.learning_rate)
        batches = list(TensorBatches(*data, batch_size=predictor.settings.batch_size,
                                     shuffle=True)(0))

        def step(batch) -> None:
            loss = objective.loss(network, batch, 0)
            network.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(network.parameters(),
                                           predictor.settings.grad_clip_norm)
            optimizer.step()

        for batch in batches[:5]:
            step(batch)
        began = time.perf_counter()
        for batch in batches:
            step(batch)
        return time.perf_counter() - began, len(batches)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="synthetic")
    parser.add_argument("--predictors", default="dipa,app_pose")
    parser.add_argument("--threads", default="1,2")
    args = parser.parse_args()
    dataset = resolve_dataset(args.dataset, progress=False)
    for name in args.predictors.split(","):
        for threads in (int(t) for t in args.threads.split(",")):
            seconds, steps = epoch_seconds(name, dataset, threads)
            print(f"{name}, {threads} thread(s): {seconds:.2f} s per epoch of {steps} steps",
                  flush=True)


if __name__ == "__main__":
    main()

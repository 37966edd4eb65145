"""MobileNetV3-Small forward+backward speed with 1 and 2 torch threads (channels_last,
batch 256, 48² inputs), with and without deterministic algorithms: shows how much a second
thread costs when another process holds a core.

Usage::

    python perf/bench_mobilenet_threads.py [--size 48] [--batch 256] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time

import torch

from predictors.mobilenet import MobileNetV3Small


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=48)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    model = MobileNetV3Small(num_classes=None).to(memory_format=torch.channels_last)
    x = torch.randn(args.batch, 3, args.size, args.size).contiguous(
        memory_format=torch.channels_last)
    for threads in (1, 2):
        torch.set_num_threads(threads)
        for deterministic in (False, True):
            torch.use_deterministic_algorithms(deterministic)
            model.features_vector(x).square().mean().backward()  # warm-up
            began = time.perf_counter()
            for _ in range(args.repeats):
                model.features_vector(x).square().mean().backward()
            rate = args.batch * args.repeats / (time.perf_counter() - began)
            print(f"threads {threads}, deterministic {deterministic}: {rate:.0f} crops/s "
                  f"forward+backward at {args.size}²")


if __name__ == "__main__":
    main()

"""MobileNetV3-Small forward+backward speed with 1 and 2 torch threads (channels_last), with
and without deterministic algorithms, and with the depthwise weight gradient summed tap by
tap (``predictors.models.mobilenet.DepthwiseConv2d``, the default) against torch's own
(``--depthwise torch`` or ``both``): shows how much a second thread costs when another
process holds a core, and what the tap sums save where the 5x5 kernels overhang the map.

Usage::

    python perf/bench_mobilenet_threads.py [--size 48] [--batch 256] [--repeats 3]
        [--depthwise taps|torch|both] [--threads 1,2] [--deterministic false,true]
"""

from __future__ import annotations

import argparse
import time

import torch
from torch import nn

from predictors.models.mobilenet import DepthwiseConv2d, MobileNetV3Small


def model(depthwise: str) -> MobileNetV3Small:
    """The encoder, with torch's depthwise weight gradient where ``depthwise`` is torch."""
    torch.manual_seed(0)
    network = MobileNetV3Small(num_classes=None)
    if depthwise == "torch":
        for module in network.modules():
            if isinstance(module, DepthwiseConv2d):
                module.__class__ = nn.Conv2d
    return network.to(memory_format=torch.channels_last)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=48)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--depthwise", choices=("taps", "torch", "both"), default="taps")
    parser.add_argument("--threads", default="1,2")
    parser.add_argument("--deterministic", default="false,true")
    args = parser.parse_args()
    x = torch.randn(args.batch, 3, args.size, args.size).contiguous(
        memory_format=torch.channels_last)
    variants = ("taps", "torch") if args.depthwise == "both" else (args.depthwise,)
    for threads in (int(t) for t in args.threads.split(",")):
        torch.set_num_threads(threads)
        for deterministic in (d == "true" for d in args.deterministic.split(",")):
            torch.use_deterministic_algorithms(deterministic)
            for depthwise in variants:
                network = model(depthwise)
                network.features_vector(x).square().mean().backward()  # warm-up
                began = time.perf_counter()
                for _ in range(args.repeats):
                    network.features_vector(x).square().mean().backward()
                rate = args.batch * args.repeats / (time.perf_counter() - began)
                print(f"threads {threads}, deterministic {deterministic}, depthwise weight "
                      f"gradient {depthwise}: {rate:.0f} crops/s forward+backward at "
                      f"{args.size}², batch {args.batch}", flush=True)


if __name__ == "__main__":
    main()

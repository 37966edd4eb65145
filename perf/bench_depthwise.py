"""Milliseconds of a depthwise convolution's backward pass, per MobileNetV3-Small layer shape
at a 40-pixel input (batch 128, channels_last): torch's input gradient and weight gradient
alone (``aten.convolution_backward`` with one output each), and the weight gradient summed
tap by tap as ``predictors.models.mobilenet.DepthwiseConv2d`` does where the kernel is larger than
the map.

Usage::

    python perf/bench_depthwise.py [--batch 128] [--threads 2] [--repeats 10]
"""

from __future__ import annotations

import argparse
import time

import torch

from predictors.models.mobilenet import _SmallMapDepthwise

# (channels, map side, kernel, stride) of the depthwise layers at a 40-pixel input.
SHAPES = ((16, 20, 3, 2), (72, 10, 3, 2), (88, 5, 3, 1), (96, 5, 5, 2), (240, 3, 5, 1),
          (120, 3, 5, 1), (144, 3, 5, 1), (288, 3, 5, 2), (576, 2, 5, 1))


def milliseconds(call, repeats: int) -> float:
    call()
    began = time.perf_counter()
    for _ in range(repeats):
        call()
    return (time.perf_counter() - began) / repeats * 1e3


def layer(channels: int, side: int, kernel: int, stride: int, batch: int, repeats: int,
          generator: torch.Generator) -> tuple[float, float, float]:
    """(input gradient, weight gradient, tap sums with the forward) in ms for one shape."""
    padding = (kernel - 1) // 2
    x = torch.randn(batch, channels, side, side, generator=generator).contiguous(
        memory_format=torch.channels_last)
    weight = torch.randn(channels, 1, kernel, kernel, generator=generator)
    out = torch.nn.functional.conv2d(x, weight, None, stride, padding, 1, channels)
    # channels_last, as the gradient arriving from the next layer is in training.
    grad = torch.randn(out.shape, generator=generator).contiguous(
        memory_format=torch.channels_last)

    def torch_part(mask: list[bool]) -> None:
        torch.ops.aten.convolution_backward(
            grad, x, weight, None, [stride] * 2, [padding] * 2, [1, 1], False, [0, 0],
            channels, mask)

    def taps() -> None:
        _SmallMapDepthwise.apply(x, weight.detach().requires_grad_(), stride,
                                 padding).backward(grad)

    return (milliseconds(lambda: torch_part([True, False, False]), repeats),
            milliseconds(lambda: torch_part([False, True, False]), repeats),
            milliseconds(taps, repeats))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    generator = torch.Generator().manual_seed(0)
    for channels, side, kernel, stride in SHAPES:
        ms_input, ms_weight, ms_taps = layer(channels, side, kernel, stride, args.batch,
                                             args.repeats, generator)
        used = "taps" if kernel > side else "torch"
        print(f"{channels:4d} ch, {side:2d}x{side:<2d} map, {kernel}x{kernel} s{stride}: input "
              f"gradient {ms_input:6.2f} ms, weight gradient {ms_weight:6.2f} ms, tap sums "
              f"(with the forward) {ms_taps:6.2f} ms; DepthwiseConv2d uses {used}", flush=True)


if __name__ == "__main__":
    main()

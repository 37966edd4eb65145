"""Crops per second of the blazepose pose backend (``BlazePose.estimate``) on 96 x 96 crops,
with 1 and 2 interpreter threads, and the bare model's rate in the same run as a baseline.

    python perf/bench_pose.py [--crops 256] [--repeats 5] [--size 96]

Crops: pedbench crops (``benchmark.data.nuscenes.crops.cut_crop``) of the hand-picked people
of the shared test photographs (``../shared/data/people``, ``tests/benchmark/pose/
test_blazepose.py``) with seeded jittered boxes, cycled to ``--crops``; seeded uniform
noise when the photographs are absent (the rate barely depends on the content: the model's
input is always 256 x 256). The baseline is the interpreter alone (``invoke`` on batches of
already-prepared float input, batch size as ``estimate`` uses), so the gap between the two
is the crop resampling and the post-processing. Needs the ``pose`` extra (see
``benchmark/pose/blazepose.py``).

Target: at least 100 crops/s on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmark.data.nuscenes.crops import cut_crop  # noqa: E402
from benchmark.pose import blazepose  # noqa: E402
from tests.benchmark.pose.test_blazepose import PEOPLE, PEOPLE_DIR  # noqa: E402


def make_crops(count: int, size: int, seed: int = 0) -> tuple[np.ndarray, str]:
    """(count, size, size, 3) RGB uint8 crops and a word on where they came from."""
    rng = np.random.default_rng(seed)
    if not PEOPLE_DIR.is_dir():
        noise = rng.integers(0, 256, size=(count, size, size, 3), dtype=np.uint8)
        return noise, "uniform noise (photographs not found)"
    images = {name: cv2.imread(str(PEOPLE_DIR / name)) for name, _ in PEOPLE}
    crops = []
    for i in range(count):
        name, box = PEOPLE[i % len(PEOPLE)]
        x0, y0, x1, y1 = box
        w, h = x1 - x0, y1 - y0
        cx, cy = (x0 + x1) / 2 + rng.uniform(-0.08, 0.08) * w, (y0 + y1) / 2
        scale = rng.uniform(0.9, 1.3)
        jittered = np.array([cx - scale * w / 2, cy - scale * h / 2,
                             cx + scale * w / 2, cy + scale * h / 2])
        crops.append(cut_crop(images[name], jittered, size))
    return np.stack(crops), f"{len(PEOPLE)} people of {PEOPLE_DIR.name}/, jittered boxes"


def best_rate(repeats: int, count: int, call) -> tuple[float, float]:
    """Items per second of the best of ``repeats`` timed calls (after one warm-up call), and
    the process CPU milliseconds per item of that call (on shared cores the CPU time is less
    disturbed by other processes than the wall time)."""
    call()
    best, cpu = float("inf"), float("inf")
    for _ in range(repeats):
        began, began_cpu = time.perf_counter(), time.process_time()
        call()
        wall = time.perf_counter() - began
        if wall < best:
            best, cpu = wall, time.process_time() - began_cpu
    return count / best, 1e3 * cpu / count


def model_only(backend: blazepose.BlazePose, count: int):
    """A call running the bare interpreter over ``count`` inputs in estimate's batches."""
    interpreter, index = backend._interpreter, backend._input
    batch = min(blazepose.BATCH, count)
    interpreter.resize_tensor_input(index, [batch, blazepose.INPUT_SIZE, blazepose.INPUT_SIZE, 3])
    interpreter.allocate_tensors()
    backend._batch = batch
    data = np.random.default_rng(1).random(
        (batch, blazepose.INPUT_SIZE, blazepose.INPUT_SIZE, 3), dtype=np.float32)

    def call() -> None:
        for _ in range(count // batch):
            interpreter.set_tensor(index, data)
            interpreter.invoke()

    return call, count // batch * batch


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--crops", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--size", type=int, default=96)
    args = parser.parse_args(argv)
    crops, source = make_crops(args.crops, args.size)
    load_before = os.getloadavg()[0]
    rates = {}
    for threads in (1, 2):
        backend = blazepose.BlazePose(threads=threads)
        found = float(np.mean(backend.estimate(crops)[:, :, 2].max(axis=1) > 0))
        rates[threads] = best_rate(args.repeats, len(crops), lambda b=backend: b.estimate(crops))
        call, count = model_only(backend, len(crops))
        rates[threads, "model"] = best_rate(args.repeats, count, call)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python "
          f"{platform.python_version()}, numpy {np.__version__}, load average "
          f"{load_before:.2f} before / {os.getloadavg()[0]:.2f} after")
    print(f"backend: {backend.version}")
    print(f"crops: {len(crops)} x {args.size}x{args.size} ({source}; person found in "
          f"{found:.0%}), best of {args.repeats}")
    (r1, c1), (r2, c2) = rates[1], rates[2]
    (m1, _), (m2, _) = rates[1, "model"], rates[2, "model"]
    print(f"blazepose estimate: 1 thread {r1:.0f} crops/s ({c1:.1f} CPU ms/crop), 2 threads "
          f"{r2:.0f} crops/s ({c2:.1f} CPU ms/crop); model alone {m1:.0f} / {m2:.0f} per s; "
          f"target >= 100 crops/s on 2 cores")

if __name__ == "__main__":
    main()

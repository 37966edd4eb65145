"""Speed and size of the synthetic world generator (a benchmark script, not a test).

Measures, for one config (default: the embedded ``DEFAULT_CONFIG``):

* the baseline: JPEG-encoding and writing the bare sky/ground background, the floor of any
  per-image cost;
* a per-image breakdown of one scene under cProfile (scenery, pedestrians, encode, write);
  profiling inflates Python-heavy parts, so the shares matter more than the absolute times;
* the whole generation with ``--workers`` processes, wall clock: scenes/min, images/s;
* disk use of the dataroot (images, tables, joints table).

Usage::

    python perf/bench_synth.py [--scenes N] [--workers W] [--keep DIR]

Prints a Markdown block; the current figures are in ``perf/RESULTS.md``.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from benchmark.data.synthetic import DEFAULT_CONFIG, SynthConfig, generate
from benchmark.data.synthetic.render import background
from benchmark.data.synthetic.rig import camera_rig
from benchmark.data.synthetic.scene import generate_scene
from benchmark.data.synthetic.street import make_scenery

_PARTS = {
    "scenery (quads)": "draw_scenery",
    "pedestrians (drawing)": "draw_figure",
    "pedestrians (joints, culling)": "figures_in_view",
    "JPEG encode": "imencode",
    "file write": "write_bytes",
}


def baseline_ms(config: SynthConfig, folder: Path, repeats: int = 300) -> float:
    """ms to encode and write the bare background image (after a warm-up)."""
    camera = camera_rig(config.image_width, config.image_height)[0]
    image = background(config.image_width, config.image_height, camera.cy_px, np.ones(3))
    quality = [cv2.IMWRITE_JPEG_QUALITY, config.jpeg_quality]
    for _ in range(20):
        cv2.imencode(".jpg", image, quality)
    start = time.perf_counter()
    for i in range(repeats):
        ok, data = cv2.imencode(".jpg", image, quality)
        (folder / f"base{i}.jpg").write_bytes(data.tobytes())
    return 1e3 * (time.perf_counter() - start) / repeats


def profile_scene(config: SynthConfig, folder: Path) -> tuple[float, int, dict[str, float]]:
    """(seconds, images, part -> ms per image) of scene 0 under cProfile."""
    profiler = cProfile.Profile()
    scenery = make_scenery(config.seed)
    start = time.perf_counter()
    output = profiler.runcall(generate_scene, config, 0, "scene-0001", folder, scenery)
    seconds = time.perf_counter() - start
    images = len(output.tables["sample_data"])
    stats = pstats.Stats(profiler)
    parts = {}
    for label, function in _PARTS.items():
        total = sum(row[3] for key, row in stats.stats.items() if function in key[2])
        parts[label] = 1e3 * total / images
    return seconds, images, parts


def disk_mb(root: Path) -> tuple[dict[str, float], int]:
    """(kind -> MiB, number of images) of a dataroot."""
    sizes = {"images": 0, "tables": 0, "joints table": 0}
    count = 0
    for path in root.rglob("*"):
        if not path.is_file():
            continue
        size = path.stat().st_size
        if path.suffix == ".jpg":
            sizes["images"] += size
            count += 1
        elif path.suffix == ".parquet":
            sizes["joints table"] += size
        else:
            sizes["tables"] += size
    return {k: v / 2**20 for k, v in sizes.items()}, count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=DEFAULT_CONFIG.scenes)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--keep", type=Path, help="write the dataroot here and keep it")
    args = parser.parse_args()
    config = DEFAULT_CONFIG.with_options(scenes=args.scenes)
    work = Path(tempfile.mkdtemp(prefix="bench-synth-"))
    try:
        base = baseline_ms(config, work)
        scene_s, images, parts = profile_scene(config, work / "profiled")
        out = args.keep or work / "root"
        start = time.perf_counter()
        generate(out, config, workers=args.workers, progress=False)
        wall = time.perf_counter() - start
        disk, total_images = disk_mb(out)
    finally:
        shutil.rmtree(work)
    print(f"config: {config.scenes} scenes x {config.pedestrians_per_scene} pedestrians, "
          f"{config.image_width}x{config.image_height}, JPEG q{config.jpeg_quality}; "
          f"{os.cpu_count()} CPUs visible")
    print(f"- baseline (encode + write the bare background): {base:.2f} ms/image")
    print(f"- one scene under cProfile: {scene_s:.1f} s for {images} images "
          f"({1e3 * scene_s / images:.2f} ms/image); per image:")
    for label, ms in parts.items():
        print(f"  - {label}: {ms:.2f} ms")
    print(f"- generate, {args.workers} workers: {wall:.1f} s wall, "
          f"{60 * config.scenes / wall:.1f} scenes/min, {total_images / wall:.0f} images/s")
    print(f"- disk: {sum(disk.values()):.0f} MiB ("
          + ", ".join(f"{k} {v:.1f} MiB" for k, v in disk.items()) + ")")


if __name__ == "__main__":
    main()

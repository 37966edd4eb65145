"""How well the real pose estimator (``blazepose``) agrees with the synthetic world's true
joints (``oracle``) on the default dataset's crops: detection rate and PCK at 0.2 × the
person's box height, per joint and per box-height band.

Usage::

    PEDBENCH_HOME=/tmp/home python studies/pose_agreement/pose_agreement.py [--dataset DATASET]
        [--per-band 200] [--seed 0] [--threads 2]

The dataset must carry oracle keypoints (the embedded one does). Crops are drawn at random
(seeded) among the crops the frames table references, ``--per-band`` from each band of
projected box height in pixels of the full image (20-40, 40-80, > 80 at a 900 px image
height; the default world's 360 px images are scaled). A keypoint counts as correct when
the true joint is visible and the estimate is within 0.2 × box height of it; PCK is over the
visible true joints of all crops of the band (a crop without a detection counts as wrong).
"""

from __future__ import annotations

import argparse

import numpy as np

from benchmark.data.catalog import resolve_dataset
from benchmark.data.nuscenes.crops import crop_windows
from benchmark.pose.blazepose import BlazePose

JOINTS = ("nose", "l_eye", "r_eye", "l_ear", "r_ear", "l_shoulder", "r_shoulder", "l_elbow",
          "r_elbow", "l_wrist", "r_wrist", "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle",
          "r_ankle")
BANDS_PX = ((20, 40), (40, 80), (80, 10_000))  # at 900 px image height


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset")
    parser.add_argument("--per-band", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    dataset = resolve_dataset(args.dataset)
    if (dataset.manifest.get("keypoints") or {}).get("backend") != "oracle":
        raise SystemExit(f"dataset {dataset.name!r} has no oracle keypoints")
    frames = dataset.table("frames")
    frames = frames[frames["crop_index"] >= 0].drop_duplicates("crop_index")
    config = dataset.manifest["source"].get("synthetic_config", {})
    scale = 900.0 / config.get("image_height", 900)
    boxes = frames[["box_x0", "box_y0", "box_x1", "box_y1"]].to_numpy()
    height_px = (boxes[:, 3] - boxes[:, 1]) * scale
    side = crop_windows(boxes)[:, 2].astype(float)
    rng = np.random.default_rng(args.seed)
    estimator = BlazePose(threads=args.threads)
    print(f"dataset {dataset.name} [{dataset.fingerprint[:12]}]; {estimator.version}")
    for low, high in BANDS_PX:
        pool = np.flatnonzero((height_px >= low) & (height_px < high))
        picked = rng.choice(pool, size=min(args.per_band, len(pool)), replace=False)
        rows = frames["crop_index"].to_numpy()[picked]
        order = np.argsort(rows)
        rows, picked = rows[order], picked[order]
        truth = np.asarray(dataset.keypoints[rows])
        estimate = estimator.estimate(np.asarray(dataset.crops[rows]))
        detected = (estimate[..., 2] > 0).any(axis=1)
        # Box height in crop units: pixels / crop side.
        box_h = ((boxes[picked, 3] - boxes[picked, 1]) / side[picked])[:, None]
        error = np.linalg.norm(estimate[..., :2] - truth[..., :2], axis=-1)
        visible = truth[..., 2] > 0
        correct = visible & detected[:, None] & (error <= 0.2 * box_h)
        pck = correct.sum(axis=0) / np.maximum(visible.sum(axis=0), 1)
        band = f"{low}-{high} px" if high < 10_000 else f"> {low} px"
        print(f"box {band:>10s}: {len(rows)} crops, detected {detected.mean():.2f}, "
              f"PCK@0.2h all joints {correct.sum() / max(visible.sum(), 1):.3f}")
        print("    " + ", ".join(f"{name} {value:.2f}" for name, value in zip(JOINTS, pck,
                                                                            strict=True)))


if __name__ == "__main__":
    main()

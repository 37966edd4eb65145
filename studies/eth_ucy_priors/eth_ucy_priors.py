"""ETH/UCY: what each training recording teaches about walking pace, against the held-out scene.

Usage::

    python studies/eth_ucy_priors/eth_ucy_priors.py --folds DIR

``DIR/<scene>`` built by ``pedbench build eth-ucy``.

For every fold and every source recording of its train and test splits, prints the
instances, the walkers among them (speed at t0 between 0.6 and 1.5 m/s, from the last
observed displacement), the share standing (below 0.2 m/s), and how far constant velocity
overshoots the walkers at the last horizon along their heading (mean of −(truth − CV) ·
heading, metres; positive: they cover less ground than CV says). Then per fold: that
overshoot weighted as training weighs it (by instances), and with every training recording
weighted equally, against the test scene's. A
predictor that learns its correction to CV from the train split inherits the first number;
the test scene rewards the second. Pure numpy over the dataset arrays, no training.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from benchmark.data.eth_ucy import SCENES
from benchmark.data.format import open_dataset
from benchmark.errors import PedbenchError
from predictors.cv import velocities

WALK_MPS = (0.6, 1.5)
STAND_MPS = 0.2


def recording(file: str) -> str:
    """``hotel/train/crowds_zara01_train.txt`` -> ``crowds_zara01``."""
    stem = Path(file).stem
    for suffix in ("_train", "_val"):
        stem = stem.removesuffix(suffix)
    return stem


def split_rows(dataset, split: str) -> pd.DataFrame:
    part = dataset.split(split)
    history, future = part.history, part.future
    velocity = velocities(history[:, -2:], dataset.timestamps[-2:])[:, 0]  # cv's velocity
    speed = np.linalg.norm(velocity, axis=1)
    horizon = float(dataset.future_timestamps[-1])
    cv_end = history[:, -1] + velocity * horizon
    heading = velocity / np.maximum(speed, 1e-9)[:, None]
    overshoot = -((future[:, -1] - cv_end) * heading).sum(axis=1)
    tracks = pd.read_parquet(dataset.path / "tracks.parquet").set_index("track_id")
    files = tracks.loc[part.track_ids, "file"].map(recording).to_numpy()
    return pd.DataFrame({"recording": files, "speed": speed, "overshoot": overshoot})


def summary(rows: pd.DataFrame) -> pd.DataFrame:
    walking = rows["speed"].between(*WALK_MPS)
    grouped = rows.assign(walking=walking, standing=rows["speed"] < STAND_MPS,
                          walker_overshoot=rows["overshoot"].where(walking))
    return grouped.groupby("recording").agg(
        n=("speed", "size"), walkers=("walking", "sum"),
        standing=("standing", "mean"), overshoot=("walker_overshoot", "mean"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--folds", type=Path, required=True)
    args = parser.parse_args()
    print("| fold | split | recording | instances | walkers | standing "
          "| CV overshoot, walkers (m) |")
    print("|---|---|---|---:|---:|---:|---:|")
    totals = []
    for scene in SCENES:
        dataset = open_dataset(args.folds / scene)
        weighted = {}
        for split in ("train", "test"):
            rows = split_rows(dataset, split)
            table = summary(rows)
            for r in table.itertuples():
                print(f"| {scene} | {split} | {r.Index} | {r.n:,} | {r.walkers:,} | "
                      f"{100 * r.standing:.0f} % | {r.overshoot:+.2f} |")
            walkers = rows[rows["speed"].between(*WALK_MPS)]
            weighted[split] = walkers["overshoot"].mean()
            weighted[f"{split} by recording"] = table["overshoot"].mean()
        totals.append((scene, weighted))
    print("\n| fold | train, weighted as training weighs it (m) | train, recordings weighted "
          "equally (m) | test scene (m) | train − test (m) |")
    print("|---|---:|---:|---:|---:|")
    for scene, w in totals:
        print(f"| {scene} | {w['train']:+.2f} | {w['train by recording']:+.2f} | "
              f"{w['test']:+.2f} | {w['train'] - w['test']:+.2f} |")


if __name__ == "__main__":
    try:
        main()
    except PedbenchError as exc:  # a missing or damaged dataset or checkpoint: one line
        raise SystemExit(f"{Path(__file__).name}: {exc}") from None

"""Constant-velocity forecasts for a pedbench export, written as a forecast file.

This is what a user of another framework does: read the export with plain numpy and pandas
(no pedbench import), predict, and write one .npz that ``pedbench score`` checks and scores.

    python constant_velocity.py EXPORT_DIR forecasts.npz
    pedbench score --forecasts forecasts.npz --name my-cv

Each forecast is p(t) = p0 + v t for every future timestamp t (seconds after t0), with p0
the last history position and v = (p0 - p_-1) / (t0 - t_-1) the velocity over the last
history interval: one mode (K = 1) of weight 1 and no covariances, so pedbench scores it
with the unimodal metrics (RMS, ADE, FDE).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd


def main(export: Path, out: Path) -> None:
    manifest = json.loads((export / "export.json").read_text(encoding="utf-8"))
    ids = pd.read_parquet(export / "index.parquet")["instance_id"].to_numpy()
    positions = np.load(export / "positions.npy", mmap_mode="r")  # (N, H, 2) metres
    timestamps = np.load(export / "timestamps.npy")  # (H,) seconds, last one 0
    future_t = np.load(export / "future_timestamps.npy")  # (T,) seconds after t0
    last = positions[:, -1]  # (N, 2)
    velocity = (last - positions[:, -2]) / (timestamps[-1] - timestamps[-2])  # (N, 2) m/s
    means = last[:, None, None, :] + future_t[None, None, :, None] * velocity[:, None, None, :]
    weights = np.ones((len(ids), 1))  # (N, K = 1)
    np.savez(out, instance_id=ids, means=means, weights=weights)
    print(f"{out}: {len(ids)} forecasts of {manifest['future_steps']} steps for dataset "
          f"{manifest['dataset']['name']!r}")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: python constant_velocity.py EXPORT_DIR OUT.npz")
    main(Path(sys.argv[1]), Path(sys.argv[2]))

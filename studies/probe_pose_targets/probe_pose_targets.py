"""How much of the pose a from-scratch CNN learns in app_net's pose stage, with the targets
in crop units (``raw``) or standardised (``std``): a short pose training on a sample of the
train split's crops, then on 3,000 val crops the pose head's R² and a ridge probe of the
CNN's features for which way a profile head faces (sign of nose − ears x, where
|nose − ears| > 0.01 of the crop).

    python studies/probe_pose_targets/probe_pose_targets.py \\
        DATASET raw|std [--crops 15000] [--lr 0.002]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from predictors.models.crops import CropEncoder
from predictors.models.mobilenet import FEATURES


def derived(k: np.ndarray) -> np.ndarray:
    """(N, 40) keypoint x, y − 0.5 and the nose − ears, ankles − hips, shoulders − hips."""
    xy = k[..., :2] - 0.5
    offsets = [xy[:, [0]].mean(1) - xy[:, [3, 4]].mean(1),
               xy[:, [15, 16]].mean(1) - xy[:, [11, 12]].mean(1),
               xy[:, [5, 6]].mean(1) - xy[:, [11, 12]].mean(1)]
    return np.concatenate([xy.reshape(len(k), -1), *offsets], 1).astype(np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("mode", choices=("raw", "std"))
    parser.add_argument("--crops", type=int, default=15000)
    parser.add_argument("--lr", type=float, default=0.002)
    args = parser.parse_args()
    torch.set_num_threads(2)
    torch.manual_seed(0)
    crops = np.load(args.dataset / "crops.npy", mmap_mode="r")
    keypoints = np.load(args.dataset / "keypoints.npy", mmap_mode="r")

    def rows(split: str) -> np.ndarray:
        r = np.unique(np.load(args.dataset / "splits" / split / "crop_index.npy"))
        return r[r >= 0]

    rng = np.random.default_rng(0)
    train = np.sort(rng.choice(rows("train"), args.crops, replace=False))
    val = np.sort(rng.choice(rows("val"), 3000, replace=False))
    k_val = np.asarray(keypoints[val])
    y_train, y_val = derived(np.asarray(keypoints[train])), derived(k_val)
    mean, std = y_train.mean(0), y_train.std(0) + 1e-6
    target = y_train[:, :34] if args.mode == "raw" else (y_train - mean) / std
    encoder = CropEncoder(0.6, 40, 32, None)
    head = torch.nn.Linear(FEATURES, target.shape[1])
    optimizer = torch.optim.Adam([*encoder.cnn.parameters(), *head.parameters()], lr=args.lr)
    epochs, batch = 2, 128
    steps, step, start = epochs * (len(train) // batch), 0, time.time()
    for _ in range(epochs):
        encoder.train()
        order = rng.permutation(len(train))
        for s in range(0, len(train) - batch + 1, batch):
            b = np.sort(order[s : s + batch])
            lr = args.lr * (0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * step / steps)))
            step += 1
            for group in optimizer.param_groups:
                group["lr"] = lr
            x = torch.from_numpy(np.asarray(crops[train[b]]))
            loss = (head(encoder.cnn_features(x)) - torch.from_numpy(target[b])).square().mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    encoder.eval()
    with torch.no_grad():
        def features(r: np.ndarray) -> np.ndarray:
            return torch.cat([
                encoder.cnn_features(torch.from_numpy(np.asarray(crops[r[i : i + 512]])))
                for i in range(0, len(r), 512)]).numpy()

        f_val, f_train = features(val), features(train[:5000])
        direct = head(torch.from_numpy(f_val)).numpy()
    truth = y_val[:, :34] if args.mode == "raw" else (y_val - mean) / std
    r2_head = 1 - ((direct - truth) ** 2).mean(0) / truth.var(0)
    fm, fs = f_train.mean(0), f_train.std(0) + 1e-6
    x = np.c_[(f_train - fm) / fs, np.ones(len(f_train))]
    x_val = np.c_[(f_val - fm) / fs, np.ones(len(f_val))]
    w = np.linalg.solve(x.T @ x + 500.0 * np.eye(x.shape[1]), x.T @ y_train[:5000])
    probe = x_val @ w
    profile = (k_val[:, [0, 3, 4], 2] > 0).all(1) & (np.abs(y_val[:, 34]) > 0.01)
    accuracy = (np.sign(probe[profile, 34]) == np.sign(y_val[profile, 34])).mean()
    print(f"{args.mode}: {time.time() - start:.0f} s training, pose-head R² on val "
          f"(mean over the 34 keypoint coordinates) {r2_head[:34].mean():.3f}, facing sign "
          f"accuracy of a feature probe on {int(profile.sum())} profile crops {accuracy:.3f}")


if __name__ == "__main__":
    main()

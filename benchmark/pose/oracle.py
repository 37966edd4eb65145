"""The ``oracle`` pose backend: the synthetic world's true joints, in crop coordinates.

A crop covers the square of pixels ``left .. left + side - 1`` (and the same rows from
``top``), resized to S × S (the crop windows of
:func:`benchmark.data.nuscenes.crops.crop_windows`). Pixel ``j`` is centred at coordinate
``j``, so the square spans ``[left - 0.5, left + side - 0.5)`` and a joint at image
coordinate u lies at crop coordinate ``(u - left + 0.5) / side`` (the same for v with
``top``). The score is the joint's visibility (1 in front of the camera and inside the
image; occlusion is not modelled); a joint outside the crop gets score 0 and its position
clipped to [0, 1]. Crop rows without joints stay zero.

This module works on arrays and imports nothing from :mod:`benchmark.data`: the dataset
layer (:func:`benchmark.data.keypoints.joints_of_crops`) matches crops to the dataroot's
joints and computes the windows, and calls it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from benchmark.pose import NUM_KEYPOINTS

VERSION = "1"


def to_crop_coordinates(pixels: NDArray[np.floating], windows: NDArray[np.int64]
                        ) -> NDArray[np.float64]:
    """(N, J, 2) image pixels -> (N, J, 2) crop coordinates in [0, 1] units (unclipped).

    Args:
        pixels: (N, J, 2) joint positions in the full image, pixels.
        windows: (N, 3) crop windows (left, top, side), integer pixels.
    """
    origin = windows[:, None, :2].astype(np.float64) - 0.5
    return (np.asarray(pixels, dtype=np.float64) - origin) / windows[:, None, 2:3]


def oracle_keypoints(crop_rows: NDArray[np.int64], windows: NDArray[np.int64],
                     joints: NDArray[np.floating], num_crops: int) -> NDArray[np.float32]:
    """(M, 17, 3) keypoints of every crop row: the true joints in crop coordinates.

    Args:
        crop_rows: (N,) distinct rows of ``crops.npy`` that show a rendered pedestrian.
        windows: (N, 3) the crop window (left, top, side) of each row, integer pixels.
        joints: (N, 17, 3) the true joints of each row: x, y image pixels and visibility.
        num_crops: M, rows of ``crops.npy``; the rows not in ``crop_rows`` stay zero.
    """
    xy = to_crop_coordinates(joints[..., :2], windows)
    inside = ((xy >= 0.0) & (xy <= 1.0)).all(axis=-1)
    out = np.zeros((num_crops, NUM_KEYPOINTS, 3), dtype=np.float32)
    out[crop_rows, :, :2] = np.clip(xy, 0.0, 1.0)
    out[crop_rows, :, 2] = np.where(inside, joints[..., 2], 0.0)
    return out

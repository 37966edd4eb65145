"""What an annotator would have written: keyframe boxes derived from the true motion through
the realism knobs (retrospective smoothing, then position noise), and the instance table.

Smoothing is a centred moving average of width ``smoothing_s`` over the true centre (and
heading) on the fine grid, so the annotated track starts moving up to ``smoothing_s / 2``
before the body does, as the paper observed in nuScenes. Noise is Gaussian, independent per
keyframe, on x and y; the box centre height is half the box height (flat ground).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from benchmark.data.synthetic.body import box_size
from benchmark.data.synthetic.config import SynthConfig
from benchmark.data.synthetic.ego import GRID_DT_S
from benchmark.data.synthetic.pedestrians import Pedestrian, annotated_sample_mask
from benchmark.data.synthetic.quantum import quantise_m, quantise_quaternion
from benchmark.data.synthetic.rig import yaw_quaternion
from benchmark.data.synthetic.tables import attribute_token, category_token, link, make_token
from benchmark.protocol import NDArrayF64

MOVING_SPEED_MPS = 0.2
#: Lidar points on a box of height h and width w at distance d: ~ K h w / d² (HDL-32E: 32
#: rings 1.33° apart, ~0.16° azimuth step).
LIDAR_POINTS_K = 15_000.0


def centred_average(values: NDArrayF64, width_s: float) -> NDArrayF64:
    """(G, ...) grid series -> the same series averaged over a centred window of ``width_s``
    seconds (edges repeat the end values); ``width_s`` of one grid step or less is a no-op."""
    n = int(round(width_s / GRID_DT_S))
    if n <= 1:
        return values.copy()
    n += 1 - n % 2  # odd, so the window is centred on the grid point
    half = n // 2
    padded = np.concatenate([np.repeat(values[:1], half, 0), values,
                             np.repeat(values[-1:], half, 0)])
    cumulative = np.concatenate([np.zeros_like(values[:1]), np.cumsum(padded, axis=0)])
    return (cumulative[n:] - cumulative[:-n]) / n


@dataclass(frozen=True)
class Track:
    """One pedestrian's annotations: ``mask`` (S,) which samples, ``centre`` (S, 2) metres and
    ``yaw`` (S,) radians at every sample (meaningful where ``mask``)."""

    mask: NDArray[np.bool_]
    centre: NDArrayF64
    yaw: NDArrayF64


def annotate(
    ped: Pedestrian, sample_times: NDArrayF64, ego_at_samples: NDArrayF64, config: SynthConfig,
    rng: np.random.Generator,
) -> Track:
    """Annotations of ``ped`` at the samples; draws 2 x S normals from ``rng`` whatever the
    mask, so one pedestrian's noise never depends on another's visibility."""
    grid = ped.grid
    smooth_xy = centred_average(ped.xy, config.smoothing_s)
    smooth_yaw = centred_average(ped.heading, config.smoothing_s)
    centre = np.stack([np.interp(sample_times, grid, smooth_xy[:, i]) for i in range(2)], -1)
    noise = rng.normal(0.0, 1.0, size=centre.shape) * config.position_noise_m
    yaw = np.interp(sample_times, grid, smooth_yaw)
    mask = annotated_sample_mask(sample_times, ego_at_samples, ped.centre_at(sample_times),
                                 config.annotation_range_m)
    return Track(mask, quantise_m(centre + noise), yaw)


def annotation_records(
    ped: Pedestrian, track: Track, instance_token: str, sample_tokens: list[str],
    sample_times: NDArrayF64, ego_at_samples: NDArrayF64, token_prefix: tuple,
) -> list[dict[str, Any]]:
    """sample_annotation records of one instance, linked in time."""
    w, length, h = (float(v) for v in quantise_m(box_size(ped.height)))
    speed = np.interp(sample_times, ped.grid, ped.speed)
    records = []
    for j in np.flatnonzero(track.mask):
        x, y = (float(v) for v in track.centre[j])
        distance = float(np.hypot(x - ego_at_samples[j, 0], y - ego_at_samples[j, 1]))
        moving = "pedestrian.moving" if speed[j] > MOVING_SPEED_MPS else "pedestrian.standing"
        records.append({
            "token": make_token(*token_prefix, "sample_annotation", ped.index, int(j)),
            "sample_token": sample_tokens[j],
            "instance_token": instance_token,
            "visibility_token": "4",
            "attribute_tokens": [attribute_token(moving)],
            "translation": [x, y, float(quantise_m(h / 2))],
            "size": [w, length, h],
            "rotation": quantise_quaternion(yaw_quaternion(track.yaw[j])),
            "num_lidar_pts": max(1, int(LIDAR_POINTS_K * h * w / max(distance, 1.0) ** 2)),
            "num_radar_pts": 0,
        })
    link(records)
    return records


def instance_record(ped: Pedestrian, token: str, annotations: list[dict[str, Any]]) -> dict:
    category = "human.pedestrian.child" if ped.child else "human.pedestrian.adult"
    return {
        "token": token,
        "category_token": category_token(category),
        "nbr_annotations": len(annotations),
        "first_annotation_token": annotations[0]["token"],
        "last_annotation_token": annotations[-1]["token"],
    }

"""Camera views of an instance: the image for each grid time, the projected box, and whether
the view is kept (DESIGN §5.2 steps 2-3).

Image choice, for a grid time and a camera (the camera period is the median spacing of that
camera's images in the scene, so dropped or jittered frames do not shift it):

* default (``anchor="all"``): the image whose timestamp is closest (the earlier one on a
  tie), if it lies within ``max_offset`` camera periods (default one half), so it may be up
  to half a period later than the grid time;
* causal (``anchor="keyframe"``): the latest image taken at or before the grid time, if it
  lies within ``2 * max_offset`` periods before it (default one period): the window is as
  wide as the default's but ends at the grid time, so no crop shows a moment after its
  step, and none after t0.

Box: the instance's box interpolated at the chosen image's own timestamp, clamped to the
annotated span (as the devkit does, so nothing is extrapolated) and, in the causal
variant, to t0; projected with that image's ego pose and calibration. (In the causal
variant every image is at or before t0, a keyframe, so no box uses a later annotation.)

Kept view (:class:`ViewThresholds`, defaults chosen for nuScenes' 1600 x 900 cameras):

* all 8 corners at least ``min_depth_m`` = 0.1 m in front of the camera (the devkit's
  ``box_in_image`` in-front test);
* at least ``min_inside_fraction`` = 50 % of the area of the projected 2D box (the bounding
  box of the 8 projected corners) on the image;
* a projected box at least ``min_box_height_px`` = 20 px high at an image height of 900 px,
  scaled linearly with the image height (so 10 px at 450 px): about a 1.7 m person at
  100 m with nuScenes' front camera, below which a crop holds no usable appearance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from benchmark.data.nuscenes.geometry import (
    bounding_boxes,
    box_corners,
    inside_fraction,
    project_box_corners,
    quaternion_to_matrix,
    visible_boxes,
)
from benchmark.data.nuscenes.interpolate import KeyframeSet
from benchmark.errors import DatasetError
from benchmark.protocol import NDArrayF64, NDArrayI64

#: Image height at which ``min_box_height_px`` applies; other heights scale it.
REFERENCE_IMAGE_HEIGHT_PX = 900


@dataclass(frozen=True)
class ViewThresholds:
    """When a projected box counts as a view (see the module docstring)."""

    min_depth_m: float = 0.1
    min_inside_fraction: float = 0.5
    min_box_height_px: float = 20.0
    max_offset: float = 0.5

    @classmethod
    def from_options(cls, options: dict[str, float]) -> ViewThresholds:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise DatasetError(
                f"unknown view threshold {unknown[0]!r}; expected one of {', '.join(sorted(known))}"
            )
        return cls(**{k: float(v) for k, v in options.items()})


@dataclass(frozen=True)
class CameraStream:
    """The images of one camera in one scene, in chain order.

    Attributes:
        channel: e.g. ``CAM_FRONT``.
        timestamps_us: (n,) non-decreasing, microseconds.
        tokens: (n,) sample_data tokens.
        filenames: (n,) paths relative to the dataroot.
        is_key_frame: (n,) bool.
        widths, heights: (n,) image size, pixels.
        ego_translation: (n, 3) ego pose at each image, global metres.
        ego_rotation: (n, 4) [w, x, y, z].
        camera_translation: (n, 3) camera pose in the ego frame, metres.
        camera_rotation: (n, 4) [w, x, y, z].
        intrinsics: (n, 3, 3) pixels.
    """

    channel: str
    timestamps_us: NDArrayI64
    tokens: np.ndarray
    filenames: np.ndarray
    is_key_frame: np.ndarray
    widths: NDArrayI64
    heights: NDArrayI64
    ego_translation: NDArrayF64
    ego_rotation: NDArrayF64
    camera_translation: NDArrayF64
    camera_rotation: NDArrayF64
    intrinsics: NDArrayF64

    def __len__(self) -> int:
        return len(self.timestamps_us)

    @property
    def period_us(self) -> float:
        """Median spacing of the images, microseconds (inf with fewer than two)."""
        if len(self) < 2:
            return float("inf")
        return float(np.median(np.diff(self.timestamps_us)))


def nearest_images(image_times_us: NDArrayI64, query_us: NDArrayI64,
                   max_offset_us: float) -> NDArrayI64:
    """(Q,) index of the image closest to each query time, -1 when none is within
    ``max_offset_us``; the earlier image wins a tie.

    Args:
        image_times_us: (n,) non-decreasing image timestamps, microseconds.
        query_us: (Q,) query times, microseconds.
        max_offset_us: the largest accepted |image time - query time|.
    """
    n = len(image_times_us)
    if n == 0:
        return np.full(len(query_us), -1, dtype=np.int64)
    after = np.clip(np.searchsorted(image_times_us, query_us, side="left"), 0, n - 1)
    before = np.clip(after - 1, 0, n - 1)
    d_after = np.abs(image_times_us[after] - query_us)
    d_before = np.abs(image_times_us[before] - query_us)
    best = np.where(d_before <= d_after, before, after)
    offset = np.minimum(d_before, d_after)
    return np.where(offset <= max_offset_us, best, -1).astype(np.int64)


def latest_images(image_times_us: NDArrayI64, query_us: NDArrayI64,
                  max_age_us: float) -> NDArrayI64:
    """(Q,) index of the latest image taken at or before each query time, -1 when none is
    within ``max_age_us`` before it; of images with one timestamp, the last in chain order.

    Args:
        image_times_us: (n,) non-decreasing image timestamps, microseconds.
        query_us: (Q,) query times, microseconds.
        max_age_us: the largest accepted query time - image time.
    """
    n = len(image_times_us)
    if n == 0:
        return np.full(len(query_us), -1, dtype=np.int64)
    at_or_before = np.searchsorted(image_times_us, query_us, side="right") - 1
    age = query_us - image_times_us[np.clip(at_or_before, 0, n - 1)]
    return np.where((at_or_before >= 0) & (age <= max_age_us), at_or_before, -1).astype(np.int64)


@dataclass(frozen=True)
class Views:
    """Candidate views in one camera, one per query.

    Attributes:
        image: (Q,) image index in the stream, -1 when no image is close enough.
        kept: (Q,) the view passes every threshold.
        box: (Q, 4) projected 2D box x0, y0, x1, y1, pixels (unclipped; NaN without image).
        visible_box: (Q, 4) the devkit's 2D box (hull of the corners clipped to the image),
            NaN where not kept.
    """

    image: NDArrayI64
    kept: np.ndarray
    box: NDArrayF64
    visible_box: NDArrayF64


def camera_views(
    keys: KeyframeSet,
    instance: NDArrayI64,
    stream: CameraStream,
    query_us: NDArrayI64,
    limit_us: NDArrayI64,
    thresholds: ViewThresholds,
    *,
    causal: bool = False,
) -> Views:
    """The views in one camera of (Q,) instances at (Q,) grid times.

    Args:
        keys: the annotations of the scene's instances.
        instance: (Q,) instance of each query.
        stream: the camera's images.
        query_us: (Q,) grid times, microseconds.
        limit_us: (Q,) latest annotation time the box of each view may use (t0 in the causal
            variant, the last annotation otherwise), microseconds.
        thresholds: the view criteria.
        causal: take the latest image at or before each grid time, not the nearest (see the
            module docstring).
    """
    q = len(query_us)
    if causal:
        image = latest_images(stream.timestamps_us, query_us,
                              2 * thresholds.max_offset * stream.period_us)
    else:
        image = nearest_images(stream.timestamps_us, query_us,
                               thresholds.max_offset * stream.period_us)
    box = np.full((q, 4), np.nan)
    kept = np.zeros(q, dtype=bool)
    visible = np.full((q, 4), np.nan)
    rows = np.flatnonzero(image >= 0)
    if rows.size == 0:
        return Views(image, kept, box, visible)
    img = image[rows]
    inst = np.asarray(instance)[rows]
    box_time = np.clip(stream.timestamps_us[img], keys.first_us(inst), limit_us[rows])
    boxes = keys.interpolate(inst, box_time)
    corners = box_corners(boxes.centres, boxes.sizes, boxes.rotations)
    camera, pixels = project_box_corners(
        corners, stream.ego_translation[img], stream.ego_rotation[img],
        stream.camera_translation[img], stream.camera_rotation[img], stream.intrinsics[img],
    )
    in_front = (camera[..., 2] >= thresholds.min_depth_m).all(axis=1)
    projected = np.where(in_front[:, None], bounding_boxes(pixels), np.nan)
    widths, heights = stream.widths[img], stream.heights[img]
    min_height = thresholds.min_box_height_px * heights / REFERENCE_IMAGE_HEIGHT_PX
    with np.errstate(invalid="ignore"):
        ok = (in_front
              & (projected[:, 3] - projected[:, 1] >= min_height)
              & (inside_fraction(projected, widths, heights) >= thresholds.min_inside_fraction))
    box[rows] = projected
    on_canvas = ok & (projected[:, :2] >= 0).all(axis=1) & (projected[:, 2] <= widths) \
        & (projected[:, 3] <= heights)
    visible[rows[on_canvas]] = projected[on_canvas]
    # Only boxes crossing the image border need the hull clipping.
    crossing = np.flatnonzero(ok & ~on_canvas)
    visible[rows[crossing]] = visible_boxes(pixels[crossing], widths[crossing],
                                            heights[crossing])
    kept[rows] = ok & ~np.isnan(visible[rows, 0])
    return Views(image, kept, box, visible)


def crop_views(stream: CameraStream, image: NDArrayI64, windows: NDArrayI64) -> NDArrayF64:
    """(N, 3) the camera behind each crop: its x, y in global metres and the global bearing
    (radians, 0 = +x, counter-clockwise) of its ray through the crop centre.

    The same ego pose and calibration that project the box are used (those of the image).
    Pixel ``j`` is centred at coordinate ``j`` (the projection's convention), so the centre
    of a crop covering pixels ``left .. left + side - 1`` is at ``left + (side - 1) / 2``.

    Args:
        stream: the camera's images.
        image: (N,) image index of each crop in the stream.
        windows: (N, 3) integer crop windows (left, top, side), pixels.
    """
    image = np.asarray(image, dtype=np.int64)
    centre = windows[:, :2] + (windows[:, 2:3] - 1) / 2.0
    pixel = np.concatenate([centre, np.ones((len(image), 1))], axis=1)
    ray_camera = np.linalg.solve(stream.intrinsics[image], pixel[..., None])[..., 0]
    camera_to_ego = quaternion_to_matrix(stream.camera_rotation[image])
    ego_to_global = quaternion_to_matrix(stream.ego_rotation[image])
    ray = (ego_to_global @ (camera_to_ego @ ray_camera[..., None]))[..., 0]
    position = (ego_to_global @ stream.camera_translation[image][..., None])[..., 0] \
        + stream.ego_translation[image]
    return np.stack([position[:, 0], position[:, 1], bearing(ray[:, 1], ray[:, 0])], axis=1)


def bearing(y: NDArrayF64, x: NDArrayF64) -> NDArrayF64:
    """(N,) ``atan2(y, x)`` in radians, the same bits on every CPU.

    numpy's ``arctan2`` dispatches to AVX-512 code where the CPU has it, whose results differ
    from the C library's in the last bit, so the same dataroot built views that differed by
    machine kind and with them the dataset's fingerprint. The C library's ``atan2``, which
    numpy also uses on CPUs without AVX-512, gives one value everywhere; per element it costs
    about 0.1 µs, a few milliseconds per scene.
    """
    return np.fromiter(map(math.atan2, y.tolist(), x.tolist()), dtype=np.float64, count=len(y))

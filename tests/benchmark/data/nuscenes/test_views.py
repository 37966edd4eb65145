"""Image choice (nearest, and latest at or before for the causal variant) and the
kept-view thresholds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmark.data.nuscenes.geometry import quaternion_from_yaw
from benchmark.data.nuscenes.interpolate import Boxes, KeyframeSet
from benchmark.data.nuscenes.views import (
    CameraStream,
    ViewThresholds,
    bearing,
    camera_views,
    latest_images,
    nearest_images,
)
from benchmark.errors import DatasetError

# 12 Hz with jitter and one dropped frame (between 333 and 500 ms).
IMAGE_US = np.array([0, 85_000, 166_000, 251_000, 333_000, 500_000, 584_000, 668_000],
                    dtype=np.int64)


@pytest.mark.parametrize(("query", "expected"), [
    pytest.param(0, 0, id="exact"),
    pytest.param(120_000, 1, id="closer to the earlier"),
    pytest.param(130_000, 2, id="closer to the later"),
    pytest.param(125_500, 1, id="tie goes to the earlier"),
    pytest.param(400_000, -1, id="in the dropped frame's gap"),
    pytest.param(460_000, 5, id="near the gap's end"),
    pytest.param(-30_000, 0, id="before the first, within half a period"),
    pytest.param(-60_000, -1, id="before the first, too far"),
    pytest.param(700_000, 7, id="after the last, within half a period"),
])
def test_nearest_image_with_irregular_timestamps(query: int, expected: int) -> None:
    period = float(np.median(np.diff(IMAGE_US)))
    got = nearest_images(IMAGE_US, np.array([query]), 0.5 * period)
    assert got.tolist() == [expected]


@pytest.mark.parametrize(("query", "expected"), [
    pytest.param(0, 0, id="exact"),
    pytest.param(120_000, 1, id="closer to the earlier"),
    pytest.param(160_000, 1, id="closer to the later, which is after"),
    pytest.param(166_000, 2, id="exact, later"),
    pytest.param(400_000, 4, id="in the dropped frame's gap, within a period"),
    pytest.param(499_000, -1, id="in the gap, more than a period after"),
    pytest.param(-1, -1, id="before the first"),
    pytest.param(750_000, 7, id="after the last, within a period"),
    pytest.param(760_000, -1, id="after the last, too far"),
])
def test_latest_image_at_or_before(query: int, expected: int) -> None:
    """The causal variant's choice: never an image after the query time, and none older
    than one camera period (the same window width as the nearest rule's)."""
    period = float(np.median(np.diff(IMAGE_US)))
    got = latest_images(IMAGE_US, np.array([query]), period)
    assert got.tolist() == [expected]


def test_latest_image_of_equal_timestamps_is_the_last() -> None:
    times = np.array([0, 83_000, 83_000, 166_000], dtype=np.int64)
    assert latest_images(times, np.array([83_000, 100_000]), 83_000.0).tolist() == [2, 2]


def stream(n: int = 8, width: int = 1600, height: int = 900) -> CameraStream:
    """A camera 1.5 m above the global origin looking along +x, images 83 ms apart."""
    times = IMAGE_US[:n]
    return CameraStream(
        channel="CAM_FRONT", timestamps_us=times, tokens=np.array([f"sd{i}" for i in range(n)]),
        filenames=np.array([f"f{i}.jpg" for i in range(n)]), is_key_frame=np.zeros(n, bool),
        widths=np.full(n, width), heights=np.full(n, height),
        ego_translation=np.zeros((n, 3)), ego_rotation=np.tile([1.0, 0, 0, 0], (n, 1)),
        camera_translation=np.tile([0.0, 0.0, 1.5], (n, 1)),
        camera_rotation=np.tile([0.5, -0.5, 0.5, -0.5], (n, 1)),
        intrinsics=np.tile(np.array([[1266.0, 0, 816], [0, 1266.0, 492], [0, 0, 1]]) * np.array(
            [[height / 900], [height / 900], [1]]), (n, 1, 1)),
    )


def one(times: np.ndarray, centres: np.ndarray, sizes: np.ndarray) -> KeyframeSet:
    rotations = np.tile(quaternion_from_yaw(0.0), (len(times), 1))
    return KeyframeSet(times, Boxes(centres, sizes, rotations), np.array([0, len(times)]))


def standing(x: float, y: float, height_m: float = 1.75) -> KeyframeSet:
    times = np.array([0, 700_000], dtype=np.int64)
    return one(times, np.tile([x, y, height_m / 2], (2, 1)),
               np.tile([0.6, 0.6, height_m], (2, 1)))


def views_of(keys: KeyframeSet, cam: CameraStream, thresholds: ViewThresholds | None = None,
             query_us: int = 100_000):
    return camera_views(keys, np.zeros(1, dtype=np.int64), cam, np.array([query_us]),
                        keys.last_us(np.zeros(1, dtype=np.int64)), thresholds or ViewThresholds())


@pytest.mark.parametrize(("x", "y", "kept"), [
    pytest.param(10.0, 0.0, True, id="ahead"),
    pytest.param(-10.0, 0.0, False, id="behind"),
    pytest.param(0.2, 0.0, False, id="straddles the image plane"),
    pytest.param(10.0, 9.0, False, id="mostly off the left edge"),
    pytest.param(10.0, 6.0, True, id="partly off the left edge"),
    pytest.param(150.0, 0.0, False, id="too small"),
])
def test_view_thresholds(x: float, y: float, kept: bool) -> None:
    assert views_of(standing(x, y), stream()).kept.tolist() == [kept]


def test_min_height_scales_with_the_image_height() -> None:
    # 1.75 m at 90 m through f = 1266 px is 24.6 px at 900 px: above 20 px at 900 px, and
    # the same scene at 450 px is 12.3 px against a threshold of 10 px.
    keys = standing(90.0, 0.0)
    for height in (900, 450):
        assert views_of(keys, stream(height=height, width=height * 16 // 9)).kept.tolist() == [
            True]
    strict = ViewThresholds(min_box_height_px=30.0)
    assert views_of(keys, stream(), strict).kept.tolist() == [False]


def test_view_box_is_projected_at_the_image_timestamp() -> None:
    # Walking along y at 2 m/s; the grid time 100 ms picks the image at 85 ms.
    times = np.array([0, 700_000], dtype=np.int64)
    centres = np.array([[10.0, 0.0, 0.9], [10.0, 1.4, 0.9]])
    v = views_of(one(times, centres, np.tile([0.6, 0.6, 1.8], (2, 1))), stream())
    assert v.image.tolist() == [1]
    centre_x = (v.box[0, 0] + v.box[0, 2]) / 2
    lateral = 2.0 * 0.085  # metres walked by the image time
    # The box centre in pixels sits left of the principal point by f * y / depth.
    assert centre_x == pytest.approx(816 - 1266 * lateral / 10.0, abs=1.0)


def test_causal_view_is_the_image_before_and_projected_at_its_timestamp() -> None:
    """At 160 ms the nearest image is the one at 166 ms; the causal choice is the one at
    85 ms, and the box is the walker's position at 85 ms."""
    times = np.array([0, 700_000], dtype=np.int64)
    centres = np.array([[10.0, 0.0, 0.9], [10.0, 1.4, 0.9]])
    keys = one(times, centres, np.tile([0.6, 0.6, 1.8], (2, 1)))
    instance = np.zeros(1, dtype=np.int64)
    kwargs = {"query_us": np.array([160_000]), "limit_us": keys.last_us(instance),
              "thresholds": ViewThresholds()}
    nearest = camera_views(keys, instance, stream(), **kwargs)
    causal = camera_views(keys, instance, stream(), **kwargs, causal=True)
    assert (nearest.image.tolist(), causal.image.tolist()) == ([2], [1])
    reference = views_of(keys, stream(), query_us=85_000)
    np.testing.assert_array_equal(causal.box, reference.box)


def test_no_image_within_half_a_period_gives_no_view() -> None:
    v = views_of(standing(10.0, 0.0), stream(), query_us=400_000)
    assert v.image.tolist() == [-1] and v.kept.tolist() == [False]


def test_unknown_threshold_is_named() -> None:
    with pytest.raises(DatasetError, match="min_height"):
        ViewThresholds.from_options({"min_height": 3})


def test_bearings_are_the_c_librarys_atan2_bit_for_bit() -> None:
    """The crop views' bearing is the same on every CPU: numpy's AVX-512 arctan2 differs in
    the last bit, the C library's atan2 does not depend on the CPU's vector units."""
    rng = np.random.default_rng(3)
    y, x = rng.normal(size=(2, 5000)) * np.array([[1.0], [40.0]])
    y[:4], x[:4] = [0.0, -0.0, 1.0, -1.0], [-1.0, -1.0, 0.0, 0.0]
    got = bearing(y, x)
    assert got.dtype == np.float64 and got.shape == (5000,)
    assert [v.hex() for v in got.tolist()] == [math.atan2(a, b).hex()
                                              for a, b in zip(y, x, strict=True)]
    np.testing.assert_allclose(got, np.arctan2(y, x), rtol=1e-15, atol=0)

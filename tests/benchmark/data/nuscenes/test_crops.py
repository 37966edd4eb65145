"""Crop geometry and image reading (missing, truncated, unreadable, wrong size)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from benchmark.data.nuscenes.crops import crop_window, cut_crop, read_image, shrink
from benchmark.errors import DatasetError


def test_crop_window_is_twice_the_larger_side_centred() -> None:
    assert crop_window(np.array([100.0, 50.0, 120.0, 110.0])) == (50, 20, 120)
    assert crop_window(np.array([10.0, 10.0, 10.2, 10.2])) == (10, 10, 1)


def test_crop_pads_with_zeros_outside_the_image_and_is_rgb() -> None:
    image = np.zeros((100, 200, 3), np.uint8)
    image[:, :] = (255, 0, 0)  # BGR blue
    # A 20 x 20 box at the top-left corner: the 40 x 40 crop is a quarter outside each way.
    crop = cut_crop(image, np.array([0.0, 0.0, 20.0, 20.0]), 40)
    assert crop.shape == (40, 40, 3)
    assert (crop[:10, :] == 0).all() and (crop[:, :10] == 0).all()
    assert (crop[10:, 10:] == (0, 0, 255)).all()  # RGB blue


def test_crop_resizes_to_the_requested_size() -> None:
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (300, 400, 3), dtype=np.uint8)
    box = np.array([100.0, 100.0, 150.0, 200.0])  # 200 x 200 crop, shrunk to 50
    crop = cut_crop(image, box, 50)
    x0, y0, side = crop_window(box)
    expected = cv2.resize(image[y0 : y0 + side, x0 : x0 + side], (50, 50),
                          interpolation=cv2.INTER_AREA)[:, :, ::-1]
    # Two exact halvings then bilinear at scale 1 equal one 4 x 4 area average, but for
    # the rounding of the intermediate 2 x 2 means.
    assert np.abs(crop.astype(int) - expected).max() <= 1
    assert cut_crop(image, np.array([10.0, 10.0, 15.0, 20.0]), 96).shape == (96, 96, 3)


@pytest.mark.parametrize("side", [97, 150, 191, 192, 385, 700])
def test_shrinking_averages_like_an_area_resize(side: int) -> None:
    # A smooth image plus pixel noise: averaging removes the noise, aliasing keeps it.
    rng = np.random.default_rng(side)
    y, x = np.mgrid[0:side, 0:side]
    smooth = np.stack([x * 200 // side, y * 200 // side, (x + y) * 100 // side], -1)
    square = np.clip(smooth + rng.integers(-40, 41, smooth.shape), 0, 255).astype(np.uint8)
    truth = cv2.resize(smooth.astype(np.uint8), (48, 48), interpolation=cv2.INTER_AREA)

    def error(image):
        return np.abs(image.astype(float) - truth).mean()

    area = cv2.resize(square, (48, 48), interpolation=cv2.INTER_AREA)
    linear = cv2.resize(square, (48, 48), interpolation=cv2.INTER_LINEAR)
    assert error(shrink(square, 48)) <= 1.3 * error(area) + 0.5
    if side >= 4 * 48:
        assert error(linear) > 1.5 * error(shrink(square, 48))


@pytest.fixture
def jpeg(tmp_path: Path) -> Path:
    rng = np.random.default_rng(1)
    path = tmp_path / "img.jpg"
    cv2.imwrite(str(path), rng.integers(0, 256, (60, 80, 3), dtype=np.uint8))
    return path


def test_reads_a_good_image(jpeg: Path) -> None:
    image, problem = read_image(jpeg, 80, 60)
    assert problem is None and image.shape == (60, 80, 3)


def test_missing_truncated_and_unreadable_images(jpeg: Path, tmp_path: Path) -> None:
    assert read_image(tmp_path / "nope.jpg", 80, 60) == (None, "missing")
    data = jpeg.read_bytes()
    truncated = tmp_path / "truncated.jpg"
    truncated.write_bytes(data[: len(data) // 2])
    assert read_image(truncated, 80, 60) == (None, "truncated")
    garbage = tmp_path / "garbage.jpg"
    garbage.write_bytes(b"not an image at all")
    assert read_image(garbage, 80, 60) == (None, "unreadable")
    empty = tmp_path / "empty.jpg"
    empty.write_bytes(b"")
    assert read_image(empty, 80, 60) == (None, "unreadable")


def test_padding_after_the_end_marker_is_accepted(jpeg: Path) -> None:
    jpeg.write_bytes(jpeg.read_bytes() + b"\x00" * 100)
    assert read_image(jpeg, 80, 60)[1] is None


def test_wrong_size_is_an_error_naming_the_file(jpeg: Path) -> None:
    with pytest.raises(DatasetError, match=r"img\.jpg: image is 80 x 60 px .* says 1600 x 900"):
        read_image(jpeg, 1600, 900)

"""The BlazePose pose backend on real photographs (skipped without the ``pose`` extra).

The photographs live in the shared data folder beside the repository (never copied into
it; see its README.md for credits). Each person's box was picked by hand; crops are cut
exactly as the nuScenes builder cuts them.
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from benchmark.data.nuscenes.crops import crop_window, cut_crop
from benchmark.pose.blazepose import BlazePose, PoseBackendUnavailable

PEOPLE_DIR = Path(__file__).resolve().parents[4] / "shared" / "data" / "people"

# image, whole-body box x0, y0, x1, y1 in image pixels (by hand)
PEOPLE = [
    ("soccer.jpeg", (635, 30, 955, 735)),  # green player, running towards the camera
    ("soccer.jpeg", (310, 25, 580, 570)),  # white player, out of focus behind
    ("000000000785.jpg", (280, 44, 500, 392)),  # skier, turned sideways
    ("000000081988.jpg", (268, 128, 512, 372)),  # surfer seen from behind, arms spread
    ("000000541055.jpg", (370, 80, 457, 305)),  # skier on the right, 225 px tall
    ("000000541055.jpg", (150, 78, 207, 305)),  # skier on the left, partly hidden
]
SIZE = 96
DECENT = 0.5
NOSE, L_SHOULDER, R_SHOULDER, L_HIP, R_HIP, L_ANKLE, R_ANKLE = 0, 5, 6, 11, 12, 15, 16


@pytest.fixture(scope="module")
def blazepose() -> BlazePose:
    try:
        return BlazePose(threads=2)
    except PoseBackendUnavailable as error:
        pytest.skip(f"the pose extra is not installed: {error}")


@pytest.fixture(scope="module")
def people() -> tuple[np.ndarray, np.ndarray]:
    """(n, 96, 96, 3) RGB crops of PEOPLE and (n, 4) their boxes in [0, 1] crop coordinates."""
    if not PEOPLE_DIR.is_dir():
        pytest.skip(f"the test photographs are not at {PEOPLE_DIR}")
    crops, boxes = [], []
    for name, box in PEOPLE:
        image = cv2.imread(str(PEOPLE_DIR / name))
        assert image is not None, name
        box = np.array(box, dtype=np.float64)
        left, top, side = crop_window(box)
        crops.append(cut_crop(image, box, SIZE))
        boxes.append((box - [left, top, left, top]) / side)
    return np.stack(crops), np.array(boxes)


@pytest.fixture(scope="module")
def keypoints(blazepose: BlazePose, people: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    return blazepose.estimate(people[0])


def test_shape_dtype_range(keypoints: np.ndarray) -> None:
    assert keypoints.shape == (len(PEOPLE), 17, 3)
    assert keypoints.dtype == np.float32
    assert np.isfinite(keypoints).all()
    assert (keypoints >= 0).all() and (keypoints <= 1).all()


def test_every_person_found(keypoints: np.ndarray) -> None:
    for (name, box), row in zip(PEOPLE, keypoints, strict=True):
        assert np.median(row[:, 2]) > 0.8, (name, box, row[:, 2])


def test_body_layout(keypoints: np.ndarray) -> None:
    """Image y grows downwards: ankles below hips, nose above shoulders."""
    for (name, box), row in zip(PEOPLE, keypoints, strict=True):
        y = row[:, 1]
        assert min(y[L_ANKLE], y[R_ANKLE]) > max(y[L_HIP], y[R_HIP]), (name, box)
        assert y[NOSE] < min(y[L_SHOULDER], y[R_SHOULDER]), (name, box)


def test_confident_keypoints_inside_the_box(
        keypoints: np.ndarray, people: tuple[np.ndarray, np.ndarray]) -> None:
    tolerance = 0.01  # of the crop side: one pixel of a 96 px crop
    for (name, _), row, (x0, y0, x1, y1) in zip(PEOPLE, keypoints, people[1], strict=True):
        decent = row[row[:, 2] >= DECENT]
        assert len(decent) >= 10, name
        x, y = decent[:, 0], decent[:, 1]
        assert (x >= x0 - tolerance).all() and (x <= x1 + tolerance).all(), (name, decent)
        assert (y >= y0 - tolerance).all() and (y <= y1 + tolerance).all(), (name, decent)


def test_empty_crops_score_zero(blazepose: BlazePose) -> None:
    black = np.zeros((3, SIZE, SIZE, 3), dtype=np.uint8)
    out = blazepose.estimate(black)
    assert out.shape == (3, 17, 3) and out.dtype == np.float32
    assert (out == 0).all()
    assert blazepose.estimate(black[:0]).shape == (0, 17, 3)


def test_deterministic_across_calls_batches_and_threads(
        blazepose: BlazePose, people: tuple[np.ndarray, np.ndarray],
        keypoints: np.ndarray) -> None:
    crops = people[0]
    np.testing.assert_array_equal(blazepose.estimate(crops), keypoints)
    one_by_one = np.concatenate([blazepose.estimate(crops[i:i + 1]) for i in range(len(crops))])
    np.testing.assert_array_equal(one_by_one, keypoints)
    # More crops than one interpreter batch, the people in the middle of it.
    black = np.zeros((7, SIZE, SIZE, 3), dtype=np.uint8)
    mixed = blazepose.estimate(np.concatenate([black, crops, black]))
    np.testing.assert_array_equal(mixed[7:-7], keypoints)
    assert (mixed[:7] == 0).all() and (mixed[-7:] == 0).all()
    np.testing.assert_array_equal(BlazePose(threads=1).estimate(crops), keypoints)


class _NaNOutputs:
    """The real interpreter, with NaN landmarks for crop 0 and a NaN nose heatmap for crop 1."""

    def __init__(self, real: object, landmarks: int, heatmap: int) -> None:
        self._real, self._landmarks, self._heatmap = real, landmarks, heatmap

    def __getattr__(self, name: str) -> object:
        return getattr(self._real, name)

    def get_tensor(self, index: int) -> np.ndarray:
        out = self._real.get_tensor(index).copy()
        if index == self._landmarks:
            out[0] = np.nan
        if index == self._heatmap:
            out[1, ..., 0] = np.nan
        return out


def test_non_finite_model_output_gives_zero_rows(
        people: tuple[np.ndarray, np.ndarray], keypoints: np.ndarray) -> None:
    backend = BlazePose(threads=1)
    backend._interpreter = _NaNOutputs(backend._interpreter, backend._landmarks,
                                       backend._heatmap)
    out = backend.estimate(people[0][:3])
    assert (out[:2] == 0).all()
    np.testing.assert_array_equal(out[2], keypoints[2])


def test_version_names_model_and_interpreter(blazepose: BlazePose) -> None:
    assert blazepose.name == "blazepose"
    assert "pose_landmark_full" in blazepose.version
    assert "ai-edge-litert" in blazepose.version


def test_rejects_malformed_crops(blazepose: BlazePose) -> None:
    with pytest.raises(ValueError, match="uint8"):
        blazepose.estimate(np.zeros((1, SIZE, SIZE, 3), dtype=np.float32))
    with pytest.raises(ValueError, match="S, S, 3"):
        blazepose.estimate(np.zeros((1, SIZE, SIZE // 2, 3), dtype=np.uint8))


def test_missing_interpreter_names_the_install_line(monkeypatch: pytest.MonkeyPatch) -> None:
    """Runs without the extra too: a missing package is one actionable sentence."""
    monkeypatch.setitem(sys.modules, "ai_edge_litert.interpreter", None)
    with pytest.raises(PoseBackendUnavailable, match=r"pip install 'pedbench\[pose\]'") as info:
        BlazePose()
    assert "--no-deps mediapipe==0.10.14" in str(info.value)


def test_missing_model_names_the_install_line(monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib.metadata

    def absent(name: str) -> None:
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "distribution", absent)
    with pytest.raises(PoseBackendUnavailable, match="--no-deps mediapipe==0.10.14"):
        BlazePose()

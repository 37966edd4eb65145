"""BlazePose (MediaPipe Pose, "full" landmark model) as an offline pose backend (DESIGN §7).

Install: ``pip install 'pedbench[pose]'`` (the ``ai-edge-litert`` interpreter), then
``pip install --no-deps mediapipe==0.10.14`` for its bundled ``pose_landmark_full.tflite``;
nothing is downloaded at run time. Why mediapipe cannot be part of the extra is in
``docs/datasets.md`` (Pose keypoints).

This module never imports mediapipe: it finds the model file through the installed
distribution's metadata and runs only the landmark stage, directly on the crop, with the
``ai-edge-litert`` interpreter (XNNPACK on the CPU). mediapipe's person detector is not
needed, since the crop already centres the person.

Input: each crop's centred square of side :data:`CENTRE` x its side (1.15 x the box's
larger side, as the crop's side is twice that) is resized bilinearly to the model's
256 x 256 RGB input in [0, 1], and the landmarks are mapped back to the whole crop's [0, 1]
coordinates. Outputs used: ``Identity`` (1, 195), 39 landmarks x (x, y, z, visibility,
presence) with x, y in input pixels and logits for the rest; ``Identity_1`` (1, 1), the
pose-presence score; ``Identity_3`` (1, 64, 64, 39), heatmap logits, from which x and y are
refined as mediapipe does (sigmoid-weighted mean in a 7 x 7 window, used when its largest
weight is at least :data:`HEATMAP_MIN_CONFIDENCE`). BlazePose-33 is mapped to COCO-17 by
:data:`COCO_FROM_BLAZEPOSE`.

Scores: a row is a person when the presence score is at least :data:`PRESENCE_THRESHOLD`;
then each keypoint's score is presence x sigmoid(visibility). Other rows, and rows with a
non-finite model output, are zeros; a keypoint outside the crop is clipped to its border
with score 0. Crops run in batches of up to :data:`BATCH`; the output depends neither on the
batch split nor on the thread count (tested bit for bit).
"""

from __future__ import annotations

import hashlib
import importlib.metadata as metadata
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from benchmark.pose import PoseError

MODEL_FILE = "mediapipe/modules/pose_landmark/pose_landmark_full.tflite"
INPUT_SIZE = 256
#: Side of the square given to the model, as a fraction of the crop's side: the landmark
#: model expects the body to fill about 80 % of its input, and of the fractions tried this
#: one has the lowest keypoint error (docs/datasets.md, Pose keypoints).
CENTRE = 0.575
#: mediapipe's ThresholdingCalculator on the pose-presence score.
PRESENCE_THRESHOLD = 0.5
BATCH = 8
HEATMAP_KERNEL = 7
HEATMAP_MIN_CONFIDENCE = 0.5
# COCO-17 order: nose, left/right eye, left/right ear, shoulders, elbows, wrists, hips, knees,
# ankles (left before right), as BlazePose-33 indices.
COCO_FROM_BLAZEPOSE = (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)

_INSTALL = "pip install 'pedbench[pose]' and pip install --no-deps mediapipe==0.10.14"


class PoseBackendUnavailable(PoseError):
    """A pose backend's optional packages or model file are not installed."""


def _sigmoid(x: NDArray[np.float32]) -> NDArray[np.float32]:
    return (0.5 + 0.5 * np.tanh(0.5 * x)).astype(np.float32)


class BlazePose:
    """MediaPipe BlazePose full landmark model on pedbench crops, mapped to COCO-17."""

    name = "blazepose"

    def __init__(self, threads: int = 2) -> None:
        if threads < 1:
            raise ValueError(f"threads must be at least 1, got {threads}")
        try:
            from ai_edge_litert.interpreter import Interpreter
        except ImportError as error:
            raise PoseBackendUnavailable(
                f"the blazepose pose backend needs ai-edge-litert ({error}): {_INSTALL}"
            ) from None
        try:
            mediapipe = metadata.distribution("mediapipe")
        except metadata.PackageNotFoundError:
            raise PoseBackendUnavailable(
                f"the blazepose pose backend needs the model file bundled with mediapipe, "
                f"which is not installed: {_INSTALL}"
            ) from None
        model = Path(str(mediapipe.locate_file(MODEL_FILE)))
        if not model.is_file():
            raise PoseBackendUnavailable(
                f"the installed mediapipe {mediapipe.version} has no {MODEL_FILE} (versions "
                f"from 0.10.30 bundle no models): {_INSTALL}"
            )
        data = model.read_bytes()
        self._interpreter = Interpreter(model_content=data, num_threads=threads)
        self._input = self._interpreter.get_input_details()[0]["index"]
        outputs = {d["name"]: d for d in self._interpreter.get_output_details()}
        expected = {"Identity": (1, 195), "Identity_1": (1, 1), "Identity_3": (1, 64, 64, 39)}
        found = {name: tuple(outputs[name]["shape"]) for name in expected if name in outputs}
        if found != expected or tuple(self._interpreter.get_input_details()[0]["shape"]) != (
                1, INPUT_SIZE, INPUT_SIZE, 3):
            raise PoseBackendUnavailable(
                f"{model} is not the BlazePose full landmark model this backend reads "
                f"(outputs {found}): {_INSTALL}"
            )
        self._landmarks, self._presence, self._heatmap = (
            outputs[name]["index"] for name in expected)
        self._batch = 0
        self._version = (
            f"mediapipe {mediapipe.version} pose_landmark_full "
            f"sha256:{hashlib.sha256(data).hexdigest()[:12]}, "
            f"ai-edge-litert {metadata.version('ai-edge-litert')}, centre {CENTRE}"
        )

    @property
    def version(self) -> str:
        """Model file, interpreter and input framing; recorded in dataset manifests."""
        return self._version

    def estimate(self, crops: NDArray[np.uint8]) -> NDArray[np.float32]:
        """(n, 17, 3) COCO-17 keypoints of (n, S, S, 3) RGB uint8 crops: x and y in [0, 1]
        crop coordinates, a score in [0, 1]; rows without a person are zeros."""
        crops = np.asarray(crops)
        if crops.ndim != 4 or crops.shape[1] != crops.shape[2] or crops.shape[3] != 3:
            raise ValueError(f"crops must be (n, S, S, 3), got {crops.shape}")
        if crops.dtype != np.uint8:
            raise ValueError(f"crops must be uint8, got {crops.dtype}")
        out = np.zeros((len(crops), len(COCO_FROM_BLAZEPOSE), 3), dtype=np.float32)
        for start in range(0, len(crops), BATCH):
            out[start:start + BATCH] = self._estimate_batch(crops[start:start + BATCH])
        return out

    def _estimate_batch(self, crops: NDArray[np.uint8]) -> NDArray[np.float32]:
        n, side = len(crops), crops.shape[1]
        if n != self._batch:
            self._interpreter.resize_tensor_input(self._input, [n, INPUT_SIZE, INPUT_SIZE, 3])
            self._interpreter.allocate_tensors()
            self._batch = n
        # Output pixel centre (u + 0.5) samples crop position margin + (u + 0.5) * step.
        margin, step = side * (1 - CENTRE) / 2, side * CENTRE / INPUT_SIZE
        warp = np.array([[step, 0, margin + step / 2 - 0.5],
                         [0, step, margin + step / 2 - 0.5]], dtype=np.float64)
        pixels = np.empty((n, INPUT_SIZE, INPUT_SIZE, 3), dtype=np.uint8)
        for i in range(n):
            cv2.warpAffine(crops[i], warp, (INPUT_SIZE, INPUT_SIZE), dst=pixels[i],
                           flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        self._interpreter.set_tensor(
            self._input, np.multiply(pixels, np.float32(1 / 255), dtype=np.float32))
        self._interpreter.invoke()
        keep = np.array(COCO_FROM_BLAZEPOSE)
        landmarks = self._interpreter.get_tensor(self._landmarks).reshape(n, 39, 5)[:, keep]
        presence = self._interpreter.get_tensor(self._presence).reshape(n)
        heatmap = self._interpreter.get_tensor(self._heatmap)

        xy = _refine(landmarks[..., :2] / INPUT_SIZE, heatmap, keep)
        xy = (1 - CENTRE) / 2 + CENTRE * xy  # model input [0, 1] -> whole crop [0, 1]
        score = presence[:, None] * _sigmoid(landmarks[..., 3])
        inside = np.all((xy >= 0) & (xy <= 1), axis=-1)
        score = np.where(inside, score, 0)
        result = np.concatenate([np.clip(xy, 0, 1), score[..., None]], axis=-1)
        finite = np.isfinite(landmarks).all(axis=(1, 2)) & np.isfinite(presence)
        finite &= np.isfinite(xy).all(axis=(1, 2))  # also NaN in a heatmap window
        person = finite & (presence >= PRESENCE_THRESHOLD)
        return np.where(person[:, None, None], np.nan_to_num(result), 0).astype(np.float32)


def _refine(xy: NDArray[np.float32], heatmap: NDArray[np.float32],
            channels: NDArray[np.int64]) -> NDArray[np.float32]:
    """mediapipe's RefineLandmarksFromHeatmapCalculator, vectorised: (n, k, 2) landmarks in
    [0, 1] model input coordinates, the (n, H, W, C) heatmap logits and the k heatmap channels
    of the landmarks -> refined (n, k, 2)."""
    n, height, width, _ = heatmap.shape
    half = (HEATMAP_KERNEL - 1) // 2
    with np.errstate(invalid="ignore"):
        col = np.trunc(np.nan_to_num(xy[..., 0]) * width)  # C++ int(): towards zero
        row = np.trunc(np.nan_to_num(xy[..., 1]) * height)
    inside = (col >= 0) & (col < width) & (row >= 0) & (row < height)
    col = np.where(inside, col, 0).astype(np.int64)
    row = np.where(inside, row, 0).astype(np.int64)
    offsets = np.arange(-half, half + 1)
    rows = row[..., None, None] + offsets[:, None]  # (n, k, K, 1)
    cols = col[..., None, None] + offsets[None, :]  # (n, k, 1, K)
    logits = heatmap[np.arange(n)[:, None, None, None], np.clip(rows, 0, height - 1),
                     np.clip(cols, 0, width - 1), channels[None, :, None, None]]
    # Weight 0 off the map: the window shrinks at the edges as in mediapipe.
    on_map = (rows >= 0) & (rows < height) & (cols >= 0) & (cols < width)
    weight = np.where(on_map, _sigmoid(logits), 0)  # (n, k, K, K)
    total = weight.sum(axis=(2, 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        x = (weight * cols).sum(axis=(2, 3)) / total / width
        y = (weight * rows).sum(axis=(2, 3)) / total / height
    use = inside & ~(weight.max(axis=(2, 3)) < HEATMAP_MIN_CONFIDENCE) & ~(total <= 0)
    return np.where(use[..., None], np.stack([x, y], axis=-1), xy).astype(np.float32)

"""Pose backends: fill a dataset's ``keypoints.npy`` (COCO-17, x and y in [0, 1] crop
coordinates, a score; row-aligned with ``crops.npy``; DESIGN §7).

- ``oracle``: the synthetic world's true 2-D joints (``pedbench_joints.parquet`` of the
  dataroot), mapped into each crop exactly as the crop was cut; the visibility is the score.
  Needs the dataroot the dataset was built from; reads no image.
- ``blazepose``: MediaPipe's BlazePose landmark model run offline on each crop (optional
  extra ``pedbench[pose]``), mapped from BlazePose-33 to COCO-17.

A backend never returns NaN: a crop where no person is found gets zero scores.
"""

from __future__ import annotations

from benchmark.errors import DatasetError

#: Every backend name, in the order ``pedbench keypoints --help`` lists them.
BACKENDS = ("oracle", "blazepose")
#: COCO-17 keypoints per crop.
NUM_KEYPOINTS = 17


class PoseError(DatasetError):
    """A pose backend is unknown, unavailable, or cannot run on this dataset."""


def check_backend(name: str) -> str:
    """``name`` if it is a known backend, else one :class:`PoseError` listing them."""
    if name not in BACKENDS:
        raise PoseError(f"unknown pose backend {name!r}; available: {', '.join(BACKENDS)}")
    return name

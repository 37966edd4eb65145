"""The rendered body shows which way it faces: the face sits on the side of the nose and
the shoes point forward, so a crop carries what the oracle's nose keypoint says."""

from __future__ import annotations

import numpy as np
import pytest

from benchmark.data.synthetic.body import BodyState, world_body
from benchmark.data.synthetic.pedestrians import Look
from benchmark.data.synthetic.render import (
    SHOE,
    Figure,
    draw_figure,
    figures_in_view,
    toe_pixels,
)
from benchmark.data.synthetic.rig import camera_rig, image_view

WIDTH, HEIGHT = 640, 360
LOOK = Look(shirt=(200, 40, 40), trousers=(40, 120, 40), skin=(120, 170, 230),
            hair=(20, 20, 20), long_sleeves=True)


def _render(heading: float) -> tuple[np.ndarray, np.ndarray]:
    """A standing 1.75 m pedestrian 12 m ahead of CAM_FRONT, seen in profile; the image on a
    grey background and the 17 joint pixels."""
    one = np.ones(1)
    state = BodyState(xy=np.array([[12.0, 0.0]]), heading=heading * one, height=1.75 * one,
                      phase=0.0 * one, amplitude=0.0 * one, lean=0.0 * one, lift=0.0 * one,
                      shift=0.0 * one, sway=0.0 * one)
    joints, toes = world_body(state)
    camera = camera_rig(WIDTH, HEIGHT)[0]
    view = image_view(camera, np.zeros(2), 0.0)
    camera_joints = view.to_camera(joints)
    [(_, pixels, inside)] = figures_in_view(view, camera_joints, WIDTH, HEIGHT, 70.0)
    assert inside.all()
    image = np.full((HEIGHT, WIDTH, 3), 128, np.uint8)
    draw_figure(image, Figure(camera_joints[0], pixels, 1.75, LOOK, toe_pixels(view, toes[0])),
                camera.focal_px, camera.translation[2])
    return image, pixels


def _mean_x(image: np.ndarray, colour: tuple, rows: slice) -> float:
    part = image[rows]
    mask = np.abs(part.astype(int) - np.array(colour)).sum(-1) < 30
    assert mask.sum() > 3, f"no pixels of colour {colour}"
    return float(np.nonzero(mask)[1].mean())


@pytest.mark.parametrize(("heading", "side"), [(np.pi / 2, -1.0), (-np.pi / 2, 1.0)])
def test_face_and_shoes_point_where_the_body_faces(heading: float, side: float) -> None:
    """Facing world +y from CAM_FRONT is facing image-left (side −1), and −y image-right."""
    image, pixels = _render(heading)
    nose_side = np.sign(pixels[0, 0] - pixels[[3, 4], 0].mean())
    assert nose_side == side
    head_rows = slice(int(pixels[:5, 1].min()) - 8, int(pixels[:5, 1].max()) + 8)
    head_x = pixels[[1, 2, 3, 4], 0].mean()
    # The head is ~7 px across here; a face centred on the head would give 0.
    assert (_mean_x(image, LOOK.skin, head_rows) - head_x) * side > 2.0
    foot_rows = slice(int(pixels[[15, 16], 1].min()) - 6, int(pixels[[15, 16], 1].max()) + 6)
    ankle_x = pixels[[15, 16], 0].mean()
    assert (_mean_x(image, SHOE, foot_rows) - ankle_x) * side > 2.0  # round shoes: 0

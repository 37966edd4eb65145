"""Drawing one camera image: sky and ground, the street's scenery as projected quads, and
the pedestrians as perspective-sized limbs, far to near. Cheap on purpose: a scene has about
1,400 images and the embedded default must be generated in a couple of minutes."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from benchmark.data.synthetic.pedestrians import Look
from benchmark.data.synthetic.rig import View
from benchmark.data.synthetic.street import Scenery
from benchmark.protocol import NDArrayF64

Image = NDArray[np.uint8]

NEAR_M = 0.3  # near clipping plane
SCENERY_RANGE_M = 140.0
_SUBPIXEL_BITS = 2
_SCALE = 1 << _SUBPIXEL_BITS

# Limbs as (from joint, to joint, thickness in heights, which colour).
_LEG = ((11, 13, 0.075, "trousers"), (13, 15, 0.058, "trousers"))
_LEFT_LEG = _LEG
_RIGHT_LEG = tuple((a + 1, b + 1, t, c) for a, b, t, c in _LEG)
_LEFT_ARM = ((5, 7, 0.05, "shirt"), (7, 9, 0.04, "forearm"))
_RIGHT_ARM = tuple((a + 1, b + 1, t, c) for a, b, t, c in _LEFT_ARM)
HEAD_RADIUS = 0.065  # of height
SHOE = (30, 30, 35)
SHOE_WIDTH = 0.05  # of height
FACE_RADIUS = 0.8  # of the head's radius
SHADOW = (40, 40, 40)


def background(width: int, height: int, horizon_row: float, tint: NDArrayF64) -> Image:
    """(H, W, 3) BGR sky gradient above ``horizon_row`` and ground below, scaled by ``tint``."""
    rows = np.arange(height, dtype=np.float64)[:, None]
    up = np.clip((horizon_row - rows) / max(horizon_row, 1.0), 0.0, 1.0)
    sky = (1 - up) * np.array([235.0, 225.0, 210.0]) + up * np.array([200.0, 150.0, 90.0])
    ground = np.array([95.0, 110.0, 105.0])
    column = np.where(rows < horizon_row, sky, ground) * tint
    image = np.broadcast_to(column[:, None, :], (height, width, 3))
    return np.clip(image, 0, 255).astype(np.uint8)


def _clip_near(points: NDArrayF64) -> NDArrayF64:
    """(n, 3) camera-frame polygon -> its part with z >= NEAR_M (Sutherland-Hodgman)."""
    out = []
    for i in range(len(points)):
        a, b = points[i], points[(i + 1) % len(points)]
        a_in, b_in = a[2] >= NEAR_M, b[2] >= NEAR_M
        if a_in:
            out.append(a)
        if a_in != b_in:
            s = (NEAR_M - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.asarray(out)


def _fixed(pixels: NDArrayF64) -> NDArray[np.int32]:
    return np.round(pixels * _SCALE).astype(np.int32)


def draw_scenery(image: Image, view: View, scenery: Scenery, tint: NDArrayF64) -> None:
    """Fill the scenery quads within range: ground in order, then uprights far to near."""
    h, w = image.shape[:2]
    distance = np.hypot(*(scenery.centres[:, :2] - view.origin[:2]).T)
    ground = np.flatnonzero((scenery.layer == 0) & (distance < SCENERY_RANGE_M))
    upright = np.flatnonzero((scenery.layer == 1) & (distance < SCENERY_RANGE_M))
    upright = upright[np.argsort(-distance[upright], kind="stable")]
    order = np.concatenate([ground, upright])
    cam = view.to_camera(scenery.quads[order])
    front = cam[..., 2] >= NEAR_M
    whole = front.all(axis=1)
    pixels = view.project(np.where(front[..., None], cam, [0.0, 0.0, 1.0]))
    lo, hi = pixels.min(axis=1), pixels.max(axis=1)
    on_screen = (hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] < w) & (lo[:, 1] < h)
    fixed = _fixed(pixels)
    colors = np.clip(scenery.colors[order] * tint, 0, 255).astype(np.uint8).tolist()
    for k in np.flatnonzero((whole & on_screen) | (front.any(axis=1) & ~whole)):
        if whole[k]:
            polygon = fixed[k]
        else:
            # Points just past the near plane project far off-screen; keep them in range.
            clipped = np.clip(view.project(_clip_near(cam[k])), -4 * w - 1e4, 4 * w + 1e4)
            polygon = _fixed(clipped)
        cv2.fillConvexPoly(image, polygon, color=colors[k], lineType=cv2.LINE_8,
                           shift=_SUBPIXEL_BITS)


@dataclass(frozen=True)
class Figure:
    """One pedestrian to draw: ``joints`` (17, 3) camera frame, metres; ``pixels`` (17, 2);
    ``toes`` (2, 3) pixel x, y and camera depth (m) of the left and right toe (see
    :func:`benchmark.data.synthetic.body.world_body`)."""

    joints: NDArrayF64
    pixels: NDArrayF64
    height: float
    look: Look
    toes: NDArrayF64


def _colour(look: Look, part: str) -> tuple[int, int, int]:
    if part == "forearm":
        return look.shirt if look.long_sleeves else look.skin
    return getattr(look, part)


def _px(length_m: float, f: float, depth: float) -> int:
    """A length at ``depth`` in whole pixels, at least one."""
    return max(1, int(round(length_m * f / depth)))


def _limbs(image: Image, fig: Figure, points: list, f: float, limbs: tuple) -> None:
    z = fig.joints[:, 2]
    for a, b, thickness, part in limbs:
        if z[a] < NEAR_M or z[b] < NEAR_M:
            continue
        width = _px(thickness * fig.height, f, 0.5 * (z[a] + z[b]))
        cv2.line(image, points[a], points[b], _colour(fig.look, part), width, cv2.LINE_AA,
                 _SUBPIXEL_BITS)


def _disc(image: Image, centre: tuple[int, int], radius_px: float, colour: tuple) -> None:
    cv2.circle(image, centre, max(1, int(round(radius_px * _SCALE))), colour, -1, cv2.LINE_AA,
               _SUBPIXEL_BITS)


def _torso(image: Image, fig: Figure, f: float) -> None:
    z = fig.joints[:, 2]
    if (z[[5, 6, 11, 12]] < NEAR_M).any():
        return
    # A thick spine line keeps the torso solid when seen from the side.
    spine = _fixed(np.stack([fig.pixels[[5, 6]].mean(axis=0), fig.pixels[[11, 12]].mean(axis=0)]))
    cv2.line(image, tuple(spine[0].tolist()), tuple(spine[1].tolist()), fig.look.shirt,
             _px(0.2 * fig.height, f, z[[5, 6, 11, 12]].mean()), cv2.LINE_AA, _SUBPIXEL_BITS)
    cv2.fillConvexPoly(image, _fixed(fig.pixels[[5, 6, 12, 11]]), fig.look.shirt, cv2.LINE_AA,
                       _SUBPIXEL_BITS)


def _head_centre(fig: Figure) -> tuple[int, int]:
    return tuple(_fixed(fig.pixels[[1, 2, 3, 4]].mean(axis=0)).tolist())


def _head_radius_px(fig: Figure, f: float) -> float:
    return HEAD_RADIUS * fig.height * f / fig.joints[[1, 2, 3, 4], 2].mean()


def _neck(image: Image, fig: Figure, f: float) -> None:
    if (fig.joints[[1, 2, 3, 4, 5, 6], 2] < NEAR_M).any():
        return
    neck = tuple(_fixed(fig.pixels[[5, 6]].mean(axis=0)).tolist())
    width = max(1, int(round(0.4 * _head_radius_px(fig, f))))
    cv2.line(image, neck, _head_centre(fig), fig.look.skin, width, cv2.LINE_AA, _SUBPIXEL_BITS)


def _head(image: Image, fig: Figure, f: float) -> None:
    """The back of the head is all hair. Otherwise the face, a skin disc, sits under a hair
    cap and is centred on the nose: seen frontally it fills the head, in profile it is
    pushed towards the side the person faces, so the image shows where they look."""
    j = fig.joints
    if (j[[0, 1, 2, 3, 4], 2] < NEAR_M).any():
        return
    centre, radius = _head_centre(fig), _head_radius_px(fig, f)
    _disc(image, centre, radius, fig.look.hair)
    if j[0, 2] > j[[3, 4], 2].mean():
        return
    face = tuple(_fixed(fig.pixels[0]).tolist())
    _disc(image, face, FACE_RADIUS * radius, fig.look.skin)
    axes = (max(1, int(round(radius * _SCALE))),) * 2
    cv2.ellipse(image, centre, axes, 0, 180, 360, fig.look.hair, -1, cv2.LINE_AA, _SUBPIXEL_BITS)


def _feet(image: Image, fig: Figure, points: list, f: float) -> None:
    """Each foot a shoe from the ankle to the toe: in profile it points the way the body
    faces."""
    toes = _fixed(fig.toes[:, :2]).tolist()
    for ankle, toe in ((15, toes[0]), (16, toes[1])):
        z = fig.joints[ankle, 2]
        if z < NEAR_M:
            continue
        width = _px(SHOE_WIDTH * fig.height, f, z)
        if fig.toes[ankle - 15, 2] >= NEAR_M:
            cv2.line(image, points[ankle], tuple(toe), SHOE, width, cv2.LINE_AA, _SUBPIXEL_BITS)
        _disc(image, points[ankle], 0.5 * SHOE_WIDTH * fig.height * f / z, SHOE)


def _shadow(image: Image, fig: Figure, f: float, camera_height_m: float) -> None:
    """A soft contact shadow: a flat ellipse on the ground between the feet, blended into a
    small region of interest only (a whole-image blend per figure would be slow)."""
    z = fig.joints[[15, 16], 2]
    if (z < NEAR_M).any():
        return
    depth = z.mean()
    cx, cy = fig.pixels[[15, 16]].mean(axis=0)
    across = 0.25 * fig.height * f / depth
    # A ground disc seen from camera height h at distance d is squashed by about h / d.
    along = max(1.0, across * min(1.0, camera_height_m / depth))
    h, w = image.shape[:2]
    x0, x1 = max(0, int(cx - across) - 1), min(w, int(cx + across) + 2)
    y0, y1 = max(0, int(cy - along) - 1), min(h, int(cy + along) + 2)
    if x0 >= x1 or y0 >= y1:
        return
    roi = image[y0:y1, x0:x1]
    overlay = roi.copy()
    centre = tuple(_fixed(np.array([cx - x0, cy - y0])).tolist())
    axes = (max(1, int(round(across * _SCALE))), max(1, int(round(along * _SCALE))))
    cv2.ellipse(overlay, centre, axes, 0, 0, 360, SHADOW, -1, cv2.LINE_AA, _SUBPIXEL_BITS)
    # In integers: OpenCV's float blend rounds differently on each SIMD path.
    blend = (overlay.astype(np.uint16) * 35 + roi.astype(np.uint16) * 65 + 50) // 100
    roi[:] = blend.astype(np.uint8)


def draw_figure(image: Image, fig: Figure, f: float, camera_height_m: float) -> None:
    """Draw one pedestrian, far limbs first; ``f`` is the focal length, pixels, and
    ``camera_height_m`` the camera's height above the ground."""
    points = [tuple(p) for p in _fixed(fig.pixels).tolist()]
    _shadow(image, fig, f, camera_height_m)
    left_far = fig.joints[5, 2] > fig.joints[6, 2]
    far_leg, near_leg = (_LEFT_LEG, _RIGHT_LEG) if left_far else (_RIGHT_LEG, _LEFT_LEG)
    far_arm, near_arm = (_LEFT_ARM, _RIGHT_ARM) if left_far else (_RIGHT_ARM, _LEFT_ARM)
    _limbs(image, fig, points, f, far_leg + far_arm)
    _neck(image, fig, f)
    _torso(image, fig, f)
    _head(image, fig, f)
    _limbs(image, fig, points, f, near_leg)
    _feet(image, fig, points, f)
    _limbs(image, fig, points, f, near_arm)


def toe_pixels(view: View, world_toes: NDArrayF64) -> NDArrayF64:
    """(2, 3) world toe points -> (2, 3) pixel x, y and camera depth (pixels (0, 0) behind
    the near plane)."""
    camera = view.to_camera(world_toes)
    pixels, _ = _project_in_front(view, camera)
    return np.concatenate([pixels, camera[:, 2:3]], axis=1)


def _project_in_front(view: View, camera_points: NDArrayF64
                      ) -> tuple[NDArrayF64, NDArray[np.bool_]]:
    """(..., 3) camera-frame points -> (..., 2) pixels, (0, 0) for points behind the near
    plane, and the in-front mask."""
    front = camera_points[..., 2] >= NEAR_M
    pixels = view.project(np.where(front[..., None], camera_points, [0.0, 0.0, 1.0]))
    pixels[~front] = 0.0
    return pixels, front


def figures_in_view(
    view: View, camera_joints: NDArrayF64, width: int, height: int, range_m: float
) -> list[tuple[int, NDArrayF64, NDArray[np.bool_]]]:
    """(P, 17, 3) camera-frame joints -> [(pedestrian, (17, 2) pixels, (17,) visible)] of the
    pedestrians within ``range_m`` with a joint inside the image, far to near. A joint is
    visible when in front of the camera and inside the image (occlusion is not modelled);
    joints behind the near plane get pixel (0, 0)."""
    distance = np.linalg.norm(camera_joints.mean(axis=1), axis=-1)
    pixels, front = _project_in_front(view, camera_joints)
    inside = (front & (pixels[..., 0] >= 0) & (pixels[..., 0] <= width - 1)
              & (pixels[..., 1] >= 0) & (pixels[..., 1] <= height - 1))
    shown = np.flatnonzero((distance <= range_m) & inside.any(axis=1))
    shown = shown[np.argsort(-distance[shown], kind="stable")]
    return [(int(p), pixels[p], inside[p]) for p in shown]

"""Quaternions, slerp, frames, projection and the devkit's 2D-box post-processing."""

from __future__ import annotations

import numpy as np
import pytest

from benchmark.data.nuscenes.geometry import (
    box_corners,
    global_to_camera,
    inside_fraction,
    project,
    quaternion_conjugate,
    quaternion_from_yaw,
    quaternion_multiply,
    quaternion_to_matrix,
    quaternion_yaw,
    slerp,
    visible_box,
)


def random_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_rotation_matrix_of_a_yaw() -> None:
    m = quaternion_to_matrix(quaternion_from_yaw(np.pi / 2))
    np.testing.assert_allclose(m @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)


def test_product_composes_rotations_and_conjugate_inverts() -> None:
    rng = np.random.default_rng(0)
    a, b = random_quaternions(rng, 50), random_quaternions(rng, 50)
    composed = quaternion_to_matrix(quaternion_multiply(a, b))
    np.testing.assert_allclose(composed, quaternion_to_matrix(a) @ quaternion_to_matrix(b),
                               atol=1e-12)
    identity = quaternion_multiply(a, quaternion_conjugate(a))
    np.testing.assert_allclose(np.abs(identity), np.tile([1.0, 0, 0, 0], (50, 1)), atol=1e-12)


def test_matrix_matches_pyquaternion() -> None:
    pyquaternion = pytest.importorskip("pyquaternion")
    for q in random_quaternions(np.random.default_rng(1), 20):
        np.testing.assert_allclose(quaternion_to_matrix(q),
                                   pyquaternion.Quaternion(q).rotation_matrix, atol=1e-12)


@pytest.mark.parametrize(("yaw0", "yaw1", "amount", "expected"), [
    pytest.param(0.1, 0.5, 0.5, 0.3, id="midpoint"),
    pytest.param(0.1, 0.5, 0.0, 0.1, id="start"),
    pytest.param(0.1, 0.5, 1.0, 0.5, id="end"),
    pytest.param(np.radians(170), np.radians(-170), 0.5, np.pi, id="across +pi"),
    pytest.param(np.radians(-175), np.radians(175), 0.25, np.radians(-177.5), id="across -pi"),
    pytest.param(0.2, 0.2 + 1e-5, 0.5, 0.2 + 5e-6, id="nearly equal"),
])
def test_slerp_follows_the_shorter_arc(yaw0, yaw1, amount, expected) -> None:
    q = slerp(quaternion_from_yaw(yaw0), quaternion_from_yaw(yaw1), amount)
    assert np.cos(quaternion_yaw(q) - expected) == pytest.approx(1.0, abs=1e-12)
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)


def test_slerp_treats_q_and_minus_q_alike() -> None:
    q0, q1 = quaternion_from_yaw(0.3), quaternion_from_yaw(1.1)
    a = quaternion_to_matrix(slerp(q0, q1, 0.3))
    b = quaternion_to_matrix(slerp(q0, -q1, 0.3))
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_slerp_matches_pyquaternion() -> None:
    pyquaternion = pytest.importorskip("pyquaternion")
    rng = np.random.default_rng(2)
    q0, q1 = random_quaternions(rng, 30), random_quaternions(rng, 30)
    amounts = rng.random(30)
    ours = slerp(q0, q1, amounts)
    for a, b, t, q in zip(q0, q1, amounts, ours, strict=True):
        ref = pyquaternion.Quaternion.slerp(pyquaternion.Quaternion(a), pyquaternion.Quaternion(b),
                                            t)
        np.testing.assert_allclose(quaternion_to_matrix(q), ref.rotation_matrix, atol=1e-9)


def test_box_corners_match_the_devkit_box() -> None:
    data_classes = pytest.importorskip("nuscenes.utils.data_classes")
    pyquaternion = pytest.importorskip("pyquaternion")
    rng = np.random.default_rng(3)
    for q in random_quaternions(rng, 10):
        centre, size = rng.normal(size=3) * 10, rng.uniform(0.3, 5, size=3)
        box = data_classes.Box(centre, size, pyquaternion.Quaternion(q))
        np.testing.assert_allclose(box_corners(centre, size, q), box.corners().T, atol=1e-12)


def test_box_corners_of_an_axis_aligned_box() -> None:
    corners = box_corners(np.zeros(3), np.array([2.0, 4.0, 6.0]), np.array([1.0, 0, 0, 0]))
    np.testing.assert_allclose(corners[0], [2.0, 1.0, 3.0])  # front, left, top (l/2, w/2, h/2)
    np.testing.assert_allclose(corners.min(axis=0), [-2.0, -1.0, -3.0])


def test_global_to_camera_then_project() -> None:
    # Ego at (10, 0) facing +y; camera at the ego origin looking along the ego's x axis.
    ego_t, ego_q = np.array([10.0, 0.0, 0.0]), quaternion_from_yaw(np.pi / 2)
    cam_q = np.array([0.5, -0.5, 0.5, -0.5])
    point = np.array([[10.0, 5.0, 1.0]])  # 5 m ahead of the ego, 1 m up
    cam = global_to_camera(point, ego_t, ego_q, np.zeros(3), cam_q)
    np.testing.assert_allclose(cam, [[0.0, -1.0, 5.0]], atol=1e-12)
    k = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    np.testing.assert_allclose(project(cam, k), [[50.0, 20.0]], atol=1e-12)


def test_inside_fraction() -> None:
    boxes = np.array([[10, 10, 20, 20], [-10, 0, 10, 10], [100, 0, 120, 10], [5, 5, 5, 9]],
                     dtype=float)
    np.testing.assert_allclose(inside_fraction(boxes, 50.0, 50.0), [1.0, 0.5, 0.0, 0.0])


def devkit_post_process():
    export = pytest.importorskip("nuscenes.scripts.export_2d_annotations_as_json")
    return export.post_process_coords


@pytest.mark.parametrize("seed", range(4))
def test_visible_box_equals_the_devkit_post_processing(seed: int) -> None:
    post_process_coords = devkit_post_process()
    rng = np.random.default_rng(seed)
    width, height = 320, 180
    for _ in range(200):
        centre = rng.uniform([-150, -100], [470, 280])
        points = centre + rng.normal(size=(8, 2)) * rng.uniform(5, 150)
        ours = visible_box(points, width, height)
        theirs = post_process_coords(points.tolist(), (width, height))
        if theirs is None:
            assert ours is None
        else:
            assert ours is not None
            np.testing.assert_allclose(ours, theirs, atol=1e-9)


def test_visible_box_clips_to_the_hull_not_the_bounding_box() -> None:
    # A diamond poking over the left edge: the hull inside the image is narrower in y than
    # the diamond's bounding box.
    diamond = np.array([[-25.0, 50.0], [-5.0, 30.0], [15.0, 50.0], [-5.0, 70.0]])
    np.testing.assert_allclose(visible_box(diamond, 100, 100), [0.0, 35.0, 15.0, 65.0])
    assert visible_box(diamond - [100.0, 0.0], 100, 100) is None

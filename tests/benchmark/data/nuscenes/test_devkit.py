"""Cross-checks against the official nuscenes-devkit (a test-time reference only).

On every camera image of the test dataroots and every pedestrian the devkit returns for it:

* pedbench's camera-frame 3D box corners and their pixels equal the devkit's
  (``NuScenes.get_sample_data`` and ``view_points``), given the same global box;
* pedbench's interpolated box equals the devkit's (``NuScenes.get_boxes``: linear centre and
  slerp between the sample before and the image's sample) at the devkit's time;
* pedbench's 2D box equals the devkit's 2D-box export (``post_process_coords``);

and every frame the builder writes carries exactly those boxes. The devkit does not
interpolate keyframe images to their own timestamp (it returns the sample's annotation,
taken up to tens of ms earlier or later), while DESIGN §5.2 asks for the image's own time;
for those frames the reference is the devkit's interpolation formula evaluated at the
image's timestamp with the devkit's own primitives (pyquaternion slerp, ``Box``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from benchmark.data.nuscenes import build
from benchmark.data.nuscenes.geometry import (
    box_corners,
    project_box_corners,
    quaternion_to_matrix,
    visible_box,
)
from benchmark.data.nuscenes.inputs import scene_inputs
from benchmark.data.nuscenes.tables import NuScenesTables
from tests.benchmark.data.nuscenes.test_tables_dataroot import VERSION, write_dataroot

devkit = pytest.importorskip("nuscenes.nuscenes")
geometry_utils = pytest.importorskip("nuscenes.utils.geometry_utils")
export = pytest.importorskip("nuscenes.scripts.export_2d_annotations_as_json")


def synthetic_dataroot(root: Path) -> Path:
    synthetic = pytest.importorskip("benchmark.data.synthetic")
    if not hasattr(synthetic, "generate"):
        pytest.skip("the synthetic generator is not available yet")
    config = synthetic.SynthConfig(scenes=2, scene_duration_s=8.0, image_width=320,
                                   image_height=180, pedestrians_per_scene=6)
    return synthetic.generate(root, config, workers=1, progress=False)


@pytest.fixture(scope="module", params=[
    "handmade", pytest.param("synthetic", marks=pytest.mark.integration)])
def dataroot(request, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    root = tmp_path_factory.mktemp(f"devkit-{request.param}")
    if request.param == "handmade":
        return write_dataroot(root), VERSION
    out = synthetic_dataroot(root / "dataroot")
    return Path(out), "v1.0-trainval"


@pytest.fixture(scope="module")
def nusc(dataroot):
    root, version = dataroot
    return devkit.NuScenes(version=version, dataroot=str(root), verbose=False)


def devkit_pedestrian_boxes(nusc, sd_token: str):
    """instance token -> (global box, camera-frame box) for the image's pedestrians."""
    global_boxes = {b.token: b for b in nusc.get_boxes(sd_token)}
    _, camera_boxes, _ = nusc.get_sample_data(sd_token,
                                              box_vis_level=geometry_utils.BoxVisibility.NONE)
    out = {}
    for cam_box in camera_boxes:
        ann = nusc.get("sample_annotation", cam_box.token)
        if ann["category_name"].startswith("human.pedestrian."):
            out[ann["instance_token"]] = (global_boxes[cam_box.token], cam_box)
    return out


def devkit_2d(cam_box, intrinsic, width, height):
    """The devkit's projected corners and its exported 2D box (None when off the image)."""
    corners = cam_box.corners()
    pixels = geometry_utils.view_points(corners, intrinsic, normalize=True)[:2].T
    in_front = corners[2] > 0
    coords = geometry_utils.view_points(corners[:, in_front], intrinsic, True).T[:, :2]
    return pixels, export.post_process_coords(coords.tolist(), (width, height))


def test_projection_and_2d_boxes_equal_the_devkits(dataroot, nusc) -> None:
    root, version = dataroot
    tables = NuScenesTables.load(root, version)
    checked = 0
    for scene in scene_inputs(tables, tables.scenes["token"].tolist()):
        for stream in scene.cameras:
            for i, sd_token in enumerate(stream.tokens):
                boxes = devkit_pedestrian_boxes(nusc, sd_token)
                for global_box, cam_box in boxes.values():
                    corners = box_corners(global_box.center, global_box.wlh,
                                          global_box.orientation.elements)
                    camera, pixels = project_box_corners(
                        corners, stream.ego_translation[i], stream.ego_rotation[i],
                        stream.camera_translation[i], stream.camera_rotation[i],
                        stream.intrinsics[i])
                    np.testing.assert_allclose(camera, cam_box.corners().T, atol=1e-9)
                    if not (camera[:, 2] > 0.1).all():
                        continue
                    width, height = int(stream.widths[i]), int(stream.heights[i])
                    their_pixels, their_2d = devkit_2d(cam_box, stream.intrinsics[i], width,
                                                       height)
                    np.testing.assert_allclose(pixels, their_pixels, atol=1e-6)
                    ours = visible_box(pixels, width, height)
                    assert (ours is None) == (their_2d is None)
                    if ours is not None:
                        np.testing.assert_allclose(ours, their_2d, atol=1e-6)
                        checked += 1
    assert checked > 50


def test_interpolated_boxes_equal_the_devkits(dataroot, nusc) -> None:
    root, version = dataroot
    tables = NuScenesTables.load(root, version)
    checked = 0
    for scene in scene_inputs(tables, tables.scenes["token"].tolist()):
        peds = scene.pedestrians
        index = {token: i for i, token in enumerate(peds.tokens)}
        for stream in scene.cameras:
            for sd_token in stream.tokens:
                when = devkit_time(nusc, sd_token)
                for inst, (global_box, _) in devkit_pedestrian_boxes(nusc, sd_token).items():
                    keys = peds.keys.instance(index[inst])
                    t = int(np.clip(when, keys.times_us[0], keys.times_us[-1]))
                    ours = keys.interpolate(np.array([t]))
                    np.testing.assert_allclose(ours.centres[0], global_box.center, atol=1e-9)
                    np.testing.assert_allclose(quaternion_to_matrix(ours.rotations[0]),
                                               global_box.orientation.rotation_matrix, atol=1e-9)
                    checked += 1
    assert checked > 100


def devkit_time(nusc, sd_token: str) -> int:
    """The time the devkit's get_boxes evaluates a box at, microseconds."""
    sd = nusc.get("sample_data", sd_token)
    sample = nusc.get("sample", sd["sample_token"])
    if sd["is_key_frame"] or not sample["prev"]:
        return sample["timestamp"]
    prev = nusc.get("sample", sample["prev"])
    return int(max(prev["timestamp"], min(sample["timestamp"], sd["timestamp"])))


def devkit_box_at(nusc, instance_token: str, t_us: int):
    """The devkit's interpolation (``get_boxes``: np.interp of the centre, Quaternion.slerp,
    the later annotation's size) between the instance's annotations around ``t_us``, for
    times the devkit itself never evaluates (a keyframe image's own timestamp)."""
    data_classes = pytest.importorskip("nuscenes.utils.data_classes")
    pyquaternion = pytest.importorskip("pyquaternion")
    token = nusc.get("instance", instance_token)["first_annotation_token"]
    anns = []
    while token:
        anns.append(nusc.get("sample_annotation", token))
        token = anns[-1]["next"]
    times = [nusc.get("sample", a["sample_token"])["timestamp"] for a in anns]
    t = min(max(t_us, times[0]), times[-1])
    j = max(0, min(int(np.searchsorted(times, t, side="right")) - 1, len(anns) - 2))
    a, b = anns[j], anns[j + 1]
    amount = (t - times[j]) / (times[j + 1] - times[j])
    centre = [np.interp(t, [times[j], times[j + 1]], [ca, cb])
              for ca, cb in zip(a["translation"], b["translation"], strict=True)]
    rotation = pyquaternion.Quaternion.slerp(pyquaternion.Quaternion(a["rotation"]),
                                             pyquaternion.Quaternion(b["rotation"]), amount)
    size = a["size"] if amount <= 0.5 else b["size"]
    return data_classes.Box(centre, size, rotation)


def to_camera_like_the_devkit(nusc, box, sd):
    pyquaternion = pytest.importorskip("pyquaternion")
    pose = nusc.get("ego_pose", sd["ego_pose_token"])
    calib = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    box.translate(-np.array(pose["translation"]))
    box.rotate(pyquaternion.Quaternion(pose["rotation"]).inverse)
    box.translate(-np.array(calib["translation"]))
    box.rotate(pyquaternion.Quaternion(calib["rotation"]).inverse)
    return box


def test_built_frames_carry_the_devkits_boxes(dataroot, nusc, tmp_path: Path) -> None:
    root, version = dataroot
    dataset = build(root, version, tmp_path / "ds", progress=False)
    frames = dataset.table("frames")
    from_devkit = reconstructed = 0
    for row in frames.itertuples():
        sd = nusc.get("sample_data", row.sample_data_token)
        intrinsic = np.array(nusc.get("calibrated_sensor",
                                      sd["calibrated_sensor_token"])["camera_intrinsic"])
        if devkit_time(nusc, row.sample_data_token) == row.image_timestamp_us:
            _, cam_box = devkit_pedestrian_boxes(nusc, row.sample_data_token)[row.instance_token]
            from_devkit += 1
        else:
            box = devkit_box_at(nusc, row.instance_token, row.image_timestamp_us)
            cam_box = to_camera_like_the_devkit(nusc, box, sd)
            reconstructed += 1
        pixels, their_2d = devkit_2d(cam_box, intrinsic, sd["width"], sd["height"])
        their_box = np.concatenate([pixels.min(axis=0), pixels.max(axis=0)])
        ours = np.array([row.box_x0, row.box_y0, row.box_x1, row.box_y1])
        ours_2d = np.array([row.visible_x0, row.visible_y0, row.visible_x1, row.visible_y1])
        np.testing.assert_allclose(ours, their_box, atol=1e-6)
        np.testing.assert_allclose(ours_2d, their_2d, atol=1e-6)
    assert from_devkit > 50 and reconstructed > 0


def test_views_are_the_devkits_camera_and_the_crop_centre_ray(dataroot, nusc,
                                                             tmp_path: Path) -> None:
    """views.npy row of every crop: the camera's global x, y from the devkit's ego pose and
    calibration of that image, and the bearing of the ray through the crop centre, which
    points at the pedestrian (the box centre) within the box's angular size."""
    pyquaternion = pytest.importorskip("pyquaternion")
    from benchmark.data.nuscenes.crops import crop_windows

    root, version = dataroot
    dataset = build(root, version, tmp_path / "ds", progress=False)
    frames = dataset.table("frames")
    frames = frames[frames["crop_index"] >= 0]
    views = dataset.views
    assert views.shape == (len(dataset.crops), 3)
    boxes = frames[["box_x0", "box_y0", "box_x1", "box_y1"]].to_numpy()
    windows = crop_windows(boxes)
    for row, window in zip(frames.itertuples(), windows, strict=True):
        sd = nusc.get("sample_data", row.sample_data_token)
        pose = nusc.get("ego_pose", sd["ego_pose_token"])
        calib = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        ego, cam = pyquaternion.Quaternion(pose["rotation"]), \
            pyquaternion.Quaternion(calib["rotation"])
        position = ego.rotate(calib["translation"]) + np.array(pose["translation"])
        u, v = window[:2] + (window[2] - 1) / 2
        ray_camera = np.linalg.solve(np.array(calib["camera_intrinsic"]), [u, v, 1.0])
        ray = ego.rotate(cam.rotate(ray_camera))
        ours = views[row.crop_index]
        np.testing.assert_allclose(ours[:2], position[:2], atol=1e-9)
        np.testing.assert_allclose(ours[2], np.arctan2(ray[1], ray[0]), atol=1e-9)
        to_pedestrian = np.arctan2(row.y - position[1], row.x - position[0])
        off = abs((ours[2] - to_pedestrian + np.pi) % (2 * np.pi) - np.pi)
        assert off < 0.2

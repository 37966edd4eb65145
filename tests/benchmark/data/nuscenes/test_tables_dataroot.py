"""A small hand-written nuScenes-format dataroot for the reader and builder tests, and checks
that it is a valid one (the devkit loads it; pedbench's reader joins it as the devkit does).

The world: an ego vehicle driving along a gentle curve, two cameras (CAM_FRONT and
CAM_FRONT_LEFT, nuScenes placement, intrinsics scaled to a small image) with their own
trigger offsets and timestamp jitter, keyframes every ~0.5 s with jitter, pedestrians moving
linearly at constant yaw in front of the car (drawn into the images as solid boxes of their
own colour), one parked car, and a lidar whose records must be ignored.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pytest

from benchmark.data.nuscenes.geometry import (
    box_corners,
    project_box_corners,
    quaternion_from_yaw,
    quaternion_multiply,
)
from benchmark.data.nuscenes.tables import NuScenesTables

VERSION = "v1.0-trainval"
SCALE = 0.2  # of nuScenes' 1600 x 900
WIDTH, HEIGHT = int(1600 * SCALE), int(900 * SCALE)
RIG = {  # channel: (position, yaw degrees, focal, (cx, cy)) at 1600 x 900
    "CAM_FRONT": ((1.70, 0.02, 1.51), 0.0, 1266.0, (816.0, 492.0)),
    "CAM_FRONT_LEFT": ((1.52, 0.49, 1.51), 55.0, 1273.0, (827.0, 480.0)),
}
PED_SIZE = (0.6, 0.7, 1.75)


@dataclass
class Walker:
    """A pedestrian (or other object) moving linearly from ``start`` at ``velocity``."""

    start: tuple[float, float]  # ego-start-relative x, y at the scene start, metres
    velocity: tuple[float, float]
    yaw: float = 0.0
    category: str = "human.pedestrian.adult"
    size: tuple[float, float, float] = PED_SIZE
    colour: tuple[int, int, int] = (0, 0, 255)
    first_key: int = 0
    last_key: int | None = None
    accel: tuple[float, float] = (0.0, 0.0)  # from ``accel_from_s`` on, m/s^2
    accel_from_s: float = 0.0


@dataclass
class SceneSpec:
    name: str
    duration_s: float = 6.0
    walkers: list[Walker] = field(default_factory=list)


def token(*parts: object) -> str:
    return hashlib.md5("/".join(map(str, parts)).encode()).hexdigest()


def camera_rotation(yaw_deg: float) -> np.ndarray:
    """[w, x, y, z] of a level camera (z forward, x right, y down) yawed in the ego frame."""
    base = np.array([0.5, -0.5, 0.5, -0.5])  # ego x forward -> camera z
    return quaternion_multiply(quaternion_from_yaw(np.radians(yaw_deg)), base)


def intrinsic(channel: str) -> np.ndarray:
    _, _, focal, (cx, cy) = RIG[channel]
    return np.array([[focal * SCALE, 0.0, cx * SCALE], [0.0, focal * SCALE, cy * SCALE],
                     [0.0, 0.0, 1.0]])


def ego_pose(t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Ego translation and rotation at ``t_s`` seconds after the scene start."""
    yaw = 0.1 + 0.02 * t_s
    x = 100.0 + 5.0 * t_s
    y = 50.0 + 0.5 * t_s + 0.05 * t_s**2
    return np.array([x, y, 0.0]), quaternion_from_yaw(yaw)


def walker_box(w: Walker, t_s: float):
    late = 0.5 * max(t_s - w.accel_from_s, 0.0) ** 2
    centre = np.array([100.0 + w.start[0] + w.velocity[0] * t_s + w.accel[0] * late,
                       50.0 + w.start[1] + w.velocity[1] * t_s + w.accel[1] * late,
                       w.size[2] / 2])
    return centre, np.array(w.size), quaternion_from_yaw(w.yaw)


DEFAULT_SCENES = (
    SceneSpec("scene-0001", walkers=[
        Walker((14.0, 1.0), (1.2, 0.3), yaw=0.25, colour=(0, 0, 255)),
        Walker((20.0, -2.0), (0.0, 0.0), yaw=2.0, colour=(0, 255, 0)),
        Walker((12.0, 8.0), (0.6, -0.8), yaw=-0.9, colour=(255, 0, 0)),
        Walker((25.0, 4.0), (-1.0, 0.2), yaw=3.0, colour=(0, 255, 255), first_key=2),
        Walker((18.0, 3.0), (0.0, 0.0), category="vehicle.car", size=(1.9, 4.5, 1.6),
               colour=(128, 128, 128)),
    ]),
    SceneSpec("scene-0003", walkers=[
        Walker((16.0, 0.5), (0.9, -0.4), yaw=-0.4, colour=(255, 0, 255)),
        Walker((22.0, 5.0), (0.3, 0.3), yaw=0.8, colour=(255, 255, 0)),
        # Starts walking from standstill: constant velocity fails on it.
        Walker((13.0, -1.5), (0.0, 0.0), yaw=1.5, colour=(0, 128, 255), accel=(0.6, 1.2),
               accel_from_s=2.2),
    ]),
)


def write_dataroot(root: Path, scenes=DEFAULT_SCENES, *, seed: int = 0,
                   camera_hz: float = 12.0) -> Path:
    """Write the dataroot (tables and JPEG images) under ``root`` and return it."""
    rng = np.random.default_rng(seed)
    t = _Tables()
    t.add("log", token="log", logfile="testlog", vehicle="v", date_captured="2020-01-01",
          location="testville")
    t.add("map", token="map", log_tokens=["log"], category="semantic_prior",
          filename="maps/map.png")
    (root / "maps").mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(root / "maps" / "map.png"), np.zeros((4, 4), np.uint8))
    t.add("visibility", token="4", level="v80-100", description="")
    t.add("attribute", token="attr", name="pedestrian.moving", description="")
    categories = sorted({w.category for s in scenes for w in s.walkers})
    for i, cat in enumerate(categories):
        t.add("category", token=token("cat", cat), name=cat, description="", index=i)
    for channel, (pos, yaw, _, _) in RIG.items():
        t.add("sensor", token=token("sensor", channel), channel=channel, modality="camera")
        t.add("calibrated_sensor", token=token("calib", channel),
              sensor_token=token("sensor", channel), translation=list(pos),
              rotation=camera_rotation(yaw).tolist(),
              camera_intrinsic=intrinsic(channel).tolist())
    t.add("sensor", token=token("sensor", "LIDAR_TOP"), channel="LIDAR_TOP", modality="lidar")
    t.add("calibrated_sensor", token=token("calib", "LIDAR_TOP"),
          sensor_token=token("sensor", "LIDAR_TOP"), translation=[0.9, 0, 1.8],
          rotation=[1.0, 0, 0, 0], camera_intrinsic=[])
    for n, spec in enumerate(scenes):
        _write_scene(root, t, spec, 1_600_000_000_000_000 + n * 100_000_000, rng, camera_hz)
    t.write(root / VERSION)
    return root


def _write_scene(root, t, spec: SceneSpec, start_us: int, rng, camera_hz: float) -> None:
    n_keys = int(spec.duration_s * 2)
    key_us = start_us + 500_000 * np.arange(n_keys) + rng.integers(-20_000, 20_000, n_keys)
    key_us[0] = start_us
    samples = [token(spec.name, "sample", k) for k in range(n_keys)]
    for k, s in enumerate(samples):
        t.add("sample", token=s, timestamp=int(key_us[k]), scene_token=token(spec.name),
              prev=samples[k - 1] if k else "", next=samples[k + 1] if k + 1 < n_keys else "")
    t.add("scene", token=token(spec.name), log_token="log", nbr_samples=n_keys,
          first_sample_token=samples[0], last_sample_token=samples[-1], name=spec.name,
          description="")
    _write_annotations(t, spec, key_us, samples)
    for c, channel in enumerate(RIG):
        _write_camera(root, t, spec, channel, start_us + 7_000 * c, key_us, samples, rng,
                      camera_hz)
    lidar = [token(spec.name, "lidar", k) for k in range(n_keys)]
    for k, tok in enumerate(lidar):
        t.add("ego_pose", token=tok, timestamp=int(key_us[k]), translation=[0, 0, 0],
              rotation=[1.0, 0, 0, 0])
        t.add("sample_data", token=tok, sample_token=samples[k], ego_pose_token=tok,
              calibrated_sensor_token=token("calib", "LIDAR_TOP"), timestamp=int(key_us[k]),
              fileformat="pcd", is_key_frame=True, height=0, width=0,
              filename=f"samples/LIDAR_TOP/{tok}.pcd.bin", prev=lidar[k - 1] if k else "",
              next=lidar[k + 1] if k + 1 < n_keys else "")


def _write_annotations(t, spec: SceneSpec, key_us, samples) -> None:
    start = key_us[0]
    for i, w in enumerate(spec.walkers):
        inst = token(spec.name, "instance", i)
        last = len(samples) - 1 if w.last_key is None else w.last_key
        keys = list(range(w.first_key, last + 1))
        anns = [token(inst, k) for k in keys]
        t.add("instance", token=inst, category_token=token("cat", w.category),
              nbr_annotations=len(keys), first_annotation_token=anns[0],
              last_annotation_token=anns[-1])
        for j, k in enumerate(keys):
            centre, size, rot = walker_box(w, (key_us[k] - start) / 1e6)
            t.add("sample_annotation", token=anns[j], sample_token=samples[k],
                  instance_token=inst, visibility_token="4", attribute_tokens=["attr"],
                  translation=centre.tolist(), size=size.tolist(), rotation=rot.tolist(),
                  prev=anns[j - 1] if j else "", next=anns[j + 1] if j + 1 < len(anns) else "",
                  num_lidar_pts=5, num_radar_pts=0)


def _write_camera(root, t, spec, channel, first_us, key_us, samples, rng, camera_hz) -> None:
    period = 1e6 / camera_hz
    count = int((key_us[-1] - first_us) / period) + 1
    times = (first_us + period * np.arange(count) + rng.integers(-3000, 3000, count)).astype(
        np.int64)
    times[0] = first_us
    key_image = {int(np.argmin(np.abs(times - kt))): k for k, kt in enumerate(key_us)}
    tokens = [token(spec.name, channel, j) for j in range(count)]
    for j, ts in enumerate(times):
        is_key = j in key_image
        # Sweeps belong to the following sample, as in nuScenes (the devkit relies on it).
        k = key_image[j] if is_key else min(int(np.searchsorted(key_us, ts)), len(key_us) - 1)
        folder = "samples" if is_key else "sweeps"
        filename = f"{folder}/{channel}/testlog__{channel}__{ts}.jpg"
        translation, rotation = _ego_at(ts, key_us[0])
        t.add("ego_pose", token=tokens[j], timestamp=int(ts), translation=translation.tolist(),
              rotation=rotation.tolist())
        t.add("sample_data", token=tokens[j], sample_token=samples[k], ego_pose_token=tokens[j],
              calibrated_sensor_token=token("calib", channel), timestamp=int(ts),
              fileformat="jpg", is_key_frame=is_key, height=HEIGHT, width=WIDTH,
              filename=filename, prev=tokens[j - 1] if j else "",
              next=tokens[j + 1] if j + 1 < count else "")
        _draw(root / filename, spec, channel, (ts - key_us[0]) / 1e6, translation, rotation)


def _ego_at(ts, start_us):
    return ego_pose((ts - start_us) / 1e6)


def _draw(path: Path, spec: SceneSpec, channel: str, t_s: float, ego_t, ego_q) -> None:
    y, x = np.mgrid[0:HEIGHT, 0:WIDTH]
    image = np.stack([(x * 255 // WIDTH), (y * 255 // HEIGHT), np.full_like(x, 60)], -1)
    image = image.astype(np.uint8)
    pos, yaw, _, _ = RIG[channel]
    far_first = sorted(spec.walkers, key=lambda w: -np.hypot(*w.start))
    for w in far_first:
        centre, size, rot = walker_box(w, t_s)
        cam, px = project_box_corners(box_corners(centre, size, rot), ego_t, ego_q,
                                      np.array(pos), camera_rotation(yaw),
                                      intrinsic(channel))
        if (cam[:, 2] > 0.1).all():
            x0, y0 = np.floor(px.min(axis=0)).astype(int)
            x1, y1 = np.ceil(px.max(axis=0)).astype(int)
            cv2.rectangle(image, (x0, y0), (x1, y1), w.colour, thickness=-1)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), image, [cv2.IMWRITE_JPEG_QUALITY, 95])


class _Tables:
    def __init__(self) -> None:
        self.rows: dict[str, list[dict]] = {}

    def add(self, table: str, **record) -> None:
        self.rows.setdefault(table, []).append(record)

    def write(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        for table, rows in self.rows.items():
            (folder / f"{table}.json").write_text(json.dumps(rows, indent=1))


# --- tests of the dataroot itself and of the reader's joins ----------------------------------


@pytest.fixture(scope="module")
def dataroot(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataroot(tmp_path_factory.mktemp("nuscenes-dataroot"))


def test_devkit_loads_the_dataroot(dataroot: Path) -> None:
    devkit = pytest.importorskip("nuscenes.nuscenes")
    nusc = devkit.NuScenes(version=VERSION, dataroot=str(dataroot), verbose=False)
    assert len(nusc.scene) == 2
    sample = nusc.get("sample", nusc.scene[0]["first_sample_token"])
    assert set(sample["data"]) == {"CAM_FRONT", "CAM_FRONT_LEFT", "LIDAR_TOP"}


def test_reader_joins_like_the_devkit(dataroot: Path) -> None:
    devkit = pytest.importorskip("nuscenes.nuscenes")
    nusc = devkit.NuScenes(version=VERSION, dataroot=str(dataroot), verbose=False)
    tables = NuScenesTables.load(dataroot, VERSION)
    for row in tables.annotations.itertuples():
        record = nusc.get("sample_annotation", row.token)
        assert row.category_name == record["category_name"]
        assert row.timestamp == nusc.get("sample", record["sample_token"])["timestamp"]
        assert [row.x, row.y, row.z] == record["translation"]
    for row in tables.cameras.itertuples():
        record = nusc.get("sample_data", row.token)
        assert (row.channel, row.is_key_frame, row.filename) == (
            record["channel"], record["is_key_frame"], record["filename"])
        pose = nusc.get("ego_pose", record["ego_pose_token"])
        assert [row.ego_x, row.ego_y, row.ego_z] == pose["translation"]
    devkit_cameras = [r for r in nusc.sample_data if r["sensor_modality"] == "camera"]
    assert len(tables.cameras) == len(devkit_cameras)


def test_reader_keeps_only_pedestrians_in_chain_order(dataroot: Path) -> None:
    tables = NuScenesTables.load(dataroot, VERSION)
    assert set(tables.instances["category_name"]) == {"human.pedestrian.adult"}
    assert len(tables.instances) == 7
    for _, group in tables.annotations.groupby("instance_token", sort=False):
        assert np.all(np.diff(group["timestamp"].to_numpy()) > 0)
    for _, group in tables.cameras.groupby(["scene_token", "channel"]):
        assert np.all(np.diff(group["timestamp"].to_numpy()) > 0)
    late = tables.annotations.groupby("instance_token").size()
    assert sorted(late.tolist()) == [10, 12, 12, 12, 12, 12, 12]

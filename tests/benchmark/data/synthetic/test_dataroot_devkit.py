"""The synthetic dataroot as the official nuscenes-devkit sees it: it loads, its structure is
nuScenes' (chains, filenames, per-image ego poses, unaligned jittered cameras), and the boxes
the devkit derives from the tables land on the pedestrians drawn in the images."""

from __future__ import annotations

import json
import re
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from benchmark.data.synthetic import (
    BEHAVIOUR_FILE,
    CONFIG_FILE,
    JOINTS_FILE,
    SynthConfig,
    generate,
    read_behaviours,
    read_config,
    read_joints,
)
from benchmark.data.synthetic.config import BEHAVIOURS
from benchmark.data.synthetic.names import official_scene_names
from benchmark.data.synthetic.rig import CHANNELS
from benchmark.errors import DatasetError

nuscenes = pytest.importorskip("nuscenes.nuscenes")
geometry = pytest.importorskip("nuscenes.utils.geometry_utils")

SMALL = SynthConfig(scenes=2, scene_duration_s=8.0, image_width=320, image_height=180,
                    pedestrians_per_scene=8, seed=3)


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return generate(tmp_path_factory.mktemp("synth") / "root", SMALL, progress=False)


@pytest.fixture(scope="module")
def nusc(root: Path):
    return nuscenes.NuScenes(SMALL.version, str(root), verbose=False)


def _channel_chains(nusc) -> dict[tuple[str, str], list[dict]]:
    """(scene token, channel) -> sample_data records in chain order."""
    chains = {}
    for scene in nusc.scene:
        first = nusc.get("sample", scene["first_sample_token"])
        for channel in CHANNELS:
            record = nusc.get("sample_data", first["data"][channel])
            while record["prev"]:
                record = nusc.get("sample_data", record["prev"])
            chain = [record]
            while chain[-1]["next"]:
                chain.append(nusc.get("sample_data", chain[-1]["next"]))
            chains[scene["token"], channel] = chain
    return chains


def test_devkit_loads_all_thirteen_tables(root: Path, nusc) -> None:
    assert len(nusc.scene) == 2
    assert {c["name"] for c in nusc.category} >= {"human.pedestrian.adult",
                                                  "human.pedestrian.child"}
    assert len(nusc.sample) == 2 * 16  # 8 s at 2 Hz per scene
    assert len(nusc.sample_data) == len(nusc.ego_pose)
    assert nusc.map[0]["mask"].mask().shape == (1000, 8000)
    extras = {CONFIG_FILE, JOINTS_FILE, BEHAVIOUR_FILE}
    assert {p.name for p in (root / SMALL.version).iterdir()} == {
        f"{t}.json" for t in nusc.table_names} | extras


def test_scene_names_are_official_train_and_val_names(nusc) -> None:
    official = official_scene_names()
    names = [s["name"] for s in nusc.scene]
    assert len(set(names)) == 2
    # Two scenes: one borrowed from the official train list, one from val.
    assert sum(n in official["train"] for n in names) == 1
    assert sum(n in official["val"] for n in names) == 1


def test_every_sample_has_six_cameras_and_sample_chains_are_ordered(nusc) -> None:
    for scene in nusc.scene:
        tokens = [scene["first_sample_token"]]
        while nusc.get("sample", tokens[-1])["next"]:
            tokens.append(nusc.get("sample", tokens[-1])["next"])
        assert tokens[-1] == scene["last_sample_token"]
        assert len(tokens) == scene["nbr_samples"]
        samples = [nusc.get("sample", t) for t in tokens]
        assert all(set(s["data"]) == set(CHANNELS) for s in samples)
        times = np.array([s["timestamp"] for s in samples])
        assert (np.diff(times) > 0).all()
        assert [s["prev"] for s in samples[1:]] == tokens[:-1]


def test_camera_chains_filenames_and_images(root: Path, nusc) -> None:
    chains = _channel_chains(nusc)
    assert sum(len(c) for c in chains.values()) == len(nusc.sample_data)
    logs = {s["token"]: nusc.get("log", s["log_token"])["logfile"] for s in nusc.scene}
    for (scene_token, channel), chain in chains.items():
        times = np.array([r["timestamp"] for r in chain])
        assert (np.diff(times) > 0).all()
        for record in chain[:: max(1, len(chain) // 12)] + [chain[-1]]:
            folder = "samples" if record["is_key_frame"] else "sweeps"
            pattern = rf"{folder}/{channel}/{re.escape(logs[scene_token])}__{channel}__" \
                      rf"{record['timestamp']}\.jpg"
            assert re.fullmatch(pattern, record["filename"])
            image = cv2.imread(str(root / record["filename"]))
            assert image.shape == (record["height"], record["width"], 3)
        keyframes = [r for r in chain if r["is_key_frame"]]
        assert len(keyframes) == len(nusc.sample) // 2
        assert all((root / r["filename"]).is_file() for r in chain)


def test_sweeps_point_to_the_following_sample_and_keyframes_are_closest(nusc) -> None:
    for (_, channel), chain in _channel_chains(nusc).items():
        for record in chain:
            sample = nusc.get("sample", record["sample_token"])
            # The keyframe image may follow its sample by half a period (plus jitter).
            assert sample["timestamp"] >= record["timestamp"] - (1e6 / 24 + 5000)
            if record["is_key_frame"]:
                assert sample["data"][channel] == record["token"]
                others = [abs(r["timestamp"] - sample["timestamp"]) for r in chain]
                assert abs(record["timestamp"] - sample["timestamp"]) == min(others)


def test_one_ego_pose_per_image_at_its_timestamp(nusc) -> None:
    tokens = [r["ego_pose_token"] for r in nusc.sample_data]
    assert len(set(tokens)) == len(tokens)
    for record in nusc.sample_data:
        pose = nusc.get("ego_pose", record["ego_pose_token"])
        assert pose["timestamp"] == record["timestamp"]
        assert pose["translation"][2] == 0.0


def test_cameras_are_neither_aligned_nor_periodic(nusc) -> None:
    chains = _channel_chains(nusc)
    for scene in nusc.scene:
        offsets = []
        for channel in CHANNELS:
            chain = chains[scene["token"], channel]
            periods = np.diff([r["timestamp"] for r in chain])
            assert abs(np.median(periods) - 1e6 / 12) < 2000
            assert periods.std() > 100  # microseconds of jitter
            keyed = [r for r in chain if r["is_key_frame"]]
            offsets.append(np.median([r["timestamp"] - nusc.get("sample", r["sample_token"])
                                      ["timestamp"] for r in keyed]))
        assert len({round(o / 1000) for o in offsets}) >= 5  # distinct to the millisecond
        sample_times = np.array([s["timestamp"] for s in nusc.sample
                                 if s["scene_token"] == scene["token"]])
        assert np.any((sample_times - sample_times.min()) % 500_000 != 0)


def test_calibration_matches_the_design_rig(nusc) -> None:
    pyquaternion = pytest.importorskip("pyquaternion")
    by_channel = {}
    for cs in nusc.calibrated_sensor:
        by_channel[nusc.get("sensor", cs["sensor_token"])["channel"]] = cs
    front = by_channel["CAM_FRONT"]
    np.testing.assert_allclose(front["translation"], [1.70, 0.02, 1.51])
    k = np.array(front["camera_intrinsic"])
    np.testing.assert_allclose([k[0, 2], k[1, 2]], [816 * 0.2, 492 * 0.2])
    for channel, yaw in (("CAM_FRONT", 0), ("CAM_FRONT_LEFT", 55), ("CAM_BACK_RIGHT", -110),
                         ("CAM_BACK", 180)):
        rotation = pyquaternion.Quaternion(by_channel[channel]["rotation"]).rotation_matrix
        optical_axis = rotation @ [0.0, 0.0, 1.0]  # camera z in the ego frame
        np.testing.assert_allclose(optical_axis, [np.cos(np.radians(yaw)),
                                                  np.sin(np.radians(yaw)), 0.0], atol=1e-12)
        np.testing.assert_allclose(rotation @ [0.0, 1.0, 0.0], [0, 0, -1], atol=1e-12)


def test_annotation_chains_and_instances(nusc) -> None:
    sample_index = {s["token"]: i for i, s in enumerate(nusc.sample)}
    for instance in nusc.instance:
        chain = [nusc.get("sample_annotation", instance["first_annotation_token"])]
        while chain[-1]["next"]:
            chain.append(nusc.get("sample_annotation", chain[-1]["next"]))
        assert chain[-1]["token"] == instance["last_annotation_token"]
        assert len(chain) == instance["nbr_annotations"] >= 8  # at least 4 s at 2 Hz
        positions = [sample_index[a["sample_token"]] for a in chain]
        assert positions == list(range(positions[0], positions[0] + len(chain)))
        sizes = {tuple(a["size"]) for a in chain}
        assert len(sizes) == 1
        assert nusc.get("category", instance["category_token"])["name"].startswith(
            "human.pedestrian.")
        assert all(a["num_lidar_pts"] > 0 for a in chain)


def test_pedestrians_stay_on_the_mapped_walkable_area(nusc) -> None:
    mask = nusc.map[0]["mask"]
    xy = np.array([a["translation"][:2] for a in nusc.sample_annotation])
    assert mask.is_on_mask(xy[:, 0], xy[:, 1]).all()
    assert not mask.is_on_mask(xy[:, 0], xy[:, 1] + 30.0).any()  # inside the buildings


def _joints_by_image(root: Path) -> dict[str, dict[str, np.ndarray]]:
    table = pq.read_table(root / SMALL.version / JOINTS_FILE)
    joints = np.asarray(table.column("joints").to_pylist(), dtype=np.float64)
    out: dict[str, dict[str, np.ndarray]] = defaultdict(dict)
    for sd, inst, j in zip(table.column("sample_data_token").to_pylist(),
                           table.column("instance_token").to_pylist(), joints, strict=True):
        out[sd][inst] = j
    return out


def test_joint_table_references_rendered_images_and_instances(root: Path, nusc) -> None:
    table = pq.read_table(root / SMALL.version / JOINTS_FILE)
    assert table.column_names == ["token", "sample_data_token", "instance_token", "joints"]
    joints = np.asarray(table.column("joints").to_pylist())
    assert joints.shape[1:] == (17, 3)
    assert set(np.unique(joints[..., 2])) <= {0.0, 1.0}
    assert (joints[..., 2].sum(axis=1) >= 1).all()  # only pedestrians actually in the image
    visible = joints[..., 2] == 1
    assert (joints[..., 0][visible] <= SMALL.image_width - 1).all()
    assert (joints[..., 1][visible] >= 0).all()
    sd_tokens = {r["token"] for r in nusc.sample_data}
    instance_tokens = {r["token"] for r in nusc.instance}
    assert set(table.column("sample_data_token").to_pylist()) <= sd_tokens
    assert set(table.column("instance_token").to_pylist()) == instance_tokens
    tokens = table.column("token").to_pylist()
    assert len(set(tokens)) == len(tokens)


def test_devkit_boxes_land_on_the_rendered_pedestrians(root: Path, nusc) -> None:
    """The devkit's box of an instance (an annotation at keyframes, its interpolation at
    sweeps), projected with view_points, encloses the rendered joints at about their height."""
    joints = _joints_by_image(root)
    checked = {True: 0, False: 0}
    for record in nusc.sample_data[::3]:
        if record["token"] not in joints:
            continue
        _, boxes, intrinsic = nusc.get_sample_data(record["token"])
        for box in boxes:
            instance = nusc.get("sample_annotation", box.token)["instance_token"]
            j = joints[record["token"]].get(instance)
            if j is None or j[:, 2].min() < 1 or box.center[2] < 4.0:
                continue
            corners = geometry.view_points(box.corners(), intrinsic, normalize=True)[:2]
            (bx0, by0), (bx1, by1) = corners.min(axis=1), corners.max(axis=1)
            (jx0, jy0), (jx1, jy1) = j[:, :2].min(axis=0), j[:, :2].max(axis=0)
            margin = 0.1 * (by1 - by0)  # annotation noise, limb reach, interpolation
            assert bx0 - margin <= jx0 and jx1 <= bx1 + margin
            assert by0 - margin <= jy0 and jy1 <= by1 + margin
            assert jy1 - jy0 >= 0.6 * (by1 - by0)
            checked[record["is_key_frame"]] += 1
    assert checked[True] >= 10 and checked[False] >= 40


def test_behaviour_table_covers_every_instance(root: Path, nusc) -> None:
    rows = json.loads((root / SMALL.version / BEHAVIOUR_FILE).read_text())
    assert {r["instance_token"] for r in rows} == {i["token"] for i in nusc.instance}
    for row in rows:
        assert row["behaviour"] in set(BEHAVIOURS)
        starts = row["initiations"]
        if row["behaviour"] in ("initiation", "stop_and_go"):
            assert len(starts) == 1 if row["behaviour"] == "initiation" else len(starts) >= 1
            assert (starts[0]["cue_timestamp"], starts[0]["onset_timestamp"]) == (
                row["cue_timestamp"], row["onset_timestamp"])
            for start in starts:
                assert start["onset_timestamp"] - start["cue_timestamp"] == pytest.approx(
                    SMALL.cue_lead_s * 1e6, abs=1)
        else:
            assert row["onset_timestamp"] is None and starts == []


def test_config_is_recorded_and_round_trips(root: Path) -> None:
    payload = json.loads((root / SMALL.version / CONFIG_FILE).read_text())
    assert SynthConfig.from_dict(payload) == SMALL
    assert payload["smoothing_s"] == SMALL.smoothing_s
    assert payload["position_noise_m"] == SMALL.position_noise_m
    assert payload["keyframe_hz"] == SMALL.keyframe_hz


def test_extra_table_readers(root: Path, nusc, tmp_path: Path) -> None:
    assert read_config(root, SMALL.version) == SMALL
    truth = read_joints(root, SMALL.version)
    table = pq.read_table(root / SMALL.version / JOINTS_FILE)
    np.testing.assert_array_equal(
        truth.joints, np.asarray(table.column("joints").to_pylist(), dtype=np.float32))
    index = truth.index()
    assert len(index) == len(truth.joints)
    row = index[truth.sample_data_tokens[7], truth.instance_tokens[7]]
    assert row == 7
    assert set(read_behaviours(root, SMALL.version)) == {i["token"] for i in nusc.instance}
    plain = tmp_path / "plain"
    (plain / SMALL.version).mkdir(parents=True)
    assert read_config(plain, SMALL.version) is None
    with pytest.raises(DatasetError, match="pedbench synth"):
        read_joints(plain, SMALL.version)

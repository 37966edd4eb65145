"""The synthetic world's truth in a built dataset: the ``initiation`` evaluation set (DESIGN
§2) and the ``oracle`` pose backend's keypoints (DESIGN §7), at build time and added later
with ``pedbench keypoints``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from benchmark.cli import main
from benchmark.data.format import KEYPOINTS, open_dataset
from benchmark.data.nuscenes import build
from benchmark.data.nuscenes.crops import crop_windows
from benchmark.data.synthetic import SynthConfig, generate, read_joints
from benchmark.errors import DatasetError
from tests.benchmark.data.nuscenes.test_tables_dataroot import VERSION, write_dataroot

WORLD = SynthConfig(scenes=2, scene_duration_s=10.0, image_width=320, image_height=180,
                    pedestrians_per_scene=10, seed=5,
                    behaviour_weights=(("stop_and_go", 0.6), ("initiation", 0.3),
                                       ("walking", 0.1)))


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return generate(tmp_path_factory.mktemp("kp") / "root", WORLD, workers=1, progress=False)


@pytest.fixture(scope="module")
def with_oracle(world: Path, tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("kp-ds") / "ds"
    return build(world, WORLD.version, out, workers=1, progress=False, pose_backend="oracle")


def _t0(dataset, split: str) -> tuple[np.ndarray, np.ndarray]:
    """(N,) instance token and t0 of each instance of a split, from the frames table."""
    frames = dataset.table("frames").set_index("crop_index")
    rows = frames.loc[dataset.split(split).crop_index[:, -1]]
    return rows["instance_token"].to_numpy(), rows["grid_timestamp_us"].to_numpy()


def test_initiation_set_is_every_test_instance_inside_a_cue_window(world, with_oracle) -> None:
    behaviour = json.loads((world / WORLD.version / "pedbench_behaviour.json").read_text())
    windows = {r["instance_token"]: [(s["cue_timestamp"], s["onset_timestamp"])
                                     for s in r["initiations"]] for r in behaviour}
    tokens, t0 = _t0(with_oracle, "test")
    expected = [i for i, (token, t) in enumerate(zip(tokens, t0, strict=True))
                if any(cue <= t < onset for cue, onset in windows[token])]
    rows = with_oracle.evaluation_rows("initiation")
    assert len(expected) >= 5
    np.testing.assert_array_equal(rows, expected)
    assert with_oracle.evaluation_sets == ("full", "motion_changes", "initiation")
    declared = with_oracle.manifest["subsets"]["initiation"]
    assert declared["split"] == "test" and "[cue, onset)" in declared["definition"]
    assert with_oracle.manifest["counts"]["initiation"] == len(rows)
    # Every instance in the set is standing still at t0 (the track has not moved yet).
    history = with_oracle.evaluation_set("initiation").history
    assert np.abs(history[:, -1] - history[:, -2]).max() < 0.2


def test_real_dataroots_have_no_initiation_set(tmp_path: Path) -> None:
    dataset = build(write_dataroot(tmp_path / "root"), VERSION, tmp_path / "ds", progress=False)
    assert dataset.evaluation_sets == ("full", "motion_changes")
    with pytest.raises(DatasetError, match="has no evaluation set 'initiation'"):
        dataset.evaluation_rows("initiation")


def test_oracle_keypoints_are_the_true_joints_in_crop_coordinates(world, with_oracle) -> None:
    keypoints = with_oracle.keypoints
    assert keypoints.shape == (len(with_oracle.crops), 17, 3) and keypoints.dtype == np.float32
    assert with_oracle.manifest["keypoints"]["backend"] == "oracle"
    assert with_oracle.manifest["builder"]["pose_backend"] == "oracle"
    frames = with_oracle.table("frames")
    frames = frames[frames["crop_index"] >= 0]
    joints = read_joints(world, WORLD.version)
    index = joints.index()
    windows = crop_windows(frames[["box_x0", "box_y0", "box_x1", "box_y1"]].to_numpy())
    for row, (left, top, side) in list(zip(frames.itertuples(), windows, strict=True))[::7]:
        true = joints.joints[index[(row.sample_data_token, row.instance_token)]]
        ours = keypoints[row.crop_index]
        inside = ours[:, 2] > 0
        np.testing.assert_allclose(ours[inside, 0] * side + left - 0.5, true[inside, 0],
                                   atol=1e-3)
        np.testing.assert_allclose(ours[inside, 1] * side + top - 0.5, true[inside, 1],
                                   atol=1e-3)
        assert set(np.unique(ours[:, 2])) <= {0.0, 1.0}
    # The person stands upright in the middle of the crop: nose above ankles, centred.
    seen = keypoints[frames["crop_index"].to_numpy()]
    both = (seen[:, 0, 2] > 0) & (seen[:, 15, 2] > 0)
    assert (seen[both, 0, 1] < seen[both, 15, 1]).all()
    assert np.abs(np.median(seen[both, 0, 0]) - 0.5) < 0.05
    assert np.isfinite(keypoints).all()


def test_keypoints_added_later_equal_build_time_ones(world, with_oracle, tmp_path) -> None:
    plain = build(world, WORLD.version, tmp_path / "ds", workers=1, progress=False)
    assert not plain.has_keypoints and plain.fingerprint != with_oracle.fingerprint
    code = main(["keypoints", str(plain.path), "--pose", "oracle", "--dataroot", str(world),
                 "--no-progress"])
    assert code == 0
    added = open_dataset(tmp_path / "ds")
    assert added.verify() == []
    assert (added.path / KEYPOINTS).read_bytes() == (with_oracle.path / KEYPOINTS).read_bytes()
    assert added.fingerprint == with_oracle.fingerprint
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # no partial folder left


def test_keypoints_refuse_what_they_cannot_do(world, tmp_path, capsys) -> None:
    plain = build(write_dataroot(tmp_path / "root"), VERSION, tmp_path / "ds", progress=False)
    before = plain.fingerprint
    assert main(["keypoints", str(plain.path), "--pose", "oracle", "--no-progress"]) == 1
    assert "not built from a synthetic dataroot" in capsys.readouterr().err
    synthetic = build(world, WORLD.version, tmp_path / "syn", workers=1, progress=False)
    assert main(["keypoints", str(synthetic.path), "--pose", "oracle", "--no-progress"]) == 1
    assert "pass it with --dataroot" in capsys.readouterr().err
    assert open_dataset(plain.path).fingerprint == before

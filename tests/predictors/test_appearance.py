"""The appearance predictors: viewing-geometry features, pose features, that each learns a
cue only its appearance input carries, that app_net encodes each distinct crop once, and
that an interrupted app_net training resumes to the same weights."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from benchmark.data.format import Dataset, DatasetWriter, SplitArrays, open_dataset
from predictors import app_net as app_net_module
from predictors.app_net import AppNet
from predictors.app_pose import AppPose, pose_features
from predictors.dipa import DiPA
from predictors.models.appearance import view_features
from predictors.models.backbone import AgentFrames, ConfigError, DiPAConfig
from predictors.models.crops import CropEncoder, GroupedCropBatches, distinct_crops
from predictors.models.modelfile import CheckpointError
from predictors.models.training import RESUME_FILE

H, T, S = 10, 30, 16
TIMES = np.arange(-(H - 1), 1) * 0.1
SPEED_MPS = 1.5


def _cue_dataset(out: Path, seed: int = 0, n: int = 1024) -> Dataset:
    """Standing pedestrians who all start walking at t0 at 1.5 m/s, to their image-left or
    image-right: the side shows only in the keypoints (shifted left or right in the crop) and
    in the crop (bright or dark); the world direction needs the camera bearing too.
    Trajectories alone cannot tell the side."""
    rng = np.random.default_rng(seed)
    counts = {"train": n, "val": n // 4, "test": n // 4}
    with DatasetWriter(out, name="cue", crop_size=S, with_keypoints=True) as writer:
        tracks, frames, all_views, next_id = [], [], [], 0
        for split, count in counts.items():
            origin = rng.uniform(-20, 20, size=(count, 2))
            bearing = rng.uniform(-np.pi, np.pi, size=count)
            side = rng.choice([-1.0, 1.0], size=count)  # +1: image right
            direction = bearing - side * np.pi / 2  # image right = bearing - 90°
            velocity = SPEED_MPS * np.stack([np.cos(direction), np.sin(direction)], -1)
            history = np.repeat(origin[:, None], H, axis=1) + rng.normal(0, 0.01, (count, H, 2))
            future = origin[:, None] + velocity[:, None] * (np.arange(1, T + 1) * 0.1)[:, None]
            keypoints = np.full((count, H, 17, 3), 0.5, dtype=np.float32)
            keypoints[..., 2] = 1.0
            keypoints[..., 0] = 0.5 + 0.2 * side[:, None, None]
            crops = rng.integers(0, 96, size=(count, H, S, S, 3), dtype=np.uint8)
            crops[side > 0] += 160
            first = writer.append_crops(crops.reshape(-1, S, S, 3),
                                        keypoints.reshape(-1, 17, 3))
            camera = origin - 10 * np.stack([np.cos(bearing), np.sin(bearing)], -1)
            views = np.concatenate([camera, bearing[:, None]], -1)
            all_views.append(np.repeat(views, H, axis=0))
            ids = np.arange(next_id, next_id + count, dtype=np.int64)
            writer.write_split(split, SplitArrays(
                history=history, future=future,
                crop_index=(first + np.arange(count * H)).reshape(count, H).astype(np.int64),
                instance_id=ids, track_id=ids))
            tracks.append(pd.DataFrame({"track_id": ids, "split": split}))
            frames.append(pd.DataFrame({"track_id": np.repeat(ids, H)}))
            next_id += count
        writer.write_table("tracks", pd.concat(tracks, ignore_index=True))
        writer.write_table("frames", pd.concat(frames, ignore_index=True))
        return writer.finish(source={"kind": "test"}, builder={}, rate_hz=10.0,
                             history_steps=H, future_steps=T, horizons_s=(1.0, 2.0, 3.0),
                             views=np.concatenate(all_views))


@pytest.fixture(scope="module")
def cue(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    return _cue_dataset(tmp_path_factory.mktemp("cue") / "cue")


def _final_error(predictor, dataset: Dataset) -> float:
    """RMS distance at 3 s of the most probable mode over the test split."""
    test = dataset.split("test")
    history = test.history_batch(np.arange(len(test)), frozenset(predictor.inputs))
    forecast = predictor.predict(history)
    top = forecast.means[np.arange(len(test)), forecast.weights.argmax(axis=1), -1]
    return float(np.sqrt(np.mean(np.sum((top - test.future[:, -1]) ** 2, axis=-1))))


def _rotate(points: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return points @ np.array([[c, s], [-s, c]])


def test_view_features_turn_with_the_world_and_follow_the_bearing() -> None:
    rng = np.random.default_rng(0)
    positions = np.cumsum(rng.normal(0, 0.1, (6, H, 2)), axis=1) + rng.uniform(-9, 9, (6, 1, 2))
    positions[:3] = positions[:3, -1:]  # three standing pedestrians: world-aligned frames
    views = np.concatenate([rng.uniform(-30, 30, (6, H, 2)),
                            rng.uniform(-np.pi, np.pi, (6, H, 1))], -1)
    config = DiPAConfig()
    base = view_features(views, AgentFrames.of(positions, TIMES, config))
    angle = 0.7
    turned_views = np.concatenate([_rotate(views[..., :2], angle), views[..., 2:] + angle], -1)
    turned = view_features(turned_views,
                           AgentFrames.of(_rotate(positions, angle), TIMES, config))
    np.testing.assert_allclose(turned[3:], base[3:], atol=1e-9)  # moving: frames turn along
    np.testing.assert_allclose(base[:3, :, 0], np.cos(views[:3, :, 2]), atol=1e-12)
    np.testing.assert_allclose(base[:3, :, 1], np.sin(views[:3, :, 2]), atol=1e-12)
    relative = (views[:3, :, :2] - positions[:3, -1:]) / 20.0
    np.testing.assert_allclose(base[:3, :, 2:], relative, atol=1e-12)


def test_pose_features_hide_the_position_of_unseen_joints() -> None:
    keypoints = np.random.default_rng(1).random((2, H, 17, 3)).astype(np.float32)
    keypoints[0, :, 4, 2] = 0.0
    features = pose_features(keypoints).reshape(2, H, 17, 3)
    np.testing.assert_array_equal(features[0, :, 4], 0.0)
    np.testing.assert_allclose(features[1, :, :, :2], keypoints[1, :, :, :2] - 0.5)
    np.testing.assert_array_equal(features[..., 2], keypoints[..., 2])


def _fitted(predictor, dataset: Dataset, rows: int | None = None):
    train = dataset.split("train")
    if rows is not None:
        train = train.subset(np.arange(rows))
    predictor.fit(train, dataset.split("val"), seed=0, progress=False)
    return predictor


# One mode: the forecast has to commit to a side, so only a seeing model can be right.
ONE_MODE = {"epochs": 30, "patience": 30, "modes": 1, "batch_size": 64}


@pytest.fixture(scope="module")
def dipa_error(cue: Dataset) -> float:
    return _final_error(_fitted(DiPA(**ONE_MODE), cue), cue)


@pytest.mark.integration
def test_app_pose_finds_the_cue_that_trajectories_miss(cue: Dataset, dipa_error) -> None:
    seeing = _fitted(AppPose(**ONE_MODE), cue)
    blind = _fitted(AppPose(**ONE_MODE, views=False), cue)
    # Walking 4.5 m one of two ways at 90° to the bearing, bearing anywhere: a blind guess
    # is off by about 4.5 m.
    assert dipa_error > 3.5
    assert _final_error(seeing, cue) < 0.25 * dipa_error
    # Without the camera bearing, image-left is no world direction: no better than DiPA.
    assert _final_error(blind, cue) > 0.9 * dipa_error
    assert "views" in seeing.inputs and "views" not in blind.inputs


@pytest.mark.integration
def test_app_net_finds_the_cue_in_the_crops(cue: Dataset, dipa_error) -> None:
    # Eight steps per epoch here: the default average (decay 0.998 per step, about three
    # epochs of the default dataset) would still be mostly the starting DiPA.
    seeing = _fitted(AppNet(threads=1, **{**ONE_MODE, "epochs": 16}, image_size=16,
                            image_crop=1.0, pose_epochs=4, appearance_average=0.9),
                     cue, rows=512)
    assert _final_error(seeing, cue) < 0.8 * dipa_error


@pytest.mark.integration
def test_the_pose_stage_is_frozen_under_the_trajectory_network(cue: Dataset) -> None:
    """Stage 3 trains on the frozen pose estimator: however long it runs, the CNN and the
    pose head are what stage 1 made them (without stage 4, which trains the CNN), and the
    frames pass on the 40 pose targets."""
    options = {"threads": 1, "pose_epochs": 1, "image_size": 16, "batch_size": 64,
               "image_input": "keypoints", "finetune_epochs": 0, "appearance_heads": 1}
    short = _fitted(AppNet(**options, epochs=1), cue, rows=128)
    long = _fitted(AppNet(**options, epochs=3), cue, rows=128)
    encoders = short.network.frame_encoder, long.network.frame_encoder
    assert encoders[0].project is None and encoders[0].channels == 40
    for name, value in encoders[0].state_dict().items():
        torch.testing.assert_close(value, encoders[1].state_dict()[name], rtol=0, atol=0)
    changed = [not torch.equal(a, b) for a, b in zip(short.network.dipa.parameters(),
                                                     long.network.dipa.parameters(),
                                                     strict=True)]
    assert any(changed)


def test_a_warm_started_network_forecasts_what_its_dipa_does(cue: Dataset) -> None:
    """Before the appearance branch learns anything, the warm-started network is DiPA:
    same means and weights, whatever the appearance input."""
    from predictors.models.appearance import warm_start
    from predictors.models.backbone import DiPANetwork
    from predictors.models.modelfile import TimeGrid

    predictor = AppPose(epochs=1)
    grid = TimeGrid.of(cue.split("train"))
    with torch.no_grad():
        torch.manual_seed(0)
        trajectory = DiPANetwork(predictor.settings, grid)
        network = predictor.build_network(grid)
        warm_start(network, trajectory)
        motion = torch.randn(8, H, 4)
        appearance = torch.randn(8, H, 51 + 4)
        ours, theirs = network(motion, appearance), trajectory(motion)
    torch.testing.assert_close(ours.means, theirs.means)
    torch.testing.assert_close(ours.logits, theirs.logits)


def _record_warm_start(monkeypatch: pytest.MonkeyPatch) -> dict:
    """The weights of the DiPA the next warm start copies, filled in when it runs."""
    started_from: dict = {}
    original = app_net_module.warm_start

    def recording(network, trajectory):
        started_from.update({k: v.clone() for k, v in trajectory.state_dict().items()})
        return original(network, trajectory)

    monkeypatch.setattr(app_net_module, "warm_start", recording)
    return started_from


def test_app_net_starts_from_the_dipa_that_the_dipa_predictor_trains(
    cue: Dataset, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Stage 2 is ``dipa`` itself: with the same options, seed and data its network is
    bit for bit the one ``DiPA().fit`` gives, so app_net − dipa measures the appearance
    branch, not two DiPA trainings."""
    dipa_options = {"epochs": 3, "batch_size": 64, "modes": 2}
    train = cue.split("train").subset(np.arange(256))
    started_from = _record_warm_start(monkeypatch)
    seeing = AppNet(threads=2, pose_epochs=1, image_size=16, appearance_heads=1,
                    **dipa_options)
    seeing.fit(train, cue.split("val"), seed=3, progress=False)
    dipa = DiPA(**dipa_options)
    dipa.fit(train, cue.split("val"), seed=3, progress=False)
    theirs = dipa.network.state_dict()
    assert started_from.keys() == theirs.keys()
    for key, value in theirs.items():
        torch.testing.assert_close(started_from[key], value, rtol=0, atol=0)
    # trajectory_lr_scale=0 (the default): stage 3 moves only the decoder's weights on the
    # appearance features; every other DiPA weight is still the dipa predictor's.
    assert seeing.training["stages"]["frozen"]["best_epoch"] >= 1, "stage 3 kept no epoch"
    ours = seeing.network.dipa.state_dict()
    trajectory_columns = dipa.network.encoder.out_features
    for key, value in theirs.items():
        if key == "decoder.trunk.0.weight":
            torch.testing.assert_close(ours[key][:, :trajectory_columns], value, rtol=0, atol=0)
            assert ours[key][:, trajectory_columns:].abs().max() > 0
        else:
            torch.testing.assert_close(ours[key], value, rtol=0, atol=0)


def test_app_net_starts_from_the_required_dipa_checkpoint_without_training_dipa(
    cue: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """app_net declares ``requires = {"dipa": <its DiPA options>}``; given that finished
    checkpoint as ``required``, the warm start loads it (no DiPA epoch runs) and is that
    network bit for bit. A checkpoint of another seed is refused, not silently used."""
    from benchmark.protocol import requirements
    from predictors.models.training import TrainingError

    dipa_options = {"epochs": 3, "batch_size": 64, "modes": 2}
    train, val = cue.split("train").subset(np.arange(256)), cue.split("val")
    options = {"threads": 1, "pose_epochs": 1, "image_size": 16, "appearance_heads": 1,
               "finetune_epochs": 0, **dipa_options}
    seeing = AppNet(**options)
    dipa = DiPA(**requirements(seeing)["dipa"])
    assert dipa.settings == seeing.settings  # the DiPA part of app_net, option for option
    dipa.fit(train, val, seed=3, progress=False)
    dipa.save(tmp_path / "dipa")
    assert requirements(AppNet(warm_start=False)) == {}

    started_from = _record_warm_start(monkeypatch)
    fitted = []
    monkeypatch.setattr(DiPA, "fit", lambda *a, **k: fitted.append(a))
    seeing.fit(train, val, seed=3, progress=False, required={"dipa": tmp_path / "dipa"})
    assert fitted == []  # no DiPA epoch ran
    assert seeing.training["stages"]["trajectory"]["epochs_run"] == dipa.training["epochs_run"]
    for key, value in dipa.network.state_dict().items():
        torch.testing.assert_close(started_from[key], value, rtol=0, atol=0)

    with pytest.raises(TrainingError, match="seed 3.*seed 4"):
        AppNet(**options).fit(train, val, seed=4, progress=False,
                              required={"dipa": tmp_path / "dipa"})


def test_pose_targets_are_the_joints_and_cue_offsets_standardised() -> None:
    from predictors.models.pose_targets import pose_targets, standardisation, standardise

    rng = np.random.default_rng(5)
    points = np.concatenate([rng.random((50, 17, 2)), np.ones((50, 17, 1))], -1)
    points[0, 3, 2] = 0.0  # an unseen ear: that joint and the facing offset are unweighted
    targets = pose_targets(points.astype(np.float32))
    assert targets.shape == (50, 40, 2)
    np.testing.assert_allclose(targets[1, :34, 0], (points[1, :, :2] - 0.5).ravel(), atol=1e-6)
    facing = points[1, 0, :2] - points[1, [3, 4], :2].mean(0)
    np.testing.assert_allclose(targets[1, 34:36, 0], facing, atol=1e-6)
    assert targets[0, [6, 7, 34, 35], 1].tolist() == [0, 0, 0, 0]
    assert targets[0, [0, 1, 36, 37], 1].tolist() == [1, 1, 1, 1]
    assert pose_targets(np.zeros((0, 17, 3), np.float32)).shape == (0, 40, 2)  # no crops
    mean, std = standardisation(targets)
    scaled = standardise(targets, mean, std)[1:, :, 0]
    np.testing.assert_allclose(scaled.mean(0), 0.0, atol=0.05)
    np.testing.assert_allclose(scaled.std(0), 1.0, atol=0.05)


def test_mirrored_pose_batches_flip_crops_and_swap_left_and_right() -> None:
    """A crop whose left half is white, with a left wrist at x = 0.2 and the right one at
    0.7: mirrored, the white half is on the right and the left wrist is at 0.3 (where the
    right one was seen, mirrored); unseen joints stay unseen, at zero."""
    from predictors.models.pose_targets import COCO_MIRROR, CropRowBatches, mirror_targets

    points = np.zeros((1, 17, 3), np.float32)
    points[0, 9] = [0.2, 0.5, 1.0]   # left wrist
    points[0, 10] = [0.7, 0.6, 1.0]  # right wrist
    mirrored = mirror_targets(points)
    np.testing.assert_allclose(mirrored[0, 9], [0.3, 0.6, 1.0], atol=1e-6)
    np.testing.assert_allclose(mirrored[0, 10], [0.8, 0.5, 1.0], atol=1e-6)
    assert not mirrored[0, [0, 1, 2], :].any()  # unseen: still zeros
    np.testing.assert_allclose(mirror_targets(mirrored), points, atol=1e-6)  # an involution
    assert sorted(COCO_MIRROR) == list(range(17))

    crops = np.zeros((64, 4, 4, 3), np.uint8)
    crops[:, :, :2] = 255  # the left half white
    targets = np.zeros((64, 2, 2), np.float32)
    flipped = np.ones((64, 2, 2), np.float32)
    batches = CropRowBatches(np.arange(64), targets, crops, 16, shuffle=True,
                             device=torch.device("cpu"), mirrored=flipped)
    turned = []
    for seed in (0, 0, 1):
        batch_turned = []
        for images, values in batches(seed):
            right_white = images[:, 0, 3, 0] == 255
            assert torch.equal(right_white, values[:, 0, 0] == 1)  # image and target agree
            batch_turned.append(int(right_white.sum()))
        turned.append(sum(batch_turned))
    assert turned[0] == turned[1] and 16 < turned[0] < 48  # seeded, about half
    plain = CropRowBatches(np.arange(64), targets, crops, 16, shuffle=False,
                           device=torch.device("cpu"), mirrored=flipped)
    assert all(not (values == 1).any() for _, values in plain(0))  # validation: never


def test_cross_fitting_folds_keep_each_track_whole() -> None:
    """Three stride-1 tracks of 15 crops each: every crop of a track in one fold, tracks
    alternating; one fold is all zeros."""
    from predictors.models.pose_targets import track_folds

    tracks = [np.arange(start, start + 6)[:, None] + np.arange(H)[None, :]
              for start in (0, 15, 30)]
    crop_index = np.concatenate(tracks)
    rows = np.unique(crop_index)
    folds = track_folds(crop_index, rows, 2)
    assert folds.tolist() == [0] * 15 + [1] * 15 + [0] * 15
    assert not track_folds(crop_index, rows, 1).any()


def test_appearance_dropout_acts_in_training_only_and_is_off_by_default(cue: Dataset) -> None:
    from predictors.models.modelfile import TimeGrid

    grid = TimeGrid.of(cue.split("train"))
    motion, appearance = torch.randn(4, H, 4), torch.randn(4, H, 51 + 4)
    torch.manual_seed(0)
    network = AppPose(appearance_dropout=0.5).build_network(grid)
    with torch.no_grad():
        network.train()
        assert not torch.equal(network(motion, appearance).means,
                               network(motion, appearance).means)
        network.eval()
        torch.testing.assert_close(network(motion, appearance).means,
                                   network(motion, appearance).means, rtol=0, atol=0)
    assert isinstance(AppPose().build_network(grid).dropout, torch.nn.Identity)
    with pytest.raises(ConfigError, match="appearance_dropout=1.0 must be in"):
        AppPose(appearance_dropout=1.0)


def test_app_pose_defaults_differ_from_dipa_only_in_patience_and_threads() -> None:
    ours, dipa = AppPose(), DiPA()
    assert ours.settings.patience == 10 and dipa.settings.patience == 20
    assert AppPose(patience=20).settings == dipa.settings
    assert ours.threads == torch.get_num_threads() and dipa.threads == 1


def test_appearance_predictors_take_the_process_thread_limit() -> None:
    """A worker that limits torch to one thread (one job per core) gets one-thread models;
    two threads per job there oversubscribe the cores."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        assert AppPose().threads == 1 and AppNet().threads == 1
        assert AppPose(threads=2).threads == 2
    finally:
        torch.set_num_threads(previous)


def test_options_are_checked() -> None:
    with pytest.raises(ConfigError, match="has no option colour"):
        AppPose(colour=1)
    with pytest.raises(ConfigError, match="views needs true or false"):
        AppPose(views="maybe")
    with pytest.raises(ConfigError, match="image_crop=1.5 must be in"):
        AppNet(image_crop=1.5)
    with pytest.raises(ConfigError, match="image_crop_width=0.0 must be in"):
        AppNet(image_crop_width="0")
    with pytest.raises(ConfigError, match="image_width=0 must be at least 1"):
        AppNet(image_width=0)
    with pytest.raises(ConfigError, match="option image_width needs an int"):
        AppNet(image_width="wide")
    assert AppNet(image_width="none").options.image_width is None
    with pytest.raises(ConfigError, match=r"trajectory_lr_scale=-0.1 must be in \[0, 1\]"):
        AppNet(trajectory_lr_scale=-0.1)
    with pytest.raises(ConfigError, match=r"appearance_lr_scale=0.0 must be in \(0, 1\]"):
        AppNet(appearance_lr_scale=0)
    with pytest.raises(ConfigError, match=r"appearance_average=1.0 must be in \[0, 1\)"):
        AppNet(appearance_average=1)
    assert AppPose(views="false").inputs == frozenset({"positions", "keypoints"})
    # keypoints for the pose pretraining, unless it is turned off
    assert AppNet().inputs == frozenset({"positions", "crops", "views", "keypoints"})
    assert AppNet(image_input="features", pose_epochs=0).inputs == \
        frozenset({"positions", "crops", "views"})
    with pytest.raises(ConfigError, match="image_input=keypoints .* needs pose_epochs"):
        AppNet(image_input="keypoints", pose_epochs=0)
    with pytest.raises(ConfigError, match="image_input='pixels' must be one of"):
        AppNet(image_input="pixels")
    with pytest.raises(ConfigError, match="appearance_heads=0 must be at least 1"):
        AppNet(appearance_heads=0)
    with pytest.raises(ConfigError, match="appearance_heads=2 merges .* needs warm_start"):
        AppNet(appearance_heads=2, warm_start=False)


def test_distinct_crops_are_found_by_their_bytes() -> None:
    rng = np.random.default_rng(2)
    pool = rng.integers(0, 256, size=(5, S, S, 3), dtype=np.uint8)
    index = rng.integers(0, 5, size=(4, H))
    unique, found = distinct_crops(pool[index])
    assert len(unique) == len(np.unique(index))
    np.testing.assert_array_equal(unique[found], pool[index])


@pytest.mark.parametrize("side", [96, 16, 3])
def test_distinct_crops_equal_sorting_the_whole_crops(side: int) -> None:
    """Grouping by a sample of the bytes gives what sorting whole crops gives: the same
    distinct crops in the same order, also where two crops differ only in bytes the sample
    skips and where many share a long prefix."""
    rng = np.random.default_rng(side)
    pool = rng.integers(0, 256, size=(40, side, side, 3), dtype=np.uint8)
    pool[10:20, : side // 2] = 0  # a shared first half
    pool[21] = pool[20]
    pool[21, -1, -1, -1] ^= 1  # the last byte only: not in an evenly spaced sample of 96²
    index = np.arange(24)[:, None] + np.arange(H)[None, :]
    flat = pool[index].reshape(24 * H, -1)
    rows = flat.view(np.dtype((np.void, flat.shape[1]))).ravel()
    _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
    unique, found = distinct_crops(pool[index])
    np.testing.assert_array_equal(unique, flat[first].reshape(-1, side, side, 3))
    np.testing.assert_array_equal(found, inverse.reshape(24, H))
    np.testing.assert_array_equal(unique[found], pool[index])


def test_distinct_crops_of_no_instance_and_of_one_repeated_crop() -> None:
    unique, found = distinct_crops(np.zeros((0, H, 96, 96, 3), np.uint8))
    assert unique.shape == (0, 96, 96, 3) and found.shape == (0, H)
    unique, found = distinct_crops(np.zeros((1, H, 96, 96, 3), np.uint8))
    assert unique.shape == (1, 96, 96, 3) and found.tolist() == [[0] * H]


def test_grouped_batches_cover_every_instance_once_and_share_crops() -> None:
    n = 100
    crop_index = np.arange(n)[:, None] + np.arange(H)[None, :]  # a stride-1 track
    crops = np.random.default_rng(3).integers(0, 256, (n + H, S, S, 3), dtype=np.uint8)
    rows = torch.arange(n, dtype=torch.float32)[:, None]
    batches = GroupedCropBatches((rows, rows), crop_index, crops, batch_size=32, group=8,
                                 shuffle=True)
    seen, encoded = [], 0
    for motion, batch_crops, index, _ in batches(seed=4):
        seen += motion[:, 0].int().tolist()
        encoded += len(batch_crops)
        picked = crop_index[motion[:, 0].int().numpy()]
        np.testing.assert_array_equal(batch_crops.numpy()[index.numpy()], crops[picked])
    assert sorted(seen) == list(range(n))
    assert encoded < 0.4 * n * H  # groups of 8 windows share 9 of their 10 crops


def test_encoding_distinct_crops_once_equals_encoding_every_window(cue: Dataset) -> None:
    predictor = _fitted(AppNet(threads=1, epochs=1, pose_epochs=1, image_size=16,
                               batch_size=64), cue, rows=128)
    test = cue.split("test")
    history = test.history_batch(np.arange(16), frozenset(predictor.inputs))
    once = predictor.predict(history)
    original = app_net_module.distinct_crops
    every = lambda crops: (crops.reshape(-1, *crops.shape[2:]),  # noqa: E731
                           np.arange(crops.shape[0] * crops.shape[1]).reshape(crops.shape[:2]))
    app_net_module.distinct_crops = every
    try:
        per_window = predictor.predict(history)
    finally:
        app_net_module.distinct_crops = original
    np.testing.assert_allclose(once.means, per_window.means, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(once.weights, per_window.weights, rtol=1e-5, atol=1e-6)


class _Killed(Exception):
    pass


def _kill_after(epoch: int, done: int, row) -> None:
    if done == epoch:
        raise _Killed


@pytest.mark.integration
@pytest.mark.parametrize(("heads", "killed"), [(1, "finetune"), (2, "frozen2")])
def test_an_interrupted_app_net_training_resumes_to_the_same_weights(
    cue: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, heads: int, killed: str
) -> None:
    """Killed in stage 4 after its epoch 2 (or in the second head's stage 3 after its epoch
    2, with two heads), the re-run resumes every stage and ends with the same weights."""
    options = {"threads": 1, "epochs": 3, "patience": 5, "pose_epochs": 1,
               "finetune_epochs": 3, "image_size": 16, "batch_size": 64,
               "appearance_heads": heads}
    train = cue.split("train").subset(np.arange(256))
    reference = AppNet(**options)
    reference.fit(train, cue.split("val"), seed=0, progress=False)
    original = app_net_module.train_model

    def interrupted(*args, **kwargs):
        if kwargs["key"]["stage"] == killed:
            kwargs["on_epoch_end"] = functools.partial(_kill_after, 1)
        return original(*args, **kwargs)

    with monkeypatch.context() as patch:
        patch.setattr(app_net_module, "train_model", interrupted)
        with pytest.raises(_Killed):
            AppNet(**options).fit(train, cue.split("val"), seed=0, progress=False,
                                  workdir=tmp_path)
    assert torch.load(tmp_path / killed / RESUME_FILE, weights_only=True)["epoch"] == 2
    resumed = AppNet(**options)
    resumed.fit(train, cue.split("val"), seed=0, progress=False, workdir=tmp_path)
    ours, theirs = resumed.network.state_dict(), reference.network.state_dict()
    assert ours.keys() == theirs.keys()
    for key in ours:
        torch.testing.assert_close(ours[key], theirs[key], rtol=0, atol=0)


def test_the_crop_encoder_sees_the_centre_window_it_is_given() -> None:
    """image_crop / image_crop_width cut the centre window (height, width) and image_size /
    image_width give the size the CNN sees; without the width options it is a square."""
    crops = torch.zeros((1, 96, 96, 3), dtype=torch.uint8)
    crops[:, 24:72, 32:64] = 255  # the centre 0.5 of the height and a third of the width
    encoder = CropEncoder(0.5, 16, 8, None, image_crop_width=1 / 3,
                                         image_width=8)
    seen = encoder.view(crops)
    assert seen.shape == (1, 3, 16, 8)
    white = (1.0 - encoder.mean) / encoder.std
    torch.testing.assert_close(seen, white.expand(1, 3, 16, 8))
    square = CropEncoder(0.5, 16, 8, None).view(crops)
    assert square.shape == (1, 3, 16, 16)
    assert square[0, 0, :, 0].lt(0).all() and square[0, 0, :, 8].gt(0).all()
    assert encoder.eval().cnn_features(crops).shape == (1, 576)


def test_a_held_crop_encoder_trains_with_its_batch_norm_statistics_fixed() -> None:
    encoder = CropEncoder(1.0, 16, 8, None)
    norms = [m for m in encoder.cnn.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    crops = torch.randint(0, 255, (6, S, S, 3), dtype=torch.uint8)
    before = [m.running_mean.clone() for m in norms]
    encoder.hold_batch_norm = True
    encoder.train()
    assert encoder.training and encoder.cnn.training and not any(m.training for m in norms)
    encoder.encode(crops).sum().backward()
    assert all(torch.equal(m.running_mean, b) for m, b in zip(norms, before, strict=True))
    assert norms[0].weight.grad is not None  # their scales and shifts still learn
    encoder.hold_batch_norm = False
    encoder.train()
    assert all(m.training for m in norms)
    encoder.encode(crops)
    assert not torch.equal(norms[0].running_mean, before[0])


@pytest.mark.integration
def test_fine_tuning_holds_batch_norm_and_keeps_stage_3_unless_val_improves(
    cue: Dataset, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Stage 4 runs at finetune_lr_scale of stage 3's rate, validates the moving average,
    keeps the starting weights unless an epoch beats them, and holds the CNN's BatchNorm
    statistics while it trains (and only then)."""
    seen = {}
    original = app_net_module.train_model

    def spy(model, objective, train, val, options, **kwargs):
        if kwargs["key"]["stage"] == "finetune":
            encoder = model.frame_encoder
            seen.update(lr=options.learning_rate, epochs=options.epochs,
                        keep_start=kwargs["keep_start"], average=kwargs["average_decay"],
                        held=encoder.hold_batch_norm, dipa_lr=model.dipa_lr_scale)
            start = {k: v.clone() for k, v in model.state_dict().items()}
            summary = original(model, objective, train, val, options, **kwargs)
            seen["kept"] = summary.best_epoch == -1 and all(
                torch.equal(v, start[k]) for k, v in model.state_dict().items())
            return summary
        return original(model, objective, train, val, options, **kwargs)

    monkeypatch.setattr(app_net_module, "train_model", spy)
    predictor = _fitted(AppNet(threads=1, epochs=1, pose_epochs=1, image_size=16,
                               batch_size=64, finetune_epochs=1, finetune_lr_scale=1e-9,
                               learning_rate=1e-3, appearance_lr_scale=0.5,
                               appearance_average=0.9), cue, rows=128)
    # At a learning rate of 5e-13 no epoch can beat the start by min_delta: stage 3's
    # weights stay.
    assert seen.pop("lr") == pytest.approx(5e-13)
    assert seen == {"epochs": 1, "keep_start": True, "average": 0.9,
                    "held": True, "dipa_lr": 0.0, "kept": True}
    assert not predictor.network.frame_encoder.hold_batch_norm
    assert predictor.network.dipa_lr_scale == 1.0
    seen.clear()
    _fitted(AppNet(threads=1, epochs=1, pose_epochs=1, image_size=16, batch_size=64,
                   finetune_epochs=1, finetune_lr_scale=0.2, learning_rate=1e-3,
                   appearance_lr_scale=0.5), cue, rows=128)
    assert seen["lr"] == pytest.approx(1e-4)


@pytest.mark.parametrize(("options", "frozen", "dipa"), [
    ({}, 8, 20),  # the default: stage 3 stops 8 epochs after its best
    ({"appearance_patience": 2, "patience": 5}, 2, 5),
    ({"appearance_patience": "none", "patience": 5}, 5, 5),  # none: DiPA's
    ({"warm_start": False, "patience": 5}, 5, None),  # stage 3 trains DiPA too
])
def test_stage_3_stops_with_its_own_patience_after_a_warm_start(
    cue: Dataset, monkeypatch: pytest.MonkeyPatch, options: dict, frozen: int,
    dipa: int | None
) -> None:
    seen: dict[str, int] = {}
    original = app_net_module.train_model

    def spy(model, objective, train, val, options, **kwargs):
        seen[kwargs["key"]["stage"]] = options.patience
        return original(model, objective, train, val, options, **kwargs)

    def dipa_fit(self, train, val, **kwargs):
        seen["trajectory"] = self.settings.patience
        return original_fit(self, train, val, **kwargs)

    original_fit = app_net_module.DiPA.fit
    monkeypatch.setattr(app_net_module, "train_model", spy)
    monkeypatch.setattr(app_net_module.DiPA, "fit", dipa_fit)
    _fitted(AppNet(threads=1, epochs=1, pose_epochs=0, image_size=16, batch_size=64,
                   finetune_epochs=0, appearance_heads=1, **options), cue, rows=128)
    assert seen["frozen"] == frozen
    assert seen.get("trajectory") == dipa


def test_app_pose_on_a_dataset_without_keypoints_names_the_command(tmp_path: Path) -> None:
    from benchmark.runner import RunConfig, SkipPredictor, prepare
    from tests.helpers import write_tiny_dataset

    path = write_tiny_dataset(tmp_path / "plain", with_keypoints=False)
    with pytest.raises(SkipPredictor, match=r"pedbench keypoints .*plain --pose"):
        prepare(RunConfig(predictor="app_pose", dataset=path, progress=False),
                open_dataset(path))


def _mixture(rng: np.random.Generator, b: int = 4, k: int = 3, t: int = 5,
             floor: float = 0.01):
    from predictors.models.layers import MixtureOutput

    tril = rng.normal(size=(b, k, t, 3))
    tril[..., [0, 2]] = np.abs(tril[..., [0, 2]]) + 0.05
    return MixtureOutput(torch.tensor(rng.normal(size=(b, k, t, 2))), torch.tensor(tril),
                         torch.tensor(rng.normal(size=(b, k))), floor)


def test_merged_mixture_is_the_moment_matched_mixture_of_the_heads() -> None:
    """Mode k of the merge: the heads' mean weight of mode k, and the mean and covariance
    of the heads' k-th modes pooled with their weights (written out here per instance)."""
    from predictors.models.layers import covariances_from_tril, merge_mixtures

    rng = np.random.default_rng(0)
    heads = [_mixture(rng) for _ in range(3)]
    merged = merge_mixtures(heads)
    weights = np.stack([torch.softmax(h.logits, -1).numpy() for h in heads])  # (3, B, K)
    covs = np.stack([covariances_from_tril(h.scale_tril.numpy(), 0.01) for h in heads])
    means = np.stack([h.means.numpy() for h in heads])
    ours = covariances_from_tril(merged.scale_tril.numpy(), merged.sigma_floor)
    np.testing.assert_allclose(torch.softmax(merged.logits, -1).numpy(), weights.mean(0))
    for i in range(4):
        for k in range(3):
            w = weights[:, i, k] / weights[:, i, k].sum()
            mean = np.einsum("h,htd->td", w, means[:, i, k])
            spread = means[:, i, k] - mean
            cov = np.einsum("h,htde->tde", w, covs[:, i, k]
                            + spread[..., :, None] * spread[..., None, :])
            np.testing.assert_allclose(merged.means[i, k].numpy(), mean, atol=1e-12)
            np.testing.assert_allclose(ours[i, k], cov, atol=1e-12)
    assert merge_mixtures(heads[:1]) is heads[0]
    with pytest.raises(ValueError, match="sigma_floor"):
        merge_mixtures([heads[0], _mixture(rng, floor=0.02)])


@pytest.mark.integration
def test_several_heads_share_one_cnn_and_their_merge_is_the_forecast(
    cue: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With appearance_heads=3: head h trains stage 3 with seed + h on the one CNN (head 0
    exactly as the one-head network does), the CNN is saved once, stage 4 trains the mean
    of the heads' losses, and the forecast is the merge of the heads' mixtures."""
    from predictors.models.backbone import MixtureObjective
    from predictors.models.crops import HeadsObjective, MergedHeads
    from predictors.models.layers import merge_mixtures

    seeds: dict[str, int] = {}
    original = app_net_module.train_model

    def spy(*args, **kwargs):
        seeds[kwargs["key"]["stage"]] = kwargs["seed"]
        return original(*args, **kwargs)

    monkeypatch.setattr(app_net_module, "train_model", spy)
    options = {"threads": 1, "epochs": 2, "pose_epochs": 1, "image_size": 16,
               "batch_size": 64, "finetune_epochs": 0}
    one = _fitted(AppNet(**options, appearance_heads=1), cue, rows=128)
    three = _fitted(AppNet(**options, appearance_heads=3), cue, rows=128)
    assert seeds == {"pose": 0, "frozen": 0, "frozen1": 0, "frozen2": 1, "frozen3": 2}
    network = three.network
    assert isinstance(network, MergedHeads) and len(network.heads) == 3
    assert all(h.frame_encoder.cnn is network.frame_encoder.cnn for h in network.heads)
    state = network.state_dict()
    assert not [k for k in state if not k.startswith("heads.0.") and ".cnn." in k]
    for key, value in one.network.state_dict().items():  # head 0 is the one-head network
        torch.testing.assert_close(state[f"heads.0.{key}"], value, rtol=0, atol=0)
    assert not torch.equal(state["heads.1.appearance.project.weight"],
                           state["heads.0.appearance.project.weight"])
    # Every head starts from the one DiPA and keeps it, but for its appearance columns.
    for key, value in network.heads[0].dipa.state_dict().items():
        for head in network.heads[1:]:
            if key != "decoder.trunk.0.weight":
                torch.testing.assert_close(head.dipa.state_dict()[key], value, rtol=0, atol=0)

    test = cue.split("test")
    history = test.history_batch(np.arange(32), frozenset(three.inputs))
    forecast = three.predict(history)
    agent = AgentFrames.of(history.positions, history.timestamps, three.settings)
    inputs = (three._tensor(agent.motion), *three.frame_inputs(history, agent))
    with torch.no_grad():
        outputs = network.head_outputs(*inputs)
    heads_weights = np.stack([torch.softmax(o.logits, -1).numpy() for o in outputs])
    np.testing.assert_allclose(forecast.weights, heads_weights.mean(0), atol=1e-6)
    plain = agent.forecast(merge_mixtures(outputs))  # modes 1.. carry no mean gain
    np.testing.assert_allclose(forecast.means[:, 1:], plain.means[:, 1:], atol=1e-9)

    three.save(tmp_path / "three")
    again = AppNet(**options, appearance_heads=3)
    again.load(tmp_path / "three")
    np.testing.assert_array_equal(again.predict(history).covariances, forecast.covariances)
    with pytest.raises(CheckpointError, match="appearance_heads: 3 -> 2"):
        AppNet(**options, appearance_heads=2).load(tmp_path / "three")

    batch = (*inputs, torch.zeros(32, T, 2, dtype=torch.float32))
    solo = MixtureObjective(three.settings.schedule())
    with torch.no_grad():  # a head alone reads the same inputs through its own encoder
        mean = np.mean([solo.loss(head, batch, 0).item() for head in network.heads])
        ours = HeadsObjective(three.settings.schedule()).loss(network, batch, 0).item()
    assert ours == pytest.approx(mean, rel=1e-6)


def test_fine_tuning_several_heads_moves_the_one_cnn(cue: Dataset) -> None:
    options = {"threads": 1, "epochs": 1, "pose_epochs": 1, "image_size": 16,
               "batch_size": 64, "appearance_heads": 2, "learning_rate": 1e-3}
    before = _fitted(AppNet(**options, finetune_epochs=0), cue, rows=128).network
    after = _fitted(AppNet(**options, finetune_epochs=1), cue, rows=128)
    assert after.training["stages"]["finetune"]["best_epoch"] == 1
    name = "heads.0.frame_encoder.cnn.features.0.0.weight"
    assert not torch.equal(before.state_dict()[name], after.network.state_dict()[name])
    assert not after.network.frame_encoder.hold_batch_norm

"""Motion initiation as written to the dataroot: the body cue shows in the rendered joints
before the annotated centre moves, and retrospective smoothing makes the annotations move
before the body does (the nuScenes artefact the benchmark is about)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from benchmark.data.synthetic import BEHAVIOUR_FILE, JOINTS_FILE, SynthConfig, generate

nuscenes = pytest.importorskip("nuscenes.nuscenes")

# A parked ego keeps the viewpoint fixed, so rendered joints change only with the body.
INITIATIONS = SynthConfig(
    scenes=1, scene_duration_s=12.0, image_width=320, image_height=180,
    pedestrians_per_scene=6, behaviour_weights=(("initiation", 1.0),), smoothing_s=0.0,
    position_noise_m=0.0, ego_max_speed_mps=0.0, seed=11,
)
SMOOTHED = INITIATIONS.with_options(smoothing_s=2.0, image_width=160, image_height=90)
STOP_AND_GO = INITIATIONS.with_options(behaviour_weights=(("stop_and_go", 1.0),),
                                       scene_duration_s=16.0, image_width=160, image_height=90)


def _load(root: Path, config: SynthConfig):
    nusc = nuscenes.NuScenes(config.version, str(root), verbose=False)
    rows = json.loads((root / config.version / BEHAVIOUR_FILE).read_text())
    return nusc, {r["instance_token"]: r for r in rows}


@pytest.fixture(scope="module")
def sharp(tmp_path_factory: pytest.TempPathFactory):
    root = generate(tmp_path_factory.mktemp("sharp") / "root", INITIATIONS, progress=False)
    return root, *_load(root, INITIATIONS)


@pytest.fixture(scope="module")
def smoothed(tmp_path_factory: pytest.TempPathFactory):
    root = generate(tmp_path_factory.mktemp("smooth") / "root", SMOOTHED, progress=False)
    return root, *_load(root, SMOOTHED)


def _annotations(nusc, instance_token: str) -> tuple[np.ndarray, np.ndarray]:
    """(n,) sample timestamps, us, and (n, 2) annotated centres, metres, in time order."""
    instance = nusc.get("instance", instance_token)
    record = nusc.get("sample_annotation", instance["first_annotation_token"])
    times, centres = [], []
    while True:
        times.append(nusc.get("sample", record["sample_token"])["timestamp"])
        centres.append(record["translation"][:2])
        if not record["next"]:
            return np.array(times), np.array(centres)
        record = nusc.get("sample_annotation", record["next"])


def test_every_pedestrian_initiates_with_the_configured_lead(sharp) -> None:
    _, nusc, behaviour = sharp
    assert len(behaviour) == INITIATIONS.pedestrians_per_scene
    for row in behaviour.values():
        assert row["behaviour"] == "initiation"
        assert row["onset_timestamp"] - row["cue_timestamp"] == pytest.approx(5e5, abs=1)


def test_annotated_centre_is_still_until_onset_then_moves(sharp) -> None:
    _, nusc, behaviour = sharp
    for token, row in behaviour.items():
        times, centres = _annotations(nusc, token)
        before = times < row["onset_timestamp"]
        assert before.sum() >= 3
        np.testing.assert_array_equal(centres[before], np.broadcast_to(centres[0],
                                                                      centres[before].shape))
        later = times > row["onset_timestamp"] + 1_000_000
        assert later.any()
        assert np.linalg.norm(centres[later][0] - centres[0]) > 0.3


@pytest.fixture(scope="module")
def stop_and_go(tmp_path_factory: pytest.TempPathFactory):
    root = generate(tmp_path_factory.mktemp("stopgo") / "root", STOP_AND_GO, progress=False)
    return root, *_load(root, STOP_AND_GO)


def test_stop_and_go_walkers_start_several_times_each_after_a_standstill(stop_and_go) -> None:
    _, nusc, behaviour = stop_and_go
    starts = [len(row["initiations"]) for row in behaviour.values()]
    assert all(row["behaviour"] == "stop_and_go" for row in behaviour.values())
    assert min(starts) >= 1 and sum(starts) >= 2 * len(starts)
    checked = 0
    for token, row in behaviour.items():
        times, centres = _annotations(nusc, token)
        for start in row["initiations"]:
            cue, onset = start["cue_timestamp"], start["onset_timestamp"]
            assert onset - cue == pytest.approx(5e5, abs=1)
            # Still from before the cue to the onset (no position noise in this world) ...
            still = (times >= cue - 300_000) & (times <= onset)
            later = (times > onset + 1_200_000) & (times < onset + 1_800_000)
            if not still.any() or not later.any():
                continue  # that start is outside the annotated window
            np.testing.assert_array_equal(centres[still],
                                          np.broadcast_to(centres[still][0],
                                                          centres[still].shape))
            # ... and walking again soon after it.
            assert np.linalg.norm(centres[later][0] - centres[still][0]) > 0.3
            checked += 1
    assert checked >= len(behaviour)


def _pose_tracks(root: Path, nusc) -> dict[tuple[str, str], tuple[np.ndarray, np.ndarray]]:
    """(instance, channel) -> ((n,) image timestamps, us; (n, 17, 3) joints), time order."""
    table = pq.read_table(root / INITIATIONS.version / JOINTS_FILE)
    joints = np.asarray(table.column("joints").to_pylist(), dtype=np.float64)
    tracks: dict[tuple[str, str], list] = {}
    for sd, inst, j in zip(table.column("sample_data_token").to_pylist(),
                           table.column("instance_token").to_pylist(), joints, strict=True):
        record = nusc.get("sample_data", sd)
        tracks.setdefault((inst, record["channel"]), []).append((record["timestamp"], j))
    out = {}
    for key, rows in tracks.items():
        rows.sort(key=lambda r: r[0])
        out[key] = (np.array([r[0] for r in rows]), np.stack([r[1] for r in rows]))
    return out


def _normalised_pose(joints: np.ndarray) -> np.ndarray:
    """(n, 17, 3) pixel joints -> (n, 17, 2) relative to the hip midpoint, in figure heights."""
    hips = joints[:, [11, 12], :2].mean(axis=1, keepdims=True)
    height = joints[:, [15, 16], 1].mean(axis=1) - joints[:, 0, 1]
    return (joints[..., :2] - hips) / height[:, None, None]


def test_rendered_body_cue_precedes_onset_by_the_lead(sharp) -> None:
    root, nusc, behaviour = sharp
    lead_us = INITIATIONS.cue_lead_s * 1e6
    checked = 0
    for (token, _), (times, joints) in _pose_tracks(root, nusc).items():
        cue, onset = behaviour[token]["cue_timestamp"], behaviour[token]["onset_timestamp"]
        window = (times >= cue - 600_000) & (times <= onset)
        height_px = joints[:, [15, 16], 1].mean(axis=1) - joints[:, 0, 1]
        if window.sum() < 12 or not (joints[window, :, 2] == 1).all() \
                or height_px[window].min() < 25:
            continue  # not fully in this camera, or too small to measure a pose
        t, pose = times[window], _normalised_pose(joints[window])
        reference = pose[np.flatnonzero(t <= cue)[-1]]
        change = np.abs(pose - reference).max(axis=(1, 2))
        assert change[t <= cue - 100_000].max() < 0.01  # idle sway only
        first = t[np.flatnonzero(change > 0.015)[0]]
        assert cue <= first <= onset - 0.5 * lead_us
        assert change[-1] > 0.04
        checked += 1
    assert checked >= 2


def test_smoothing_moves_annotations_before_the_body(sharp, smoothed) -> None:
    _, nusc_sharp, behaviour = sharp
    _, nusc_smooth, behaviour_smooth = smoothed
    assert behaviour_smooth == behaviour  # the same people: smoothing changes annotations only
    for token, row in behaviour.items():
        onset = row["onset_timestamp"]
        times, sharp_centres = _annotations(nusc_sharp, token)
        _, smooth_centres = _annotations(nusc_smooth, token)
        last_before = np.flatnonzero(times < onset)[-1]
        assert onset - times[last_before] <= 500_000 + 10_000
        assert np.linalg.norm(sharp_centres[last_before] - sharp_centres[0]) == 0.0
        assert np.linalg.norm(smooth_centres[last_before] - smooth_centres[0]) > 0.005

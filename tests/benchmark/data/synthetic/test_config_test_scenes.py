"""Added test scenes (``SynthConfig.test_scenes``): they come after the one-in-four world, and
that world's train/val scenes stay exactly as they were, in the dataroot and in the built
train and val splits."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from benchmark.data.format import open_dataset
from benchmark.data.nuscenes import build
from benchmark.data.synthetic import DEFAULT_CONFIG, SynthConfig, SynthConfigError, generate
from benchmark.data.synthetic.names import scene_names

#: 3 scenes drawn one in four (2 train/val, 1 test) ...
BASE = SynthConfig(scenes=3, scene_duration_s=6.0, image_width=320, image_height=180,
                   pedestrians_per_scene=6)
#: ... and the same with two test scenes added.
MORE = BASE.with_options(test_scenes=3)


def test_added_test_scenes_follow_the_one_in_four_world() -> None:
    base, more = scene_names(20, 0), scene_names(20, 0, test_scenes=19)
    assert more[:20] == base
    assert [split for _, split in more[20:]] == ["val"] * 14
    assert len({name for name, _ in more}) == 34
    assert scene_names(20, 0, test_scenes=5) == base


def test_the_default_world_has_19_test_scenes_after_todays_20() -> None:
    names = scene_names(DEFAULT_CONFIG.scenes, DEFAULT_CONFIG.seed, DEFAULT_CONFIG.test_scenes)
    assert (DEFAULT_CONFIG.scenes, DEFAULT_CONFIG.test_scenes, len(names)) == (20, 19, 34)
    assert sum(split == "val" for _, split in names) == 19
    assert names[:20] == scene_names(20, 0)


@pytest.mark.parametrize(
    ("changes", "test_scenes"),
    [
        pytest.param({"scenes": 4}, None, id="other-scenes-one-in-four"),
        pytest.param({"scenes": DEFAULT_CONFIG.scenes}, 19, id="same-scenes-keep-count"),
        pytest.param({"scenes": 4, "test_scenes": 3}, 3, id="both-named"),
        pytest.param({"seed": 2}, 19, id="other-knob"),
    ],
)
def test_a_new_scene_count_returns_to_one_test_scene_in_four(changes, test_scenes) -> None:
    assert DEFAULT_CONFIG.with_options(**changes).test_scenes == test_scenes


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        pytest.param({"test_scenes": 4}, "from 5 \\(the test scenes of a 20-scene world\\)",
                     id="fewer-than-its-own"),
        pytest.param({"test_scenes": 151}, "to 150", id="more-than-val-names"),
        pytest.param({"test_scenes": 2.5}, "got 2.5", id="not-an-integer"),
    ],
)
def test_bad_test_scene_counts_are_refused(changes, message) -> None:
    with pytest.raises(SynthConfigError, match=f"^test_scenes must be an integer .*{message}"):
        DEFAULT_CONFIG.with_options(**changes)


def test_a_config_recorded_without_test_scenes_reads_as_one_in_four() -> None:
    payload = BASE.to_dict()
    assert payload["test_scenes"] is None
    del payload["test_scenes"]
    assert SynthConfig.from_dict(payload) == BASE
    assert SynthConfig.from_dict(MORE.to_dict()) == MORE


@pytest.fixture(scope="module")
def worlds(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Path]]:
    out = {}
    for label, config in (("base", BASE), ("more", MORE)):
        folder = tmp_path_factory.mktemp(label)
        root = generate(folder / "root", config, progress=False)
        build(root, config.version, folder / "ds", name=label, progress=False,
              pose_backend="oracle")
        out[label] = (root, folder / "ds")
    return out


def _records(root: Path) -> dict[str, list[str]]:
    tables = sorted((root / BASE.version).glob("*.json"))
    return {p.stem: [json.dumps(r, sort_keys=True) for r in json.loads(p.read_text())]
            for p in tables if p.stem != "synthetic_config"}


@pytest.mark.integration
def test_adding_test_scenes_changes_no_record_or_image_of_the_world(worlds) -> None:
    (base, _), (more, _) = worlds["base"], worlds["more"]
    old, new = _records(base), _records(more)
    assert [r["name"] for r in map(json.loads, new["scene"])][:3] == \
        [name for name, _ in scene_names(3, 0)]
    assert len(new["scene"]) == 5
    for table, records in old.items():
        if table != "map":  # the map lists every log
            assert set(records) <= set(new[table]), table
    images = sorted(p.relative_to(base) for p in base.glob("s*/*/*.jpg"))
    assert images and all((more / p).read_bytes() == (base / p).read_bytes() for p in images)


def _same_order(a: np.ndarray, b: np.ndarray) -> bool:
    """True if ``b`` is ``a`` relabelled by an increasing map."""
    return np.array_equal(np.unique(a, return_inverse=True)[1],
                          np.unique(b, return_inverse=True)[1])


@pytest.mark.integration
def test_train_and_val_splits_hold_the_same_data(worlds) -> None:
    """Values are byte-identical row for row; ids and crop rows are numbered over all scenes
    in name order, so the added test scenes (val names fall among train names) shift them,
    keeping their order: what a training run reads, and in which order, is the same."""
    (_, base_path), (_, more_path) = worlds["base"], worlds["more"]
    base, more = open_dataset(base_path), open_dataset(more_path)
    tracks = [d.table("tracks").set_index("track_id") for d in (base, more)]
    for name in ("train", "val"):
        old, new = base.split(name), more.split(name)
        assert len(old) == len(new) > 0
        assert old.history.tobytes() == new.history.tobytes()
        assert old.future.tobytes() == new.future.tobytes()
        for gather in ("crops_for", "keypoints_for", "views_for"):
            assert getattr(base, gather)(old.crop_index).tobytes() == \
                getattr(more, gather)(new.crop_index).tobytes(), (name, gather)
        for ids in ("crop_index", "instance_ids", "track_ids", "pedestrian_ids"):
            assert _same_order(getattr(old, ids), getattr(new, ids)), (name, ids)
        rows = [t.loc[np.unique(s.track_ids)].reset_index(drop=True)
                for t, s in zip(tracks, (old, new), strict=True)]
        assert rows[0].equals(rows[1]), name
    counts = [json.loads((d / "manifest.json").read_text())["counts"]
              for d in (base_path, more_path)]
    assert counts[1]["test"] > counts[0]["test"] > 0


@pytest.mark.parametrize(
    ("args", "counts"),
    [
        pytest.param([], (20, 19), id="default-world"),
        pytest.param(["--scenes", "3"], (3, None), id="other-scenes"),
        pytest.param(["--scenes", "3", "--test-scenes", "2"], (3, 2), id="both"),
        pytest.param(["--test-scenes", "25"], (20, 25), id="test-scenes"),
    ],
)
def test_synth_passes_the_scene_counts_on(monkeypatch, capsys, tmp_path, args, counts) -> None:
    import benchmark.data.synthetic as synthetic
    from benchmark.cli import main

    seen = []
    monkeypatch.setattr(synthetic, "generate", lambda out, config, **_: seen.append(config) or out)
    assert main(["--no-progress", "synth", "--out", str(tmp_path / "root"), *args]) == 0
    assert (seen[0].scenes, seen[0].test_scenes) == counts
    capsys.readouterr()

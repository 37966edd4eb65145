"""Generating a synthetic dataroot: option checks, determinism across seeds and worker
counts, resuming an interrupted run, and refusing to overwrite what is not ours."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from benchmark.data.synthetic import DEFAULT_CONFIG, SynthConfig, SynthConfigError, generate
from benchmark.data.synthetic import dataroot as generate_module
from benchmark.errors import DatasetError, PedbenchError

TINY = SynthConfig(scenes=2, scene_duration_s=6.0, image_width=160, image_height=90,
                   pedestrians_per_scene=3)


def _digests(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    root = generate(tmp_path_factory.mktemp("ref") / "root", TINY, workers=1, progress=False)
    return _digests(root)


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"scenes": -1}, "scenes"),
        ({"scenes": 0}, "scenes"),
        ({"scenes": 851}, "scenes"),
        ({"image_width": 0}, "image_width"),
        ({"image_height": 0}, "image_height"),
        ({"keyframe_hz": 7.0}, "keyframe_hz"),
        ({"smoothing_s": -0.5}, "smoothing_s"),
        ({"cue_lead_s": -0.1}, "cue_lead_s"),
        ({"position_noise_m": -0.01}, "position_noise_m"),
        ({"pedestrians_per_scene": 0}, "pedestrians_per_scene"),
        ({"behaviour_weights": (("flying", 1.0),)}, "behaviour_weights"),
        ({"version": "../up"}, "version"),
    ],
    ids=lambda v: str(v) if isinstance(v, str) else "-".join(map(str, v)),
)
def test_bad_options_raise_one_clear_error(changes: dict, field: str) -> None:
    with pytest.raises(SynthConfigError, match=field) as caught:
        DEFAULT_CONFIG.with_options(**changes)
    assert isinstance(caught.value, PedbenchError)


def test_default_config_round_trips_and_names_its_generator() -> None:
    payload = DEFAULT_CONFIG.to_dict()
    assert payload["generator_version"] >= 1
    assert SynthConfig.from_dict(payload) == DEFAULT_CONFIG
    with pytest.raises(SynthConfigError, match="unknown"):
        SynthConfig.from_dict({**payload, "colour": "red"})


def test_workers_must_be_positive(tmp_path: Path) -> None:
    with pytest.raises(SynthConfigError, match="workers"):
        generate(tmp_path / "root", TINY, workers=0, progress=False)


def test_same_seed_gives_identical_bytes_for_any_worker_count(
    tmp_path: Path, reference: dict[str, str]
) -> None:
    root = generate(tmp_path / "root", TINY, workers=2, progress=False)
    assert _digests(root) == reference
    assert len([k for k in reference if k.endswith(".jpg")]) > 400


def test_another_seed_gives_another_world(tmp_path: Path, reference: dict[str, str]) -> None:
    other = _digests(generate(tmp_path / "root", TINY.with_options(seed=1), progress=False))
    for table in ("sample_annotation", "ego_pose", "scene"):
        name = f"{TINY.version}/{table}.json"
        assert other[name] != reference[name]
    def images(digests: dict[str, str]) -> set[str]:
        return {v for k, v in digests.items() if k.endswith(".jpg")}

    assert not images(other) & images(reference)


def test_interrupted_run_resumes_without_redoing_finished_scenes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, reference: dict[str, str]
) -> None:
    rendered: list[int] = []
    real = generate_module.generate_scene

    def failing_second(config, index, name, root, scenery):
        if index == 1 and not rendered.count(-1):
            rendered.append(-1)
            raise KeyboardInterrupt
        rendered.append(index)
        return real(config, index, name, root, scenery)

    monkeypatch.setattr(generate_module, "generate_scene", failing_second)
    out = tmp_path / "root"
    with pytest.raises(KeyboardInterrupt):
        generate(out, TINY, progress=False)
    assert not out.exists()  # nothing under the final name until complete
    generate(out, TINY, progress=False)
    assert rendered == [0, -1, 1]
    assert _digests(out) == reference
    assert not list(tmp_path.glob(".root.partial*"))


def test_existing_dataroot_is_reused_or_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = generate(tmp_path / "root", TINY.with_options(scenes=1), progress=False)

    def no_rendering(*args, **kwargs):
        raise AssertionError("a complete dataroot was rendered again")

    monkeypatch.setattr(generate_module, "generate_scene", no_rendering)
    assert generate(out, TINY.with_options(scenes=1), progress=False) == out
    with pytest.raises(DatasetError, match="other options"):
        generate(out, TINY.with_options(scenes=1, seed=9), progress=False)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match="not an empty folder"):
        generate(foreign, TINY, progress=False)


def test_every_file_of_a_generated_dataroot_is_one_its_layout_names(tmp_path: Path) -> None:
    """What lets a stale default dataroot be replaced: nothing generate writes counts as a
    user's file, and a user's file does."""
    from benchmark.replacing import foreign_files

    config = TINY.with_options(scenes=1)
    out = generate(tmp_path / "root", config, progress=False)
    written = generate_module.written_files(out, config.version)
    assert foreign_files(out, written) == []
    assert len(written) == sum(1 for p in out.rglob("*") if p.is_file())
    (out / "samples" / "notes.txt").write_text("mine")
    assert foreign_files(out, written) == ["samples/notes.txt"]

"""Finding datasets, and the embedded default built on first use and reused after."""

from __future__ import annotations

import json

import pytest

import benchmark.data.synthetic as synthetic
from benchmark import paths
from benchmark.data import catalog
from benchmark.errors import DatasetError, PedbenchError
from tests.helpers import write_tiny_dataset


@pytest.fixture()
def small_default(monkeypatch, tmp_path):
    monkeypatch.setenv("PEDBENCH_HOME", str(tmp_path / "home"))
    monkeypatch.delenv(catalog.NO_DEFAULT_BUILD_ENV, raising=False)
    tiny = synthetic.DEFAULT_CONFIG.with_options(scenes=2, pedestrians_per_scene=5,
                                                 image_width=320, image_height=180)
    monkeypatch.setattr(synthetic, "DEFAULT_CONFIG", tiny)
    calls = []
    real = synthetic.generate
    monkeypatch.setattr(synthetic, "generate", lambda *a, **k: calls.append(a) or real(*a, **k))
    return calls


@pytest.mark.integration
def test_default_is_built_once_with_a_notice_then_reused(small_default, capsys):
    first = catalog.resolve_dataset(None, progress=False)
    assert "first use" in capsys.readouterr().err
    assert first.path == paths.datasets_dir() / "synthetic" and first.name == "synthetic"
    again = catalog.resolve_dataset("synthetic", progress=False)
    assert again.fingerprint == first.fingerprint
    assert len(small_default) == 1 and capsys.readouterr().err == ""


def test_names_and_folders_resolve_and_unknown_names_list_the_cache(monkeypatch, tmp_path):
    monkeypatch.setenv("PEDBENCH_HOME", str(tmp_path / "home"))
    write_tiny_dataset(paths.datasets_dir() / "tiny", crop_size=None)
    assert catalog.resolve_dataset("tiny").name == "tiny"
    assert catalog.resolve_dataset(str(paths.datasets_dir() / "tiny")).name == "tiny"
    with pytest.raises(DatasetError, match=r"'tinny'.*cached in .*: tiny"):
        catalog.resolve_dataset("tinny")


def test_tests_never_build_the_default_by_accident(monkeypatch, tmp_path):
    monkeypatch.setenv("PEDBENCH_HOME", str(tmp_path / "home"))
    monkeypatch.setenv(catalog.NO_DEFAULT_BUILD_ENV, "1")
    with pytest.raises(DatasetError, match="not built"):
        catalog.resolve_dataset(None)


@pytest.mark.integration
def test_a_default_from_another_pedbench_version_is_rebuilt(small_default, capsys):
    """A cached default made by an older generator (another world) is not reused: the
    records of today's leaderboard are on today's world."""
    first = catalog.resolve_dataset(None, progress=False)
    manifest = first.path / "manifest.json"
    payload = json.loads(manifest.read_text())
    payload["source"]["synthetic_config"]["generator_version"] -= 1
    manifest.write_text(json.dumps(payload))
    config = paths.dataroots_dir() / "synthetic" / synthetic.DEFAULT_CONFIG.version / \
        "synthetic_config.json"
    old = json.loads(config.read_text())
    config.write_text(json.dumps({**old, "generator_version": old["generator_version"] - 1}))
    capsys.readouterr()
    again = catalog.resolve_dataset(None, progress=False)
    assert "another pedbench version" in capsys.readouterr().err
    assert len(small_default) == 2  # the old dataroot was regenerated too
    assert again.fingerprint == first.fingerprint


@pytest.fixture()
def fake_default_build(monkeypatch, tmp_path):
    """The default's generation and build, replaced by a tiny dataset (records each call)."""
    import benchmark.data.nuscenes as nuscenes

    monkeypatch.setenv("PEDBENCH_HOME", str(tmp_path / "home"))
    monkeypatch.delenv(catalog.NO_DEFAULT_BUILD_ENV, raising=False)
    calls = []

    def generate(dataroot, config, **kwargs):
        calls.append(("generate", dataroot))
        (dataroot / config.version).mkdir(parents=True)

    def build(dataroot, version, out, **kwargs):
        calls.append(("build", out))
        return catalog.open_dataset(write_tiny_dataset(out, crop_size=None, name="synthetic"))

    monkeypatch.setattr(synthetic, "generate", generate)
    monkeypatch.setattr(nuscenes, "build", build)
    return calls


def test_the_default_builds_into_symlinked_cache_folders(fake_default_build, tmp_path):
    """$PEDBENCH_HOME/datasets and dataroots on another disk, reached by links, keep working."""
    disk = tmp_path / "other-disk"
    (tmp_path / "home").mkdir()
    for folder in ("datasets", "dataroots"):
        (disk / folder).mkdir(parents=True)
        (tmp_path / "home" / folder).symlink_to(disk / folder)
    dataset = catalog.resolve_dataset(None, progress=False)
    assert dataset.path == paths.datasets_dir() / "synthetic"
    assert (disk / "datasets" / "synthetic" / "manifest.json").is_file()
    assert (disk / "dataroots" / "synthetic").is_dir()
    assert [kind for kind, _ in fake_default_build] == ["generate", "build"]


def test_a_link_out_of_the_datasets_folder_is_never_replaced(fake_default_build, tmp_path):
    """An out-of-date default behind a link to the user's own folder: refused, not removed."""
    users = write_tiny_dataset(tmp_path / "users-data", crop_size=None, name="synthetic")
    paths.datasets_dir().mkdir(parents=True)
    (paths.datasets_dir() / "synthetic").symlink_to(users)
    with pytest.raises(PedbenchError, match=r"default dataset's folder .* lies outside .*"
                                            r"datasets \(it resolves to .*users-data\)"):
        catalog.resolve_dataset(None, progress=False)
    assert (users / "manifest.json").is_file() and fake_default_build == []


def _old_dataroot(files: dict[str, str]):
    """A default dataroot of another pedbench version holding ``files`` (path -> text)."""
    version = synthetic.DEFAULT_CONFIG.version
    root = paths.dataroots_dir() / "synthetic"
    layout = {f"{version}/synthetic_config.json": '{"old": true}',
              f"{version}/sample_data.json": json.dumps([{"filename": "samples/CAM/a.jpg"}]),
              f"{version}/map.json": json.dumps([{"filename": "maps/m.png"}]),
              "samples/CAM/a.jpg": "jpg", "maps/m.png": "png", **files}
    for rel, text in layout.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    return root


def test_an_old_default_dataroot_holding_a_users_file_is_refused_naming_it(fake_default_build,
                                                                           capsys):
    root = _old_dataroot({"NOTES.txt": "mine", "samples/CAM/b.jpg": "theirs"})
    with pytest.raises(DatasetError, match=r"^default dataroot .*synthetic holds 2 file\(s\) "
                                           r"pedbench did not write there \(NOTES\.txt, "
                                           r"samples/CAM/b\.jpg\); replacing the folder would "
                                           r"delete them"):
        catalog.resolve_dataset(None, progress=False)
    assert (root / "NOTES.txt").read_text() == "mine" and fake_default_build == []
    assert capsys.readouterr().err == ""  # refused before the notice of work


def test_an_old_default_dataroot_of_pedbench_files_only_is_regenerated(fake_default_build):
    root = _old_dataroot({})
    catalog.resolve_dataset(None, progress=False)
    assert [kind for kind, _ in fake_default_build] == ["generate", "build"]
    assert not (root / "maps").exists()

"""The table reader: streaming, joins, chain order and the errors that name table, field, path."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from benchmark.data.nuscenes import jsontable
from benchmark.data.nuscenes.jsontable import read_table
from benchmark.data.nuscenes.tables import NuScenesTables
from benchmark.errors import DatasetError
from tests.benchmark.data.nuscenes.test_tables_dataroot import VERSION, write_dataroot


@pytest.fixture(scope="module")
def pristine(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataroot(tmp_path_factory.mktemp("tables-dataroot"))


@pytest.fixture
def dataroot(pristine: Path, tmp_path: Path) -> Path:
    """A private copy of the tables (images are not needed to read tables)."""
    (tmp_path / VERSION).mkdir()
    for path in (pristine / VERSION).iterdir():
        shutil.copy(path, tmp_path / VERSION / path.name)
    return tmp_path


def edit(dataroot: Path, table: str, change) -> None:
    path = dataroot / VERSION / f"{table}.json"
    rows = json.loads(path.read_text())
    change(rows)
    path.write_text(json.dumps(rows))


def test_streaming_reader_across_chunk_boundaries(tmp_path: Path, monkeypatch) -> None:
    rows = [{"token": f"t{i}", "v": [i, i + 0.5], "s": "x" * (i % 7)} for i in range(500)]
    path = tmp_path / "t.json"
    path.write_text(json.dumps(rows, indent=3))
    monkeypatch.setattr(jsontable, "_CHUNK_CHARS", 37)
    cols = read_table(path, ["token", "v"], lambda r: r["v"][0] % 2 == 0)
    assert cols["token"] == [f"t{i}" for i in range(0, 500, 2)]
    assert cols["v"][3] == [6, 6.5]


def test_streaming_reader_reports_a_truncated_file(tmp_path: Path) -> None:
    path = tmp_path / "sample.json"
    path.write_text(json.dumps([{"token": "a"}, {"token": "b"}])[:-8])
    with pytest.raises(DatasetError, match=r"sample\.json.*'sample'.*truncated"):
        read_table(path, ["token"])


def test_loads_only_what_it_needs(dataroot: Path) -> None:
    for unused in ("attribute", "visibility", "log", "map"):
        (dataroot / VERSION / f"{unused}.json").unlink()
    tables = NuScenesTables.load(dataroot, VERSION)
    assert sorted(tables.table_sha256) == sorted(
        ["category", "instance", "sensor", "calibrated_sensor", "scene", "sample",
         "sample_annotation", "sample_data", "ego_pose"])
    assert set(tables.cameras["channel"]) == {"CAM_FRONT", "CAM_FRONT_LEFT"}


def test_chain_order_not_file_order(dataroot: Path) -> None:
    expected = NuScenesTables.load(dataroot, VERSION)
    edit(dataroot, "sample_annotation", lambda rows: rows.reverse())
    edit(dataroot, "sample_data", lambda rows: rows.reverse())
    again = NuScenesTables.load(dataroot, VERSION)
    assert again.annotations["token"].tolist() == expected.annotations["token"].tolist()
    assert again.cameras["token"].tolist() == expected.cameras["token"].tolist()


def test_missing_version_folder(dataroot: Path) -> None:
    with pytest.raises(DatasetError, match=r"v1\.0-mini.*versions found: v1\.0-trainval"):
        NuScenesTables.load(dataroot, "v1.0-mini")


def test_missing_table(dataroot: Path) -> None:
    (dataroot / VERSION / "ego_pose.json").unlink()
    with pytest.raises(DatasetError, match=r"ego_pose\.json: the nuScenes table 'ego_pose' is "
                                           r"missing"):
        NuScenesTables.load(dataroot, VERSION)


def test_missing_field(dataroot: Path) -> None:
    edit(dataroot, "sample_data", lambda rows: rows[5].pop("filename"))
    with pytest.raises(DatasetError, match=r"sample_data\.json: record 5 .*table 'sample_data' "
                                           r"has no field 'filename'"):
        NuScenesTables.load(dataroot, VERSION)


def test_malformed_field(dataroot: Path) -> None:
    edit(dataroot, "sample_annotation", lambda rows: rows[0].update(size=[1.0, 2.0]))
    with pytest.raises(DatasetError, match=r"sample_annotation\.json: field 'size' must hold 3"):
        NuScenesTables.load(dataroot, VERSION)


@pytest.mark.parametrize(("table", "field", "value", "shown"), [
    ("sample_annotation", "translation", [float("nan"), 1.0, 0.0], r"\[nan, 1\.0, 0\.0\]"),
    ("sample_annotation", "size", [0.6, float("inf"), 1.7], r"\[0\.6, inf, 1\.7\]"),
    ("ego_pose", "translation", [1e300, 0.0, 0.0], r"\[1e\+300, 0\.0, 0\.0\]"),
    ("calibrated_sensor", "rotation", [1.0, 0.0, 0.0, float("-inf")],
     r"\[1\.0, 0\.0, 0\.0, -inf\]"),
])
def test_non_finite_or_huge_numbers_are_refused_naming_the_record(dataroot: Path, table,
                                                                  field, value, shown) -> None:
    tokens = []

    def change(rows):
        rows[0][field] = value
        tokens.append(rows[0]["token"])

    edit(dataroot, table, change)
    with pytest.raises(DatasetError, match=rf"{table}\.json: record '{tokens[0]}' of table "
                                           rf"'{table}' has {field} {shown}; expected finite "
                                           r"numbers within 1e\+06"):
        NuScenesTables.load(dataroot, VERSION)


def test_repeated_token(dataroot: Path) -> None:
    edit(dataroot, "sample", lambda rows: rows.append(dict(rows[3])))
    with pytest.raises(DatasetError, match=r"sample\.json: token .* appears twice in table "
                                           r"'sample'"):
        NuScenesTables.load(dataroot, VERSION)


def test_dangling_reference(dataroot: Path) -> None:
    edit(dataroot, "sample_data", lambda rows: rows[0].update(ego_pose_token="nope"))
    with pytest.raises(DatasetError, match=r"sample_data\.json: field 'ego_pose_token' refers to "
                                           r"ego_pose 'nope'"):
        NuScenesTables.load(dataroot, VERSION)


def test_broken_annotation_chain(dataroot: Path) -> None:
    def cut(rows):
        ped = next(r for r in rows if r["next"])
        ped["next"] = "missing-token"

    edit(dataroot, "sample_annotation", cut)
    with pytest.raises(DatasetError, match=r"sample_annotation\.json: annotation 'missing-token'"):
        NuScenesTables.load(dataroot, VERSION)


def test_broken_camera_chain(dataroot: Path) -> None:
    def unlink(rows):
        cams = [r for r in rows if r["fileformat"] == "jpg"]
        cams[3]["prev"] = ""  # a second head in the middle of a chain
    edit(dataroot, "sample_data", unlink)
    with pytest.raises(DatasetError, match=r"sample_data\.json: record .* disagrees with its "
                                           r"predecessor"):
        NuScenesTables.load(dataroot, VERSION)

"""The one name rule and the containment check that every path pedbench writes passes."""

from __future__ import annotations

import pytest

from benchmark import paths
from benchmark.errors import PedbenchError, ResultError

BAD_NAMES = [
    pytest.param("../../../victim", "contains '/'", id="traversal"),
    pytest.param("/tmp/x", "contains '/'", id="absolute"),
    pytest.param("", "is empty", id="empty"),
    pytest.param("..", "starts with '.'", id="parent"),
    pytest.param(".hidden", "starts with '.'", id="hidden"),
    pytest.param("my set", "contains ' '", id="space"),
    pytest.param("café", "contains 'é'", id="unicode"),
    pytest.param("a\\b", "contains '\\\\'", id="backslash"),
    pytest.param("x" * 101, "has 101 characters", id="too-long"),
    pytest.param(3, "is a int, not a string", id="not-a-string"),
]


@pytest.mark.parametrize("value, problem", BAD_NAMES)
def test_a_name_that_cannot_be_a_file_name_is_refused_naming_what_and_why(value, problem):
    assert paths.name_problem(value) == problem
    with pytest.raises(PedbenchError) as caught:
        paths.check_name(value, f"predictor name {value!r} from distribution 'evil 1.0'")
    message = str(caught.value)
    assert message.startswith(f"predictor name {value!r} from distribution 'evil 1.0' cannot")
    assert f"it {problem}; rename it using only letters, digits" in message


@pytest.mark.parametrize("value", ["dipa", "app_net", "eth-ucy-zara1", "v1.0+b", "-x", "x" * 100])
def test_valid_names_pass_unchanged(value):
    assert paths.check_name(value, "name") == value
    assert paths.derive_name(value, "dataset") == value


def test_check_name_raises_the_callers_error_with_its_fix():
    with pytest.raises(ResultError, match=r"^dataset name '\.\.' cannot .*; rebuild it$"):
        paths.check_name("..", "dataset name '..'", fix="rebuild it", error=ResultError)


@pytest.mark.parametrize("text, derived", [
    ("my set", "my-set"),
    ("café crème", "cafe-creme"),
    ("../../../victim", "victim"),
    ("/tmp/x", "tmp-x"),
    (".hidden set ", "hidden-set"),
    ("数据", "dataset"),
    ("", "dataset"),
    ("a b" * 60, ("a-b" * 60)[:100]),
])
def test_derived_names_are_valid(text, derived):
    assert paths.derive_name(text, "dataset") == derived
    assert paths.name_problem(derived) is None


def test_inside_accepts_a_path_in_the_folder_and_returns_it_as_given(tmp_path):
    path = tmp_path / "results" / "synthetic" / "cv.json"
    assert paths.inside(tmp_path / "results", path, "record") == path


@pytest.mark.parametrize("rel", ["../victim", "a/../../victim", "."])
def test_inside_refuses_a_path_that_leads_out_of_the_folder(tmp_path, rel):
    root = tmp_path / "root"
    root.mkdir()
    with pytest.raises(PedbenchError, match=r"^record .* lies outside .*root"):
        paths.inside(root, root / rel, "record")


def test_inside_refuses_an_absolute_path_elsewhere(tmp_path):
    with pytest.raises(PedbenchError, match="lies outside"):
        paths.inside(tmp_path / "root", "/tmp/x", "record")


def test_inside_follows_a_link_that_leads_out_of_the_folder(tmp_path):
    root, elsewhere = tmp_path / "root", tmp_path / "elsewhere"
    root.mkdir()
    elsewhere.mkdir()
    (root / "link").symlink_to(elsewhere)
    with pytest.raises(PedbenchError, match=r"resolves to .*elsewhere/x\); .*remove the link"):
        paths.inside(root, root / "link" / "x", "checkpoint folder")


def test_inside_accepts_a_symlinked_folder(tmp_path):
    """A user's cache folder on another disk, reached by a link, keeps working."""
    disk = tmp_path / "other-disk"
    disk.mkdir()
    (tmp_path / "home").mkdir()
    (tmp_path / "home" / "datasets").symlink_to(disk)
    root = tmp_path / "home" / "datasets"
    assert paths.inside(root, root / "synthetic", "dataset") == root / "synthetic"


def test_inside_names_a_symlink_loop_in_one_sentence(tmp_path):
    (tmp_path / "a").symlink_to(tmp_path / "b")
    (tmp_path / "b").symlink_to(tmp_path / "a")
    with pytest.raises(PedbenchError, match=r"^record .*a/x cannot be resolved \(.*loop"):
        paths.inside(tmp_path, tmp_path / "a" / "x", "record")


def _link(tmp_path, kind):
    """A link ``out.png`` in ``tmp_path/figures`` of ``kind``: a loop, to nothing, to a file
    outside its folder, to a folder."""
    folder, elsewhere = tmp_path / "figures", tmp_path / "elsewhere"
    folder.mkdir()
    elsewhere.mkdir()
    link = folder / "out.png"
    target = {"loop": link, "missing": folder / "gone.png",
              "outside": elsewhere / "theirs.png", "folder": folder / "sub"}[kind]
    if kind == "outside":
        target.write_bytes(b"theirs")
    if kind == "folder":
        target.mkdir()
    link.symlink_to(target)
    return link


@pytest.mark.parametrize("kind, message", [
    ("loop", r"^--out .*out\.png is a symbolic link that leads nowhere \(a link loop or a "
             r"missing target\); remove or fix the link"),
    ("missing", r"^--out .*out\.png is a symbolic link that leads nowhere"),
    ("outside", r"^--out .*out\.png lies outside .*figures \(it resolves to .*theirs\.png\); "
                r"pedbench writes only inside that folder"),
    ("folder", r"^--out .*out\.png is a link to the folder .*sub; name the file to write"),
])
def test_a_file_path_that_is_a_bad_link_is_one_sentence(tmp_path, kind, message):
    link = _link(tmp_path, kind)
    with pytest.raises(PedbenchError, match=message):
        paths.file_path(link, "--out")
    assert link.is_symlink()


def test_a_file_path_that_is_a_link_in_its_folder_is_written_through(tmp_path):
    (tmp_path / "mine.png").write_bytes(b"old")
    (tmp_path / "out.png").symlink_to("mine.png")
    assert paths.file_path(tmp_path / "out.png", "--out") == tmp_path.resolve() / "mine.png"

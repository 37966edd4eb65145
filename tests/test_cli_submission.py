"""`pedbench submit`, `validate` and `leaderboard --submissions` end to end: exit status, one
sentence per refusal, and a leaderboard that lists the refused archives."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import pytest

from benchmark.cli import main
from benchmark.fileio import dumps_json

COMMITTED = Path(__file__).resolve().parents[1] / "leaderboard" / "records"


def _main(capsys, *args: str) -> tuple[int, str, str]:
    code = main(["--no-progress", *args])
    out = capsys.readouterr()
    return code, out.out, out.err


def _edit_record(archive: Path, out: Path, member: str, metric: str, value: float) -> None:
    """``archive`` with one number of ``member`` changed (nothing else made to agree)."""
    with zipfile.ZipFile(archive) as z:
        members = {i.filename: z.read(i) for i in z.infolist()}
    record = json.loads(members[member])
    record["evaluations"]["full"]["metrics"][metric]["1.0"] = value
    members[member] = dumps_json(record).encode()
    with zipfile.ZipFile(out, "w") as z:
        for name, payload in members.items():
            z.writestr(name, payload)


def test_submit_then_validate(capsys, tmp_path):
    out = tmp_path / "cv.zip"
    description = tmp_path / "method.txt"
    description.write_text("Constant velocity from the last two positions.\n")
    code, text, err = _main(capsys, "submit", "--predictor", "cv", "--results", str(COMMITTED),
                            "--out", str(out), "--description-file", str(description))
    assert code == 0, err
    assert f"{out}: cv on synthetic, 1 seed, 3 members" in text
    with zipfile.ZipFile(out) as z:
        info = json.loads(z.read("submission.json"))
    assert info["description"] == "Constant velocity from the last two positions.\n"
    code, text, err = _main(capsys, "validate", str(out))
    assert code == 0, err
    assert text.startswith(f"{out}: valid: cv (pedbench ")


def test_validate_refuses_an_edited_number_in_one_sentence(capsys, tmp_path):
    good, bad = tmp_path / "cv.zip", tmp_path / "bad.zip"
    assert _main(capsys, "submit", "--predictor", "cv", "--results", str(COMMITTED), "--out",
                 str(good))[0] == 0
    _edit_record(good, bad, "records/synthetic/cv.json", "RMS", 0.01)
    code, _, err = _main(capsys, "validate", str(bad))
    assert code == 1
    assert err.startswith(f"pedbench: error: {bad}: records/synthetic/cv.json: "
                          "evaluations.full.metrics.RMS.1.0 is 0.01, but its per-instance "
                          "values give")
    assert len(err.strip().splitlines()) == 1


def test_submit_refuses_both_descriptions(capsys, tmp_path):
    with pytest.raises(SystemExit) as exited:
        main(["submit", "--predictor", "cv", "--out", str(tmp_path / "a.zip"),
              "--description", "x", "--description-file", "y"])
    assert exited.value.code == 2
    assert "not allowed with argument --description" in capsys.readouterr().err


def test_leaderboard_from_submissions_lists_the_refused_one(capsys, tmp_path):
    folder, board = tmp_path / "submissions", tmp_path / "board"
    for name in ("cv", "da"):
        assert _main(capsys, "submit", "--predictor", name, "--results", str(COMMITTED),
                     "--out", str(folder / f"{name}.zip"))[0] == 0
    _edit_record(folder / "da.zip", folder / "da-edited.zip", "records/synthetic/da.json",
                 "RMS", 0.02)
    (folder / "da.zip").unlink()
    code, text, err = _main(capsys, "leaderboard", "--submissions", str(folder), "--out",
                            str(board), "--no-figures")
    assert code == 0, err
    assert err.startswith("pedbench: refused da-edited.zip: records/synthetic/da.json: "
                          "evaluations.full.metrics.RMS.1.0 is 0.02")
    md = (board / "LEADERBOARD.md").read_text()
    assert "| RMS | cv |" in md and "| da |" not in md
    assert "## Refused submissions" in md
    assert "- `da-edited.zip`: records/synthetic/da.json: evaluations.full.metrics.RMS.1.0" in md
    assert "% Refused submission da-edited.zip: records/synthetic/da.json" in \
        (board / "leaderboard.tex").read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["board", "submissions"]
    assert sorted(p.name for p in board.iterdir()) == ["LEADERBOARD.md", "leaderboard.tex"]


def test_leaderboard_with_no_valid_submission_is_an_error(capsys, tmp_path):
    folder = tmp_path / "submissions"
    folder.mkdir()
    (folder / "notes.zip").write_text("not an archive")
    code, _, err = _main(capsys, "leaderboard", "--submissions", str(folder), "--out",
                         str(tmp_path / "board"), "--no-figures")
    assert code == 1
    assert "pedbench: refused notes.zip: not a zip archive made by pedbench submit" in err
    assert "no archive in" in err and "passed validation (1 refused)" in err
    assert not (tmp_path / "board").exists()

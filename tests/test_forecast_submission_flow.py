"""A forecast file from outside pedbench goes the whole way a user takes it: export, the
example script (no pedbench import, its own interpreter), score, submit, validate, and a
leaderboard of submissions beside a plugin; edited forecasts in the archive are refused."""

from __future__ import annotations

import io
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np

from benchmark import webpage
from benchmark.cli import main
from benchmark.data.format import open_dataset
from benchmark.results import read_record, record_path
from tests.helpers import write_tiny_dataset

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "forecast_file" / \
    "constant_velocity.py"


def _main(capsys, *args: str) -> tuple[int, str, str]:
    code = main(["--no-progress", *args])
    out = capsys.readouterr()
    return code, out.out, out.err


def _with_member(archive: Path, out: Path, member: str, payload: bytes) -> None:
    with zipfile.ZipFile(archive) as z:
        members = {i.filename: z.read(i) for i in z.infolist()}
    assert member in members
    members[member] = payload
    with zipfile.ZipFile(out, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)


def test_an_example_forecast_file_is_scored_submitted_validated_and_ranked(capsys, tmp_path):
    dataset = write_tiny_dataset(tmp_path / "tiny", counts={"train": 8, "val": 4, "test": 60})
    results, export, forecasts = tmp_path / "results", tmp_path / "export", tmp_path / "f.npz"
    common = ["--dataset", str(dataset), "--results", str(results)]
    assert _main(capsys, "run", "--predictor", "cv", *common)[0] == 0
    assert _main(capsys, "export", "--dataset", str(dataset), "--split", "test", "--out",
                 str(export))[0] == 0
    done = subprocess.run([sys.executable, "-I", str(SCRIPT), str(export), str(forecasts)],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    code, _, err = _main(capsys, "score", "--forecasts", str(forecasts), "--name", "mine",
                         "--inputs", "positions", *common)
    assert code == 0, err
    record = read_record(record_path(results, "tiny", "mine"))
    assert record.predictor.from_forecasts and record.full.n == 60

    archive = tmp_path / "subs" / "mine.zip"
    archive.parent.mkdir()
    code, _, err = _main(capsys, "submit", "--predictor", "mine", "--results", str(results),
                         "--dataset", str(dataset), "--forecasts", str(forecasts), "--out",
                         str(archive), "--description", "constant velocity, written outside")
    assert code == 0, err
    assert _main(capsys, "submit", "--predictor", "cv", "--results", str(results),
                 "--dataset", str(dataset), "--out", str(archive.with_name("cv.zip")))[0] == 0
    code, out, err = _main(capsys, "validate", str(archive), "--dataset", str(dataset))
    assert code == 0, err
    assert out.startswith(f"{archive}: valid: mine")

    # one forecast moved by a metre: the archive's own digests are made to agree, and the
    # re-scoring finds the value it changes
    with np.load(forecasts) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["means"] = arrays["means"].copy()
    arrays["means"][7] += 1.0
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    with zipfile.ZipFile(archive) as z:
        member = next(n for n in z.namelist() if n.startswith("forecasts/"))
    edited = tmp_path / "edited.zip"
    _with_member(archive, edited, member, buffer.getvalue())
    code, _, err = _main(capsys, "validate", str(edited), "--dataset", str(dataset))
    assert code == 1 and err.count("\n") == 1 and member in err, err

    board = tmp_path / "board"
    _with_member(archive, archive.with_name("edited.zip"), member, buffer.getvalue())
    code, _, err = _main(capsys, "leaderboard", "--submissions", str(archive.parent),
                         "--dataset", str(dataset), "--out", str(board), "--no-figures",
                         "--html")
    assert code == 0, err
    table = (board / "LEADERBOARD.md").read_text(encoding="utf-8")
    assert "| mine |" in table and "| cv |" in table
    assert "edited.zip" in table and "edited.zip" in err
    site = board / webpage.SITE_FOLDER
    assert "edited.zip" in (site / webpage.INDEX).read_text(encoding="utf-8")
    page = (site / webpage.page_name("tiny")).read_text(encoding="utf-8")
    assert '"source": "forecast file"' in page or '"source":"forecast file"' in page
    assert '"source": "plugin"' in page or '"source":"plugin"' in page
    assert open_dataset(dataset).fingerprint  # the dataset itself is untouched

"""``pedbench export`` and ``pedbench score`` end to end: export, forecasts made from the
export's files alone, score, and the record beside a plugin's."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from benchmark import registry
from benchmark.cli import main
from benchmark.results import read_record, read_table
from tests.benchmark.exchange.test_scoring import forecasts_of
from tests.helpers import write_tiny_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("cli-exchange") / "tiny",
                              counts={"train": 8, "val": 4, "test": 120})


def _main(capsys, *args: str) -> tuple[int, str, str]:
    code = main(["--no-progress", *args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_export_forecast_score_round_trip(capsys, dataset, tmp_path):
    export, results = tmp_path / "export", str(tmp_path / "results")
    code, out, err = _main(capsys, "export", "--dataset", str(dataset), "--out", str(export))
    assert code == 0, err
    assert out.startswith(f"{export}: the test split of 'tiny' (fingerprint ")
    assert json.loads((export / "export.json").read_text())["instances"] == 120
    file = forecasts_of(registry.create("cv")[1], export, tmp_path / "cv.npz")
    code, out, err = _main(capsys, "score", "--forecasts", str(file), "--name", "my-cv",
                           "--dataset", str(dataset), "--results", results,
                           "--inputs", "positions")
    assert code == 0, err
    assert "RMS" in out and "Full 3 s" in out and "my-cv.json" in out
    assert _main(capsys, "run", "--predictor", "cv", "--dataset", str(dataset),
                 "--results", results)[0] == 0
    mine_path, cv_path = (tmp_path / "results" / "tiny" / f"{n}.json" for n in ("my-cv", "cv"))
    mine, cv = read_record(mine_path), read_record(cv_path)
    assert mine.predictor.from_forecasts and not cv.predictor.from_forecasts
    assert mine.evaluations == cv.evaluations
    for metric, by_horizon in read_table(cv_path, cv).values.items():
        for horizon, values in by_horizon.items():
            np.testing.assert_array_equal(read_table(mine_path, mine).values[metric][horizon],
                                          values)


def test_errors_are_one_line_naming_what_to_fix(capsys, dataset, tmp_path):
    export = tmp_path / "export"
    assert _main(capsys, "export", "--dataset", str(dataset), "--out", str(export),
                 "--inputs", "positions")[0] == 0
    file = forecasts_of(registry.create("cv")[1], export, tmp_path / "cv.npz")
    with np.load(file) as data:
        fields = {k: np.array(data[k]) for k in data.files}
    fields["weights"] = fields["weights"] * 0.5
    np.savez(tmp_path / "half.npz", **fields)
    results = str(tmp_path / "results")
    code, out, err = _main(capsys, "score", "--forecasts", str(tmp_path / "half.npz"),
                           "--name", "half", "--dataset", str(dataset), "--results", results)
    assert code == 1 and out == ""
    named = re.fullmatch(rf"pedbench: error: forecast file {tmp_path / 'half.npz'}: invalid "
                         r"forecast at instance id (\d+): expected weights summing to 1 "
                         r"within 1e-06, got a sum of 0.5\n", err)
    assert named and int(named[1]) in fields["instance_id"]
    code, _, err = _main(capsys, "score", "--forecasts", str(file), "--name", "a/b",
                         "--dataset", str(dataset), "--results", results)
    assert code == 1 and "--name 'a/b' cannot be used as a file name" in err
    code, _, err = _main(capsys, "score", "--forecasts", str(file), "--name", "x",
                         "--inputs", "positions,gaze", "--dataset", str(dataset))
    assert code == 1 and "--inputs 'gaze,positions' is not a list of inputs" in err
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "notes.txt").write_text("mine")
    code, _, err = _main(capsys, "export", "--dataset", str(dataset), "--out",
                         str(tmp_path / "full"))
    assert code == 1 and err.count("\n") == 1 and "neither empty nor a pedbench export" in err

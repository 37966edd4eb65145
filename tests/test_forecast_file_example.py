"""The example in ``examples/forecast_file`` works as a user of another framework would use
it: it reads an export with numpy and pandas alone, in its own process, and the forecast
file it writes is scored like the built-in ``cv``."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import numpy as np

from benchmark import registry, runner
from benchmark.data.format import open_dataset
from benchmark.exchange.export import export_split
from benchmark.exchange.scoring import score_forecasts
from tests.helpers import write_tiny_dataset

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "forecast_file" / \
    "constant_velocity.py"


def _imported(path: Path) -> set[str]:
    """Top-level names of every module ``path`` imports, at any depth."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names |= {alias.name.partition(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            names.add((node.module or "").partition(".")[0] if not node.level else ".")
    return names


def test_the_example_imports_nothing_of_pedbench():
    imported = _imported(SCRIPT)
    assert imported <= {"__future__", "json", "sys", "pathlib", "numpy", "pandas"}, imported
    assert not imported & {"benchmark", "predictors", "."}


def test_the_example_writes_a_file_that_scores_like_cv(tmp_path):
    dataset = open_dataset(write_tiny_dataset(tmp_path / "tiny", counts={
        "train": 8, "val": 4, "test": 100}))
    export = export_split(dataset, tmp_path / "export", progress=False)
    out = tmp_path / "forecasts.npz"
    done = subprocess.run([sys.executable, "-I", str(SCRIPT), str(export), str(out)],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"{out}: 100 forecasts of 30 steps for dataset 'tiny'"
    record, table = score_forecasts(out, dataset, "example-cv")
    cv = runner.instance_table(runner.score(dataset, registry.create("cv")[1], "cv",
                                            progress=False), dataset)
    for metric, by_horizon in cv.values.items():
        for horizon, values in by_horizon.items():
            np.testing.assert_allclose(table.values[metric][horizon], values, rtol=2e-4,
                                       atol=1e-12)
    assert record.predictor.from_forecasts and record.is_unimodal

"""Time `pedbench score` of a forecast file on the full default test split against scoring
the same forecasts through the plugin path, in the same run.

The forecasts are a 5-mode Gaussian mixture over the 30 future steps (constant velocity at
0.5, 0.75, 1, 1.25 and 1.5 times the last speed, weights 0.1 / 0.2 / 0.4 / 0.2 / 0.1,
isotropic variance growing with time), so every multimodal metric, NLL included, and the
calibration are computed. The file is written once, uncompressed, in export order. Timed:

- the whole `pedbench score` command (read and hash the file, map its ids, validate,
  score, intervals, write the record), as a user runs it, and apart from it
  `score_forecasts` (all but the write) and `results.write_record` (the write, which every
  record's per-instance file costs, plugin or file);
- the plugin path: `runner.score` of a plugin returning the same forecasts, the
  per-instance table and the intervals, as `pedbench run` does them before its write, with
  the plugin's own predict time shown apart.

    PEDBENCH_HOME=... python perf/bench_score.py [--dataset DIR] [--repeats 3]

The default world must be built ($PEDBENCH_HOME/datasets/synthetic); only a temporary
results folder is written.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from benchmark import cli, paths, runner  # noqa: E402
from benchmark.data.format import open_dataset  # noqa: E402
from benchmark.exchange.export import opaque_ids  # noqa: E402
from benchmark.exchange.forecast_file import write_forecast_file  # noqa: E402
from benchmark.exchange.scoring import score_forecasts  # noqa: E402
from benchmark.protocol import Forecast, History  # noqa: E402
from benchmark.results import (  # noqa: E402
    PLUGIN,
    DatasetEntry,
    InstanceTable,
    PredictorEntry,
    Record,
    Runtime,
    record_path,
    write_record,
)
from perf.timing import timed  # noqa: E402

GAINS = np.array([0.5, 0.75, 1.0, 1.25, 1.5])
WEIGHTS = np.array([0.1, 0.2, 0.4, 0.2, 0.1])


class FiveModes:
    """The benchmark's forecasts as a plugin."""

    inputs = frozenset({"positions"})

    def predict(self, history: History) -> Forecast:
        last = history.positions[:, -1]
        velocity = (last - history.positions[:, -2]) / np.diff(history.timestamps[-2:])
        t = history.future_timestamps
        means = last[:, None, None] + GAINS[None, :, None, None] * t[None, None, :, None] \
            * velocity[:, None, None]
        cov = np.zeros((*means.shape, 2))
        cov[..., 0, 0] = cov[..., 1, 1] = 0.01 + 0.1 * t
        return Forecast(means, cov, np.tile(WEIGHTS, (history.batch_size, 1)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", type=Path,
                        default=paths.datasets_dir() / paths.DEFAULT_DATASET)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    dataset = open_dataset(args.dataset)
    test = dataset.split("test")
    ids = opaque_ids(dataset.fingerprint, test.instance_ids)
    order = np.argsort(ids)
    with tempfile.TemporaryDirectory() as tmp:
        file = Path(tmp) / "five.npz"
        history = History(test.history[order], dataset.timestamps, dataset.future_timestamps,
                          None, None, ids[order])
        write_forecast_file(file, ids[order], FiveModes().predict(history))
        results = Path(tmp) / "results"
        command = ["--no-progress", "score", "--forecasts", str(file), "--name", "five-file",
                   "--dataset", str(args.dataset), "--results", str(results)]

        def score_file() -> int:
            with contextlib.redirect_stdout(io.StringIO()):
                return cli.main(command)

        def score_plugin() -> tuple[float, Record, InstanceTable]:
            scores = runner.score(dataset, FiveModes(), "five", progress=False)
            table = runner.instance_table(scores, dataset)
            return scores.predict_s, _plugin_record(scores, table, dataset), table

        command_s, code = timed(score_file, args.repeats)
        file_s, (record, table) = timed(lambda: score_forecasts(file, dataset, "five-file"),
                                        args.repeats)
        plugin_s, (predict_s, _, _) = timed(score_plugin, args.repeats)
        write_s, _ = timed(lambda: write_record(record_path(results, dataset.name, "w"),
                                                record, table), args.repeats)
        size_mb = file.stat().st_size / 1e6
    if code != 0:
        raise SystemExit("pedbench score failed")
    print(f"{len(test)} instances, 5 modes, {len(dataset.future_timestamps)} steps, "
          f"covariances; forecast file {size_mb:.0f} MB; best of {args.repeats}")
    print(f"pedbench score, the whole command:         {command_s:.3f} s")
    print(f"  score_forecasts (read, validate, score): {file_s:.3f} s")
    print(f"  results.write_record:                    {write_s:.3f} s")
    print(f"plugin path, same forecasts, no write:     {plugin_s:.3f} s, of which predict "
          f"{predict_s:.3f} s")


def _plugin_record(scores: runner.Scores, table, dataset) -> Record:
    """The record `runner.run` writes, less the registry (the plugin is this script's)."""
    return Record(
        predictor=PredictorEntry("five", "perf", "0", {}, modes=scores.modes, source=PLUGIN),
        dataset=DatasetEntry(dataset.name, dataset.fingerprint, "test",
                             horizons_s=tuple(dataset.horizons_s), rate_hz=dataset.rate_hz),
        evaluations=runner.evaluations(table, dataset),
        runtime=Runtime(predict_s=scores.predict_s, instances_per_s=None),
        pedbench_version="0", created="2026-01-01T00:00:00Z", seed=0)


if __name__ == "__main__":
    main()

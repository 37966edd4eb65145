"""Variants of app_net's stage 3 on a fixed CNN and a fixed DiPA, two minutes each.

A full ``app_net`` training spends most of its time in stage 1 (pose pretraining of the
CNN) and stage 2 (DiPA). To compare settings of stage 3 alone, this script takes both from
existing checkpoints: the CNN from the ``pose/resume.pt`` of an app_net checkpoint folder
(``--donor``, with the same ``image_*`` options), DiPA from a ``dipa`` checkpoint folder
(``--dipa``; it is exactly what stage 2 trains with the same seed and data). It then runs
stage 3 with the options given, predicts the test split and prints app_net − dipa per
evaluation set, metric and horizon against the per-instance values of that dipa's record
(``--record``: its ``.instances.npz``), with paired bootstrap intervals (300 resamples;
``*`` the interval lies below zero, ``!`` above).

    python perf/app_net_stage3.py --dataset /tmp/v3/datasets/synthetic \\
        --donor /tmp/v3/ckpt_final --dipa /tmp/v3/checkpoints/synthetic-8ce620bb7f28/dipa \\
        --record /tmp/v3/records/synthetic/dipa.instances.npz [--label L] [key=value ...]

``key=value`` are app_net options (``trajectory_lr_scale=0.1``, ``appearance_lr_scale=1``).
Research tool: it replaces two stages of ``AppNet.fit`` by loading, nothing else.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import predictors.app_net as app_net  # noqa: E402
import predictors.dipa as dipa_module  # noqa: E402
from benchmark import metrics, runner  # noqa: E402
from benchmark.data.format import open_dataset  # noqa: E402
from benchmark.protocol import PredictorError  # noqa: E402
from benchmark.results import horizon_key  # noqa: E402
from predictors.training import TrainingSummary  # noqa: E402

METRICS = ("predRMS", "NLL", "minADE", "minFDE")
_LOADED = TrainingSummary(epochs_run=0, best_epoch=-1, best_value=0.0, stopped_early=True,
                          resumed_from_epoch=0)


def _patch(donor: Path, dipa: Path) -> None:
    """Stage 1 loads the donor's pose stage; stage 2 (``DiPA.fit``) loads ``dipa``."""
    train_model = app_net.train_model

    def stage_from_donor(model, objective, train, val, options, *, key, **kwargs):
        if key.get("stage") != "pose":
            began = time.perf_counter()
            summary = train_model(model, objective, train, val, options, key=key, **kwargs)
            print(f"stage {key.get('stage')}: {time.perf_counter() - began:.0f} s, best "
                  f"epoch {summary.best_epoch + 1} of {summary.epochs_run}", flush=True)
            return summary
        saved = torch.load(donor / "pose" / "resume.pt", weights_only=True)["best_state"]
        own = model.state_dict()
        own.update({k: v for k, v in saved.items() if own[k].shape == v.shape})
        model.load_state_dict(own)
        return _LOADED

    def dipa_from_checkpoint(self, train, val, **kwargs):
        self.load(dipa)
        self.summary = _LOADED

    app_net.train_model = stage_from_donor
    dipa_module.DiPA.fit = dipa_from_checkpoint


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True, type=Path)
    parser.add_argument("--donor", required=True, type=Path)
    parser.add_argument("--dipa", required=True, type=Path)
    parser.add_argument("--record", required=True, type=Path)
    parser.add_argument("--label", default="variant")
    parser.add_argument("options", nargs="*", help="app_net options, key=value")
    args = parser.parse_args()
    options = dict(o.split("=", 1) for o in args.options)
    _patch(args.donor, args.dipa)
    dataset = open_dataset(args.dataset)
    try:
        predictor = app_net.AppNet(**options)
    except PredictorError as exc:
        raise SystemExit(f"app_net_stage3: {exc}") from None
    predictor.fit(dataset.split("train"), dataset.split("val"), seed=0, progress=False)
    scores = runner.score(dataset, predictor, "app_net", progress=False)
    record = np.load(args.record)
    ids = dataset.split("test").instance_ids
    for subset in dataset.evaluation_sets:
        if f"{subset}/instance_id" not in record.files:
            print(f"{args.label} {subset:15s} not in {args.record}", flush=True)
            continue
        wanted = record[f"{subset}/instance_id"]
        if len(wanted) == 0:
            print(f"{args.label} {subset:15s} empty (n = 0)", flush=True)
            continue
        rows = np.minimum(np.searchsorted(ids, wanted), len(ids) - 1)
        if not np.array_equal(ids[rows], wanted):
            raise SystemExit(f"{args.record}: its {subset} instances are not the dataset's")
        cells = []
        for metric in METRICS:
            values = []
            for horizon, step in zip(dataset.horizons_s, dataset.horizon_steps, strict=True):
                ours = scores.values[metric][step][rows]
                theirs = record[f"{subset}/{metric}/{horizon_key(horizon)}"]
                diff, low, high = metrics.paired_bootstrap(metric, ours, theirs, resamples=300)
                values.append(f"{diff:+.3f}{'*' if high < 0 else '!' if low > 0 else ' '}")
            cells.append(f"{metric} " + " ".join(values))
        print(f"{args.label} {subset:15s} " + " | ".join(cells), flush=True)


if __name__ == "__main__":
    main()

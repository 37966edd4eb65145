"""Variants of app_net's stage 3 on a fixed CNN and a fixed DiPA, two minutes each.

A full ``app_net`` training spends most of its time in stage 1 (pose pretraining of the
CNN) and stage 2 (DiPA). To compare settings of stage 3 alone, this script takes both from
existing checkpoints: the CNN from the ``pose/resume.pt`` of an app_net checkpoint folder
(``--donor``, with the same ``image_*`` options), DiPA from a ``dipa`` checkpoint folder
(``--dipa``; it is exactly what stage 2 trains with the same seed and data). It then runs
stage 3 with the options given, predicts the test split and prints app_net − dipa per
evaluation set, metric and horizon against the per-instance values of that dipa's record
(``--record``: its ``.instances.npz``), with paired bootstrap intervals (``pedbench
compare``'s resamples and seed, so that a borderline cell's marker agrees with it; ``*`` the
interval lies below zero, ``!`` above).

    python studies/app_net_stage3/app_net_stage3.py --dataset /tmp/v3/datasets/synthetic \\
        --donor /tmp/v3/ckpt_final --dipa /tmp/v3/checkpoints/synthetic-8ce620bb7f28/dipa \\
        --record /tmp/v3/records/synthetic/dipa.instances.npz [--label L] [key=value ...]

``key=value`` are app_net options (``trajectory_lr_scale=0.1``, ``appearance_lr_scale=1``).
Research tool: it replaces two stages of ``AppNet.fit`` by loading, nothing else.

``--dataroot`` (the synthetic dataroot the dataset was built from) adds the same rows on the
**val** split, app_net − that dipa, for ``val_full`` and ``val_initiation`` (the val
instances whose t0 lies in a cue window, found from the dataroot's behaviour table exactly
as the builder finds the test split's ``initiation`` set). Settings are chosen on those
rows, never on the test split's; the test rows then say whether the choice holds.
``--seed`` is the training seed of stage 3 (the donor and the dipa checkpoint keep theirs).
``--train-donor`` trains a pose stage that the ``--donor`` folder lacks into it (as
``AppNet.fit`` would with the options given, e.g. ``pose_epochs=6``), so later runs reuse it.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import predictors.app_net as app_net  # noqa: E402
import predictors.dipa as dipa_module  # noqa: E402
from benchmark import compare, metrics, runner  # noqa: E402
from benchmark.data.format import open_dataset  # noqa: E402
from benchmark.data.nuscenes.assemble import in_cue_window  # noqa: E402
from benchmark.data.nuscenes.builder import initiations  # noqa: E402
from benchmark.protocol import PredictorError  # noqa: E402
from benchmark.results import horizon_key  # noqa: E402
from predictors.models.training import TrainingSummary  # noqa: E402

METRICS = ("predRMS", "NLL", "minADE", "minFDE")
_LOADED = TrainingSummary(epochs_run=0, best_epoch=-1, best_value=0.0, stopped_early=True,
                          resumed_from_epoch=0)


def _patch(donor: Path, dipa: Path, train_donor: bool = False) -> None:
    """Stage 1 loads the donor's pose stage (each fold's ``poseN`` when cross-fitted); stage 2
    (``DiPA.fit``) loads ``dipa``. With ``train_donor`` a pose stage the donor folder lacks is
    trained (as ``AppNet.fit`` would, with the options given) and saved there."""
    train_model = app_net.train_model

    def stage_from_donor(model, objective, train, val, options, *, key, **kwargs):
        stage = str(key.get("stage"))
        if not stage.startswith("pose"):
            began = time.perf_counter()
            if stage == "finetune":  # show each epoch's validation against the start's
                kwargs["on_epoch_end"] = lambda epoch, row: print(
                    f"stage finetune epoch {epoch + 1}: {row}", flush=True)
            summary = train_model(model, objective, train, val, options, key=key, **kwargs)
            print(f"stage {key.get('stage')}: {time.perf_counter() - began:.0f} s, best "
                  f"epoch {summary.best_epoch + 1} of {summary.epochs_run} (0: the start), best "
                  f"value {summary.best_value:.5f}", flush=True)
            return summary
        if train_donor and not (donor / stage / "resume.pt").is_file():
            began = time.perf_counter()
            summary = train_model(model, objective, train, val, options, key=key,
                                  **{**kwargs, "workdir": donor / stage})
            print(f"stage {stage} (trained into the donor): "
                  f"{time.perf_counter() - began:.0f} s", flush=True)
            return summary
        if not (donor / stage / "resume.pt").is_file():
            raise SystemExit(f"{donor}: no {stage}/resume.pt (the donor was trained with "
                             "other pose_folds or image_input)")
        saved = torch.load(donor / stage / "resume.pt", weights_only=True)["best_state"]
        own = model.state_dict()
        own.update({k: v for k, v in saved.items() if own[k].shape == v.shape})
        model.load_state_dict(own)
        return _LOADED

    def dipa_from_checkpoint(self, train, val, **kwargs):
        self.load(dipa)
        self.summary = _LOADED

    app_net.train_model = stage_from_donor
    dipa_module.DiPA.fit = dipa_from_checkpoint


def fixed_stages_parser(description: str) -> argparse.ArgumentParser:
    """The arguments of every script that takes stages 1 and 2 from checkpoints:
    ``--dataset``, ``--donor``, ``--dipa`` and trailing app_net options (key=value)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--dataset", required=True, type=Path)
    parser.add_argument("--donor", required=True, type=Path)
    parser.add_argument("--dipa", required=True, type=Path)
    parser.add_argument("options", nargs="*", help="app_net options, key=value")
    return parser


def app_net_options(parser: argparse.ArgumentParser, args: argparse.Namespace
                    ) -> dict[str, str]:
    """The trailing key=value options as a dict (a usage error names any other word)."""
    bad = [o for o in args.options if "=" not in o]
    if bad:
        parser.error(f"options are key=value; got {', '.join(bad)}")
    return dict(o.split("=", 1) for o in args.options)


def main() -> None:
    parser = fixed_stages_parser(__doc__.splitlines()[0])
    parser.add_argument("--record", required=True, type=Path)
    parser.add_argument("--label", default="variant")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--train-donor", action="store_true",
                        help="train the pose stage into --donor if it is not there yet")
    parser.add_argument("--dataroot", type=Path, default=None,
                        help="synthetic dataroot of the dataset: adds val rows")
    args = parser.parse_args()
    options = app_net_options(parser, args)
    _patch(args.donor, args.dipa, args.train_donor)
    dataset = open_dataset(args.dataset)
    try:
        predictor = app_net.AppNet(**options)
    except PredictorError as exc:
        raise SystemExit(f"app_net_stage3: {exc}") from None
    predictor.fit(dataset.split("train"), dataset.split("val"), seed=args.seed,
                  progress=False)
    if args.dataroot is not None:
        _val_rows(args.label, dataset, predictor, args.dipa, args.dataroot)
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
        theirs = {metric: [record[f"{subset}/{metric}/{horizon_key(h)}"]
                           for h in dataset.horizons_s] for metric in METRICS}
        _print_row(args.label, subset, _by_metric(scores, dataset, rows), theirs)


def _print_row(label: str, subset: str, ours: dict[str, list[np.ndarray]],
               theirs: dict[str, list[np.ndarray]]) -> None:
    """One line: per metric, the paired difference at each horizon with its marker."""
    cells = []
    for metric in METRICS:
        values = []
        for a, b in zip(ours[metric], theirs[metric], strict=True):
            diff, low, high = metrics.paired_bootstrap(metric, a, b, resamples=compare.RESAMPLES,
                                                       seed=compare.SEED)
            values.append(f"{diff:+.3f}{'*' if high < 0 else '!' if low > 0 else ' '}")
        cells.append(f"{metric} " + " ".join(values))
    print(f"{label} {subset:15s} " + " | ".join(cells), flush=True)


def cue_window_rows(dataset, split_name: str, dataroot: Path) -> np.ndarray:
    """Rows of a split whose t0 lies in [cue, onset) of a motion initiation: the builder's
    rule (:func:`in_cue_window`), with each instance's token and t0 read from the frames
    table row of its t0 crop."""
    windows = initiations(dataroot, dataset.manifest["source"]["version"])
    if windows is None:
        raise SystemExit(f"{dataroot}: not a synthetic dataroot (no behaviour table)")
    split = dataset.split(split_name)
    frames = dataset.table("frames").set_index("crop_index")
    at_t0 = frames.loc[split.crop_index[:, -1]]
    tokens = at_t0["instance_token"].to_numpy(object)
    t0_us = at_t0["grid_timestamp_us"].to_numpy(np.int64)
    return np.flatnonzero(in_cue_window(tokens, t0_us, windows))


def _val_rows(label: str, dataset, predictor, dipa_folder: Path, dataroot: Path) -> None:
    """app_net − dipa on the val split and on its cue-window instances."""
    if "initiation" not in dataset.evaluation_sets:
        raise SystemExit(f"dataset {dataset.name!r} has no initiation set: it was not built "
                         "from a synthetic dataroot, so --dataroot does not apply")
    test_rows = cue_window_rows(dataset, "test", dataroot)
    if not np.array_equal(test_rows, dataset.evaluation_rows("initiation")):
        raise SystemExit(f"{dataroot}: the cue-window rule does not give the dataset's own "
                         "test initiation set; is this the dataroot it was built from?")
    rows = cue_window_rows(dataset, "val", dataroot)
    reference = dipa_module.DiPA()
    reference.load(dipa_folder)
    ours = runner.score(dataset, predictor, "app_net", progress=False, split="val")
    theirs = runner.score(dataset, reference, "dipa", progress=False, split="val")
    _print_row(label, "val_full", _by_metric(ours, dataset), _by_metric(theirs, dataset))
    if len(rows) == 0:
        print(f"{label} val_initiation  empty (n = 0)", flush=True)
        return
    _print_row(label, f"val_initiation (n = {len(rows)})", _by_metric(ours, dataset, rows),
               _by_metric(theirs, dataset, rows))


def _by_metric(scores, dataset, rows=None) -> dict[str, list[np.ndarray]]:
    """metric -> per-instance values at each horizon (of ``rows`` only, when given)."""
    pick = slice(None) if rows is None else rows
    return {metric: [scores.values[metric][step][pick] for step in dataset.horizon_steps]
            for metric in METRICS}


if __name__ == "__main__":
    main()

"""app_net with several stage-3 heads merged into one K-mode mixture: measured on val first.

Stage 3 of app_net (the appearance branch on the frozen CNN's cached encodings) moves its
val and test cue-window NLL by up to 0.2 nats between seeds (README.md beside this script).
This script trains stage 3 with each of ``--seeds`` on a fixed CNN and DiPA (the donor and
dipa checkpoints of ``studies/app_net_stage3``, loaded the same way), and scores
each trained head alone and their merge against the dipa checkpoint, on val (``val_full``,
``val_initiation``) and on the test split's evaluation sets.

The merge keeps K modes: every head starts from the same DiPA decoder and learns only the
decoder's weights on the appearance features, so mode k of one head is mode k of another.
Mode k of the merge is the moment-matched Gaussian of the heads' k-th modes, each weighted by
its own mode weight (the mixture of the heads' mixtures with each mode's copies merged):

    w_k = mean_h π_hk,   μ_k = Σ_h π_hk μ_hk / Σ_h π_hk,
    Σ_k = Σ_h π_hk (Σ_hk + (μ_hk − μ_k)(μ_hk − μ_k)ᵀ) / Σ_h π_hk.

    python studies/app_net_heads/app_net_heads.py --dataset /tmp/v3/datasets/synthetic \\
        --donor DONOR --dipa DIPA --dataroot DATAROOT --seeds 0,1,2,3 [key=value ...]

Research tool: nothing in the product uses it. The predictor's ``appearance_heads`` option
(an option of the predictor) merges the same way, in the agent frame
and before one mean gain, and trains stage 4 once for all heads.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "app_net_stage3"))

from app_net_stage3 import (  # noqa: E402
    METRICS,
    _patch,
    _print_row,
    app_net_options,
    cue_window_rows,
    fixed_stages_parser,
)

import predictors.app_net as app_net  # noqa: E402
import predictors.dipa as dipa_module  # noqa: E402
from benchmark import metrics  # noqa: E402
from benchmark.data.format import open_dataset  # noqa: E402
from benchmark.errors import PedbenchError  # noqa: E402
from benchmark.protocol import Forecast  # noqa: E402

_BATCH = 256


def merge(forecasts: list[Forecast]) -> Forecast:
    """The K-mode moment-matched merge of heads' forecasts (module docstring)."""
    pi = np.stack([f.weights for f in forecasts])  # (Hd, B, K)
    mu = np.stack([f.means for f in forecasts])  # (Hd, B, K, T, 2)
    cov = np.stack([f.covariances for f in forecasts])  # (Hd, B, K, T, 2, 2)
    total = pi.sum(axis=0)  # (B, K)
    share = pi / np.maximum(total, 1e-300)[None]
    means = np.einsum("hbk,hbktd->bktd", share, mu)
    spread = mu - means[None]
    covariances = np.einsum("hbk,hbktde->bktde", share,
                            cov + spread[..., :, None] * spread[..., None, :])
    weights = total / len(forecasts)
    weights /= weights.sum(axis=1, keepdims=True)  # each head's rows sum to 1 up to rounding
    return Forecast(means=means, covariances=covariances, weights=weights)


def scores(dataset, split_name: str, heads: list, reference) -> dict[str, dict]:
    """label -> metric -> [per-instance values at each horizon] over a split."""
    split = dataset.split(split_name)
    inputs = frozenset().union(*(h.inputs for h in heads))
    steps = dataset.horizon_steps
    parts: dict[str, list[dict]] = {}
    for start in range(0, len(split), _BATCH):
        rows = np.arange(start, min(start + _BATCH, len(split)))
        history = split.history_batch(rows, inputs | reference.inputs)
        future = split.future[rows]
        own = [h.predict(history) for h in heads]
        named = {f"head{i}": f for i, f in enumerate(own)}
        named["merged"] = merge(own)
        named["dipa"] = reference.predict(history)
        for label, forecast in named.items():
            parts.setdefault(label, []).append(metrics.per_instance(forecast, future, steps))
    return {label: {m: [np.concatenate([p[m][s] for p in chunks]) for s in steps]
                    for m in METRICS}
            for label, chunks in parts.items()}


def main() -> None:
    parser = fixed_stages_parser(__doc__.splitlines()[0])
    parser.add_argument("--dataroot", required=True, type=Path)
    parser.add_argument("--seeds", default="0,1,2,3")
    parser.add_argument("--label", default="heads")
    args = parser.parse_args()
    options = app_net_options(parser, args)
    try:
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        parser.error(f"--seeds takes comma-separated integers; got {args.seeds!r}")
    if len(seeds) < 2 or len(set(seeds)) != len(seeds):
        parser.error(f"--seeds needs at least two different seeds to merge; got {args.seeds!r}")
    for folder in (args.dataset, args.donor, args.dipa, args.dataroot):
        if not folder.is_dir():
            parser.error(f"{folder}: no such folder")
    _patch(args.donor, args.dipa)
    try:
        _run(args, options, seeds)
    except PedbenchError as exc:
        raise SystemExit(f"app_net_heads.py: {exc}") from None


def _run(args: argparse.Namespace, options: dict[str, str], seeds: list[int]) -> None:
    dataset = open_dataset(args.dataset)
    heads = []
    for seed in seeds:
        began = time.perf_counter()
        head = app_net.AppNet(**options)
        head.fit(dataset.split("train"), dataset.split("val"), seed=seed, progress=False)
        heads.append(head)
        print(f"head seed {seed}: {time.perf_counter() - began:.0f} s, gain "
              f"{head.mean_gain:.3f}", flush=True)
    # The dipa checkpoint is what stage 2 loaded: DiPA with the heads' own DiPA settings.
    reference = dipa_module.DiPA(**asdict(heads[0].settings))
    reference.load(args.dipa)
    sets = {"val_full": ("val", None),
            "val_initiation": ("val", cue_window_rows(dataset, "val", args.dataroot))}
    sets.update({name: ("test", dataset.evaluation_rows(name))
                 for name in dataset.evaluation_sets})
    by_split = {s: scores(dataset, s, heads, reference) for s in ("val", "test")}
    for subset, (split_name, rows) in sets.items():
        table = by_split[split_name]
        if rows is not None and len(rows) == 0:
            print(f"{args.label} {subset:15s} empty (n = 0)", flush=True)
            continue
        pick = slice(None) if rows is None else rows
        theirs = {m: [v[pick] for v in table["dipa"][m]] for m in METRICS}
        for label in [k for k in table if k != "dipa"]:
            ours = {m: [v[pick] for v in table[label][m]] for m in METRICS}
            _print_row(f"{args.label} {label}", subset, ours, theirs)


if __name__ == "__main__":
    main()

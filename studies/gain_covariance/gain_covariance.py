"""What the mean mode's gain costs in NLL, and a mode-0 covariance that follows it.

The gain (``predictors/models/mean_gain.py``) moves mode 0's mean to a + g (m₀ − a) and leaves
its covariance as trained, although the covariance was learnt around m₀. If the residual
y − m₀ is independent of the correction c = m₀ − a, the residual around the moved mean is
that residual plus (1 − g) c, whose covariance is Σ₀ + (1 − g)² c cᵀ. This script scores,
per checkpoint, on val and test, the mean NLL and predRMS at each horizon of three
forecasts made from one prediction without the gain:

- ``fitted``: the gain as the predictor applies it (what its records hold);
- ``g = 1``: no gain;
- ``fitted, Σ₀ follows``: the fitted gain with Σ₀ + (1 − g)² c cᵀ per step.

The third changes no mean, so its predRMS is the first's. Nothing is written and no
predictor applies it (studies/gain_covariance).

    python studies/gain_covariance/gain_covariance.py --dataset DATASET --checkpoint DIR
        [--dataset ... --checkpoint ...]

The checkpoint's ``config.json`` names its predictor and options, as in
``studies/covariance_scale/covariance_scale.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "covariance_scale"))

from covariance_scale import checkpoint_pairs, trained, with_val_and_test  # noqa: E402

from benchmark import metrics  # noqa: E402
from benchmark.errors import PedbenchError  # noqa: E402
from predictors.models.mean_gain import batch_size, cv_path, with_gain  # noqa: E402

VARIANTS = ("fitted", "g = 1", "fitted, Σ₀ follows")


def variants(predictor, split, gain: float, steps: list[int]) -> dict[str, dict[str, list]]:
    """variant -> {"NLL": [per-instance arrays per step], "predRMS": [...]} over ``split``."""
    inputs = frozenset(predictor.inputs)
    out = {v: {"NLL": [[] for _ in steps], "predRMS": [[] for _ in steps]} for v in VARIANTS}
    for history, future in split.batches(batch_size(inputs), inputs=inputs):
        raw = predictor.predict(history)  # the predictor's mean_gain is 1 here
        gained = with_gain(raw, history, gain).means
        correction = raw.means[:, 0] - cv_path(history)  # (B, T, 2)
        follows = np.array(raw.covariances, dtype=np.float64)
        follows[:, 0] += (1.0 - gain) ** 2 * correction[..., :, None] * correction[..., None, :]
        forecasts = {"fitted": (gained, raw.covariances), "g = 1": (raw.means, raw.covariances),
                     "fitted, Σ₀ follows": (gained, follows)}
        for name, (means, covariances) in forecasts.items():
            dists = metrics.distances(means, future)
            for i, step in enumerate(steps):
                s = step - 1
                out[name]["NLL"][i].append(metrics.mixture_nll(
                    means[:, :, s], covariances[:, :, s], raw.weights, future[:, s]))
                out[name]["predRMS"][i].append(metrics.pred_rms_sq(dists, raw.weights, step))
    return {name: {m: [np.concatenate(parts) for parts in by_step]
                   for m, by_step in columns.items()} for name, columns in out.items()}


def rows(dataset_path: str, checkpoint: Path) -> list[str]:
    dataset = with_val_and_test(dataset_path)
    predictor = trained(checkpoint)
    if not hasattr(predictor, "mean_gain"):
        raise PedbenchError(f"{checkpoint}: predictor {predictor.name!r} has no mean-mode "
                            "gain")
    gain, predictor.mean_gain = float(predictor.mean_gain), 1.0
    steps = list(dataset.horizon_steps)
    scored = {s: variants(predictor, dataset.split(s), gain, steps) for s in ("val", "test")}
    out = []
    for name in VARIANTS:
        cells = []
        for split in ("val", "test"):
            values = scored[split][name]
            nll = " / ".join(f"{np.mean(v):+.3f}" for v in values["NLL"])
            rms = " / ".join(f"{np.sqrt(np.mean(v)):.3f}" for v in values["predRMS"])
            cells.append(f"{nll} | {rms}")
        out.append(f"| {checkpoint.name} | {dataset.name} | {gain:.2f} | {name} | "
                   + " | ".join(cells) + " |")
    return out


def main() -> None:
    table = [row for pair in checkpoint_pairs(__doc__.splitlines()[0]) for row in rows(*pair)]
    print("| checkpoint | dataset | gain | forecast | val NLL per horizon | val predRMS "
          "| test NLL | test predRMS |\n|---|---|---:|---|---|---|---|---|")
    print("\n".join(table))


if __name__ == "__main__":
    try:
        main()
    except PedbenchError as exc:  # a missing or damaged dataset or checkpoint: one line
        raise SystemExit(f"gain_covariance.py: {exc}") from None

"""A record's numbers from its per-instance values: every metric's value and two-level
interval (DESIGN §6) and the calibration of the mode weights, for one evaluation set.

The runner writes records with :func:`evaluation`, and every reader that publishes a
record's numbers recomputes them with it from the stored values, so a published number is
always the one the per-instance file gives.
"""

from __future__ import annotations

import math

import numpy as np

from benchmark import bootstrap, metrics
from benchmark.results import Calibration, Estimate, Evaluation, InstanceValues

#: Seed of the pedestrian draws of a record's intervals.
SEED = 0


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def evaluation(values: InstanceValues, calibration_horizon: str | None) -> Evaluation:
    """The evaluation block of one set: n, pedestrians, each metric at each horizon with its
    interval over the set's pedestrians (one record is one seed), and the calibration at
    ``calibration_horizon`` when the values carry mode weights of K > 1. An empty set gets
    null values and intervals."""
    n = len(values.instance_ids)
    cells = [(m, h) for m, by_h in values.values.items() for h in by_h]
    estimates: dict[str, dict[str, Estimate]] = {m: {} for m in values.values}
    if n == 0:
        for m, h in cells:
            estimates[m][h] = Estimate(None, (None, None))
        return Evaluation(0, estimates, _calibration(values, calibration_horizon, None),
                          pedestrians=0)
    draws = bootstrap.draw(values.pedestrian_ids, 1, seed=SEED)
    found = bootstrap.intervals(
        [metrics.METRICS[m].aggregate for m, _ in cells],
        [np.asarray(values.of(m, h), dtype=np.float64) for m, h in cells], draws)
    for (m, h), (value, low, high) in zip(cells, found, strict=True):
        estimates[m][h] = Estimate(_finite(value), (_finite(low), _finite(high)))
    return Evaluation(n, estimates, _calibration(values, calibration_horizon, draws),
                      pedestrians=draws.pedestrians)


def _calibration(values: InstanceValues, horizon: str | None,
                 draws: bootstrap.Draws | None) -> Calibration | None:
    """Reliability of the mode weights (None for K = 1 or no weights), its ECE with the
    same two-level interval as the metrics (none for an empty set, ``draws`` None)."""
    if values.weights is None or values.weights.shape[1] < 2 or horizon is None:
        return None
    weights = np.asarray(values.weights, dtype=np.float64)
    table = metrics.mode_calibration(weights, values.closest)
    interval = (None, None)
    if draws is not None:
        ece = bootstrap.ece_interval([weights], values.closest[None], draws)
        interval = (_finite(ece.low), _finite(ece.high))
    return Calibration(horizon, _finite(table.ece), tuple(int(c) for c in table.count),
                       tuple(_finite(v) for v in table.confidence),
                       tuple(_finite(v) for v in table.accuracy), ece_ci95=interval)

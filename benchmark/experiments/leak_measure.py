"""The annotation leak, measured: how long before a pedestrian truly sets off its annotated
trajectory already shows it moving (DESIGN §10; the definitions and why in
``docs/experiments.md``, "The leak, measured").

For every motion initiation of a test-split pedestrian of a synthetic world:

* the *standstill position* is the true centre at the onset, where the true track has been
  exactly still since the *rest start* (its last departure from there, or the scene start);
* a trajectory has *moved* at a sample that lies at least :data:`MOVED_M` from it, and *left
  the standstill* at the first moved sample after its last still sample in (rest start,
  onset], or at its first sample after the rest start if none is still;
* the *lead* is onset − that time; the *leak* is the lead where positive, else 0.

The trajectories are the annotations without their position noise (the noise alone would
cross :data:`MOVED_M`), two per initiation: ``keyframes``, the 2 Hz annotations, which the
causal builder (``--anchor keyframe``) shows a model; and ``grid``, the 10 Hz grid of
``--anchor all``, interpolated between keyframes as the builder does
(:data:`TRAJECTORY_OF_ANCHOR`). Initiations whose pedestrian is not annotated from before the
onset until :data:`FOLLOW_S` after it are left out and counted.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmark.data.nuscenes.interpolate import GRID_STEP_US
from benchmark.data.nuscenes.splits import scene_role
from benchmark.data.synthetic.annotations import annotate
from benchmark.data.synthetic.config import SynthConfig
from benchmark.data.synthetic.names import scene_names
from benchmark.data.synthetic.pedestrians import Pedestrian
from benchmark.data.synthetic.scene import scene_motion
from benchmark.protocol import NDArrayF64

#: Distance from the standstill position at which a trajectory has moved, metres.
MOVED_M = 0.05
#: An initiation is measured only if its pedestrian is annotated this long after the onset.
FOLLOW_S = 1.0
#: Which trajectory each builder anchor shows a model (see the module docstring).
TRAJECTORY_OF_ANCHOR = {"all": "grid", "keyframe": "keyframes"}
_STILL_TOLERANCE_M = 1e-9


def lead_s(times_s: NDArrayF64, positions: NDArrayF64, standstill: NDArrayF64,
           rest_start_s: float, onset_s: float) -> float:
    """Onset minus the time the sampled trajectory left the standstill, seconds (positive:
    before the onset), by the definition of the module docstring.

    Args:
        times_s: (S,) sample times, increasing, seconds.
        positions: (S, 2) trajectory at those times, metres.
        standstill: (2,) the true standstill position, metres.
        rest_start_s: when the pedestrian came to rest, seconds.
        onset_s: the true onset, seconds.
    """
    after_rest = times_s > rest_start_s
    times_s, positions = times_s[after_rest], positions[after_rest]
    moved = np.linalg.norm(positions - standstill, axis=1) >= MOVED_M
    still_before = np.flatnonzero(~moved & (times_s <= onset_s))
    if len(still_before) == 0:
        return float(onset_s - times_s[0])
    later = np.flatnonzero(moved & (np.arange(len(times_s)) > still_before[-1]))
    return float(onset_s - times_s[later[0]]) if len(later) else float("-inf")


def _rest_start(ped: Pedestrian, onset_s: float) -> tuple[float, NDArrayF64]:
    """(rest start, standstill position) of the initiation with onset ``onset_s``."""
    grid = ped.grid
    standstill = ped.centre_at(np.array([onset_s]))[0]
    # centre_at's positions, which are quantised as the written annotations are, not the
    # raw simulation grid, so a standstill compares equal to itself
    away = np.linalg.norm(ped.centre_at(grid) - standstill, axis=1) > _STILL_TOLERANCE_M
    before = np.flatnonzero(away & (grid < onset_s))
    return (float(grid[before[-1]]) if len(before) else -np.inf), standstill


@dataclass(frozen=True)
class Leads:
    """Leads of every measured initiation, seconds: ``keyframes`` and ``grid`` (N,) each,
    and how many initiations were left out (not annotated around their onset)."""

    keyframes: NDArrayF64
    grid: NDArrayF64
    left_out: int

    def of(self, trajectory: str) -> NDArrayF64:
        return {"keyframes": self.keyframes, "grid": self.grid}[trajectory]


def _grid(first_s: float, last_s: float) -> NDArrayF64:
    step_s = GRID_STEP_US / 1e6
    return first_s + step_s * np.arange(int(np.floor((last_s - first_s) / step_s + 1e-9)) + 1)


def _pedestrian_leads(ped: Pedestrian, track_times: NDArrayF64, track_xy: NDArrayF64,
                      out: dict[str, list[float]]) -> int:
    """Append the leads of ``ped``'s initiations to ``out``; returns how many were left out."""
    left_out = 0
    grid_t = _grid(track_times[0], track_times[-1])
    grid_xy = np.stack([np.interp(grid_t, track_times, track_xy[:, i]) for i in range(2)], -1)
    for _, onset in ped.initiations:
        rest_start, standstill = _rest_start(ped, onset)
        covered = (((track_times > rest_start) & (track_times <= onset)).any()
                   and track_times[-1] >= onset + FOLLOW_S)
        if not covered:
            left_out += 1
            continue
        out["keyframes"].append(lead_s(track_times, track_xy, standstill, rest_start, onset))
        out["grid"].append(lead_s(grid_t, grid_xy, standstill, rest_start, onset))
    return left_out


def measure(world: SynthConfig) -> Leads:
    """The leads of every motion initiation of the test split of ``world`` (its test scenes:
    the official nuScenes val names), from its noise-free annotations."""
    noise_free = world.with_options(position_noise_m=0.0)
    out: dict[str, list[float]] = {"keyframes": [], "grid": []}
    left_out = 0
    rng = np.random.default_rng(0)  # draws are multiplied by a noise of 0
    for index, (name, _) in enumerate(scene_names(world.scenes, world.seed, world.test_scenes)):
        if scene_role(name) != "test":
            continue
        motion = scene_motion(noise_free, index, name)
        ego_at_samples = motion.ego.at(motion.sample_t)[0]
        for ped in motion.peds:
            if not ped.initiations:
                continue
            track = annotate(ped, motion.sample_t, ego_at_samples, noise_free, rng)
            if track.mask.sum() < 2:
                left_out += len(ped.initiations)
                continue
            left_out += _pedestrian_leads(ped, motion.sample_t[track.mask],
                                          track.centre[track.mask], out)
    return Leads(np.asarray(out["keyframes"]), np.asarray(out["grid"]), left_out)


@dataclass(frozen=True)
class LeakSummary:
    """The leak distribution of one trajectory: ``n`` initiations, median and 90th
    percentile of the leak (seconds), and the share of initiations with a positive lead."""

    n: int
    median_s: float
    p90_s: float
    share_leaking: float

    def as_json(self) -> dict[str, float | int]:
        return {"n": self.n, "median_s": self.median_s, "p90_s": self.p90_s,
                "share_leaking": self.share_leaking}


def summarize(leads: Sequence[float] | NDArrayF64) -> LeakSummary:
    """Median and 90th percentile of max(lead, 0), and the share of positive leads."""
    leads = np.asarray(leads, dtype=np.float64)
    if len(leads) == 0:
        return LeakSummary(0, float("nan"), float("nan"), float("nan"))
    leak = np.maximum(leads, 0.0)
    return LeakSummary(int(len(leak)), round(float(np.median(leak)), 6),
                       round(float(np.percentile(leak, 90)), 6),
                       round(float(np.mean(leads > 0)), 6))


def measure_dataroot(dataroot: Path, version: str) -> Leads | None:
    """The leads of a synthetic dataroot's world; None for any other dataroot (real data has
    no behaviour truth, so no true onset to measure against)."""
    from benchmark.data.synthetic.extras import read_config

    world = read_config(dataroot, version)
    return None if world is None else measure(world)

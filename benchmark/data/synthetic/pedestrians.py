"""Pedestrians of one scene: who they are, the motion each one follows, and where they are
placed. A behaviour's plan (see :mod:`behaviours`) is integrated to a ground track through
its anchor; candidates that would be run over by the ego, walk into another pedestrian,
leave the walkable area or miss their annotation window are redrawn.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from benchmark.data.synthetic import street
from benchmark.data.synthetic.behaviours import (
    EVENT_MARGIN_AFTER_S,
    EVENT_MARGIN_BEFORE_S,
    PLANNERS,
    Plan,
    SceneContext,
    integrate,
)
from benchmark.data.synthetic.body import BodyState
from benchmark.data.synthetic.config import SynthConfig
from benchmark.data.synthetic.ego import GRID_DT_S, EgoPath
from benchmark.data.synthetic.quantum import quantise_m
from benchmark.protocol import NDArrayF64

TRIES_PER_PEDESTRIAN = 40
MIN_ANNOTATED_S = 4.0
EGO_CLEARANCE_M = 5.0  # nobody is on the road this close to the ego
PERSONAL_SPACE_M = 0.8
IDLE_SWAY_FRACTION = 0.006  # of height
WALK_LEAN_RAD = 0.06

_SHIRTS = [(40, 40, 160), (160, 60, 30), (30, 120, 30), (220, 220, 220), (30, 30, 30),
           (0, 140, 220), (120, 30, 120), (180, 160, 60), (60, 60, 90), (200, 120, 160)]
_TROUSERS = [(110, 60, 30), (30, 30, 30), (90, 90, 90), (120, 160, 180), (60, 40, 20)]
_SKINS = [(190, 205, 240), (150, 180, 225), (100, 140, 190), (60, 90, 140), (45, 65, 100)]
_HAIR = [(20, 20, 20), (30, 50, 90), (60, 120, 190), (150, 150, 150)]


@dataclass(frozen=True)
class Look:
    """Clothing and skin colours, BGR."""

    shirt: tuple[int, int, int]
    trousers: tuple[int, int, int]
    skin: tuple[int, int, int]
    hair: tuple[int, int, int]
    long_sleeves: bool


@dataclass(frozen=True)
class Pedestrian:
    """One pedestrian's true motion on the grid ``t0 + GRID_DT_S * k``.

    ``events`` maps event names to true times, seconds: ``cue`` (initiation body cue starts),
    ``onset`` (centre of mass starts to move), ``turn``, ``stop``, ``halt``, ``cross``;
    ``initiations`` every (cue, onset) pair, seconds (the first is ``cue``/``onset``).
    """

    index: int
    behaviour: str
    height: float
    child: bool
    look: Look
    t0: float
    xy: NDArrayF64  # (G, 2) metres
    heading: NDArrayF64  # (G,) radians, unwrapped
    speed: NDArrayF64  # (G,) m/s
    phase: NDArrayF64  # (G,) radians, cumulative
    lean: NDArrayF64  # (G,) radians
    lift: NDArrayF64  # (G,) [0, 1]
    shift: NDArrayF64  # (G,) [0, 1]
    sway_period_s: float
    sway_phase: float
    events: dict[str, float] = field(default_factory=dict)
    initiations: tuple[tuple[float, float], ...] = ()

    @property
    def grid(self) -> NDArrayF64:
        return self.t0 + GRID_DT_S * np.arange(len(self.speed))

    def centre_at(self, times: NDArrayF64) -> NDArrayF64:
        """(N,) seconds -> (N, 2) true centre, metres, to the position quantum."""
        g = self.grid
        return quantise_m(np.stack([np.interp(times, g, self.xy[:, 0]),
                                    np.interp(times, g, self.xy[:, 1])], axis=-1))

    def state_at(self, times: NDArrayF64) -> BodyState:
        """(N,) seconds -> body state at those times."""
        g = self.grid
        speed = np.interp(times, g, self.speed)
        amplitude = np.clip(speed / 1.1, 0.0, 1.0)
        shift = np.interp(times, g, self.shift)
        sway = (IDLE_SWAY_FRACTION * self.height * (1.0 - amplitude) * (1.0 - shift)
                * np.sin(2 * np.pi * times / self.sway_period_s + self.sway_phase))
        return BodyState(
            xy=self.centre_at(times),
            heading=np.interp(times, g, self.heading),
            height=np.full(len(times), self.height),
            phase=np.interp(times, g, self.phase),
            amplitude=amplitude,
            lean=np.interp(times, g, self.lean) + WALK_LEAN_RAD * amplitude,
            lift=np.interp(times, g, self.lift),
            shift=shift,
            sway=sway,
        )


def annotated_sample_mask(sample_times: NDArrayF64, ego_at_samples: NDArrayF64,
                          centres: NDArrayF64, range_m: float) -> NDArray[np.bool_]:
    """(S,) seconds, (S, 2) ego and (S, 2) pedestrian positions, metres -> (S,) which samples
    annotate the pedestrian: the hull of those at which it is within ``range_m`` of the ego,
    so that an instance's annotations are consecutive samples."""
    near = np.linalg.norm(centres - ego_at_samples, axis=1) <= range_m
    mask = np.zeros(len(sample_times), dtype=bool)
    if near.any():
        idx = np.flatnonzero(near)
        mask[idx[0] : idx[-1] + 1] = True
    return mask


def _walkable(plan: Plan, track: NDArrayF64) -> bool:
    x, y = track[:, 0], track[:, 1]
    inside = (
        (x > 5.0).all() and (x < street.LENGTH_M - 5.0).all()
        and (y > street.SOUTH_FACADE + 0.3).all() and (y < street.NORTH_FACADE - 0.3).all()
    )
    on_road = (y > street.SOUTH_KERB) & (y < street.NORTH_KERB)
    return bool(inside and ("enter_road" in plan.events or not on_road.any()))


def _acceptable(ctx: SceneContext, plan: Plan, track: NDArrayF64, others: list[NDArrayF64]) -> bool:
    if not _walkable(plan, track):
        return False
    ego_at_samples = np.stack([np.interp(ctx.sample_times, ctx.grid, ctx.ego_xy[:, i])
                               for i in range(2)], axis=-1)
    centres = np.stack([np.interp(ctx.sample_times, ctx.grid, track[:, i]) for i in range(2)],
                       axis=-1)
    mask = annotated_sample_mask(ctx.sample_times, ego_at_samples, centres,
                                 ctx.config.annotation_range_m)
    if not mask.any():
        return False
    first, last = ctx.sample_times[mask][[0, -1]]
    if last - first < MIN_ANNOTATED_S:
        return False
    for t in plan.events.values():
        if not first + EVENT_MARGIN_BEFORE_S <= t <= last - EVENT_MARGIN_AFTER_S + 0.5:
            return False
    coarse = slice(None, None, 10)
    y = track[coarse, 1]
    on_road = (y > street.SOUTH_KERB - 0.3) & (y < street.NORTH_KERB + 0.3)
    clearance = np.linalg.norm(track[coarse] - ctx.ego_xy[coarse], axis=1)
    if (clearance[on_road] < EGO_CLEARANCE_M).any():
        return False
    return all(
        np.linalg.norm(track[coarse] - other[coarse], axis=1).min() >= PERSONAL_SPACE_M
        for other in others
    )


def _draw_look(rng: np.random.Generator) -> Look:
    def pick(palette: list[tuple[int, int, int]]) -> tuple[int, int, int]:
        base = np.array(palette[rng.integers(len(palette))], dtype=float)
        # One brightness factor and a slight per-channel shift keep the hue recognisable.
        factor = rng.uniform(0.8, 1.15) * rng.uniform(0.95, 1.05, size=3)
        return tuple(int(c) for c in np.clip(base * factor, 0, 255))

    return Look(pick(_SHIRTS), pick(_TROUSERS), pick(_SKINS), pick(_HAIR),
                bool(rng.random() < 0.5))


def _pedestrian(index: int, plan: Plan, track: NDArrayF64, grid: NDArrayF64, height: float,
                child: bool, look: Look, rng: np.random.Generator) -> Pedestrian:
    stride = height * (0.35 + 0.35 * plan.speed)  # metres per gait cycle
    cycles = np.concatenate([[0.0], np.cumsum(0.5 * (plan.speed[1:] + plan.speed[:-1])
                                               / stride[1:] * GRID_DT_S)])
    for cue, onset in plan.initiations:
        # Every start is a left first step (phase0): the cycle count is made whole at the
        # onset by a jump during the standstill, where the gait amplitude is zero.
        cycles[grid >= cue] -= np.interp(onset, grid, cycles) % 1.0
    zeros = np.zeros_like(grid)
    return Pedestrian(
        index=index, behaviour=plan.behaviour, height=height, child=child, look=look,
        t0=float(grid[0]), xy=track, heading=plan.heading, speed=plan.speed,
        phase=plan.phase0 + 2 * np.pi * cycles,
        lean=zeros if plan.lean is None else plan.lean,
        lift=zeros if plan.lift is None else plan.lift,
        shift=zeros if plan.shift is None else plan.shift,
        sway_period_s=float(rng.uniform(3.0, 6.0)), sway_phase=float(rng.uniform(0, 2 * np.pi)),
        events={k: float(v) for k, v in plan.events.items()},
        initiations=tuple((float(c), float(o)) for c, o in plan.initiations),
    )


def make_pedestrians(
    config: SynthConfig, grid: NDArrayF64, ego: EgoPath, sample_times: NDArrayF64,
    rng: np.random.Generator,
) -> list[Pedestrian]:
    """The scene's pedestrians, drawn one after the other from ``rng``; a pedestrian that
    cannot be placed after a bounded number of tries is left out."""
    ego_xy, ego_yaw = ego.at(grid)
    direction = 1.0 if np.cos(ego_yaw[0]) > 0 else -1.0
    ctx = SceneContext(grid, ego_xy, direction, sample_times, config)
    names = [name for name, _ in config.behaviour_weights]
    weights = np.array([w for _, w in config.behaviour_weights], dtype=float)
    weights /= weights.sum()
    placed: list[Pedestrian] = []
    for _ in range(config.pedestrians_per_scene):
        child = bool(rng.random() < config.child_fraction)
        height = float(rng.uniform(1.05, 1.4) if child else np.clip(rng.normal(1.72, 0.08),
                                                                     1.5, 1.95))
        look = _draw_look(rng)
        behaviour = names[rng.choice(len(names), p=weights)]
        for attempt in range(TRIES_PER_PEDESTRIAN):
            # A behaviour that keeps failing (crowded road, tight window) falls back to walking.
            kind = behaviour if attempt < TRIES_PER_PEDESTRIAN // 2 else "walking"
            plan = PLANNERS[kind](ctx, rng, child)
            if plan is None:
                continue
            track = integrate(grid, plan.speed, plan.heading, plan.anchor, plan.anchor_time)
            if _acceptable(ctx, plan, track, [p.xy for p in placed]):
                placed.append(_pedestrian(len(placed), plan, track, grid, height, child, look,
                                          rng))
                break
    return placed

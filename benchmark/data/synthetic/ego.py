"""The ego vehicle's drive along the street: a smooth speed profile with stops, a gentle
lane-keeping weave, and poses at any time (yaw-only, z = 0, as nuScenes' 2-D localisation)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from benchmark.data.synthetic import street
from benchmark.data.synthetic.quantum import quantise_m
from benchmark.protocol import NDArrayF64

GRID_DT_S = 0.01
KNOT_SPACING_S = 4.0
STOP_PROBABILITY = 0.3
WEAVE_AMPLITUDE_M = 0.15


@dataclass(frozen=True)
class EgoPath:
    """The ego's pose sampled every ``GRID_DT_S`` from ``t0``; interpolated in between."""

    t0: float
    xy: NDArrayF64  # (G, 2) metres, rear-axle centre on the ground
    yaw: NDArrayF64  # (G,) radians, unwrapped

    def at(self, times: NDArrayF64) -> tuple[NDArrayF64, NDArrayF64]:
        """(N,) seconds -> ((N, 2) positions, metres, to the position quantum; (N,) yaw,
        radians)."""
        grid = self.t0 + GRID_DT_S * np.arange(len(self.yaw))
        x = np.interp(times, grid, self.xy[:, 0])
        y = np.interp(times, grid, self.xy[:, 1])
        return quantise_m(np.stack([x, y], axis=-1)), np.interp(times, grid, self.yaw)


def speed_profile(
    times: NDArrayF64, max_speed: float, rng: np.random.Generator
) -> NDArrayF64:
    """(G,) speed, m/s: random knots every few seconds (some of them stops), linearly joined
    and smoothed over one knot spacing so that acceleration stays below ~2 m/s²."""
    knots_t = np.arange(times[0] - KNOT_SPACING_S, times[-1] + 2 * KNOT_SPACING_S, KNOT_SPACING_S)
    knots_v = rng.uniform(0.35, 1.0, size=len(knots_t)) * max_speed
    knots_v[rng.random(len(knots_t)) < STOP_PROBABILITY] = 0.0
    speed = np.interp(times, knots_t, knots_v)
    width = int(round(KNOT_SPACING_S / 2 / GRID_DT_S))
    kernel = np.ones(width) / width
    padded = np.pad(speed, (width, width), mode="edge")
    return np.convolve(padded, kernel, mode="same")[width:-width]


def make_ego_path(
    t_start: float, t_end: float, max_speed: float, rng: np.random.Generator
) -> EgoPath:
    """A drive in the right-hand lane, east- or westbound, covering [t_start, t_end] s."""
    times = np.arange(t_start, t_end + GRID_DT_S, GRID_DT_S)
    eastbound = bool(rng.random() < 0.5)
    speed = speed_profile(times, max_speed, rng)
    distance = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * GRID_DT_S)])
    span = street.LENGTH_M - 2 * 120.0 - distance[-1]
    start = 120.0 + rng.uniform(0.0, max(span, 0.0))
    wavelength = rng.uniform(60.0, 120.0)
    phase = rng.uniform(0, 2 * np.pi)
    if eastbound:
        x = start + distance
        lane = street.CENTRE_Y - street.ROAD_HALF_WIDTH / 2
        heading = 0.0
    else:
        x = street.LENGTH_M - start - distance
        lane = street.CENTRE_Y + street.ROAD_HALF_WIDTH / 2
        heading = np.pi
    # The weave is a function of position, so the yaw stays defined while standing still.
    k = 2 * np.pi / wavelength
    y = lane + WEAVE_AMPLITUDE_M * np.sin(k * x + phase)
    slope = WEAVE_AMPLITUDE_M * k * np.cos(k * x + phase)
    yaw = heading + np.arctan(slope)
    return EgoPath(float(times[0]), np.stack([x, y], axis=-1), yaw)

"""Agent-centred coordinate frames: world histories in, network inputs out, and back.

The agent frame of an instance has its origin at the t0 position and its +x axis along the
heading estimated from the history. World = R(theta) @ agent + p0.

Heading (robust for a standing pedestrian): the mean of the history's step velocities,
weighted linearly toward recent steps (weight i for the step ending at history row i), gives
a speed s and a direction phi. The rotation is theta = alpha(s) * phi, where alpha blends
smoothly (smoothstep) from 0 at s <= ``HEADING_SPEED_LOW_MPS`` to 1 at
s >= ``HEADING_SPEED_HIGH_MPS``. A standing pedestrian's jitter therefore never spins its
frame: it keeps the world orientation, so the network can still learn a world-frame prior
for where people start walking. Speeds, not displacements, make the thresholds independent
of the sampling rate.
"""

from __future__ import annotations

import numpy as np

from benchmark.protocol import NDArrayF64

#: Below this weighted history speed (m/s) the frame keeps the world orientation.
HEADING_SPEED_LOW_MPS = 0.1
#: Above this weighted history speed (m/s) the frame follows the estimated heading.
HEADING_SPEED_HIGH_MPS = 0.3
#: Channels of :func:`motion_features`: x, y (m), vx, vy (m/s) in the agent frame.
MOTION_CHANNELS = 4


def step_velocities(positions: NDArrayF64, timestamps: NDArrayF64) -> NDArrayF64:
    """(B, H-1, 2) velocities between consecutive history rows, m/s.

    Args:
        positions: (B, H, 2) positions, metres.
        timestamps: (H,) seconds relative to t0.
    """
    dt = np.diff(timestamps)
    return np.diff(positions, axis=1) / dt[None, :, None]


def estimate_heading(
    positions: NDArrayF64,
    timestamps: NDArrayF64,
    *,
    speed_low_mps: float = HEADING_SPEED_LOW_MPS,
    speed_high_mps: float = HEADING_SPEED_HIGH_MPS,
) -> NDArrayF64:
    """(B,) rotation angle of each agent frame, radians (0 for standing pedestrians).

    Args:
        positions: (B, H, 2) world positions, metres; H >= 2.
        timestamps: (H,) seconds relative to t0.
        speed_low_mps: weighted speed (m/s) at and below which the angle is 0.
        speed_high_mps: weighted speed (m/s) at and above which the angle is the heading.
    """
    velocities = step_velocities(positions, timestamps)
    weights = np.arange(1, velocities.shape[1] + 1, dtype=np.float64)
    mean = np.einsum("bti,t->bi", velocities, weights / weights.sum())
    speed = np.hypot(mean[:, 0], mean[:, 1])
    ramp = np.clip((speed - speed_low_mps) / (speed_high_mps - speed_low_mps), 0.0, 1.0)
    alpha = ramp * ramp * (3.0 - 2.0 * ramp)
    return alpha * np.arctan2(mean[:, 1], mean[:, 0])


def rotations(theta: NDArrayF64) -> NDArrayF64:
    """(B, 2, 2) rotation matrices R(theta) mapping agent to world axes.

    Args:
        theta: (B,) angles, radians.
    """
    cos, sin = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([cos, -sin], -1), np.stack([sin, cos], -1)], -2)


def to_agent(points: NDArrayF64, origin: NDArrayF64, rotation: NDArrayF64) -> NDArrayF64:
    """(B, ..., 2) points in each agent frame, metres.

    Args:
        points: (B, ..., 2) world positions, metres.
        origin: (B, 2) world position of each agent at t0, metres.
        rotation: (B, 2, 2) agent-to-world rotations.
    """
    cos, sin = rotation_cos_sin(rotation, points.ndim - 1)
    shifted = points - origin.reshape(len(origin), *([1] * (points.ndim - 2)), 2)
    x, y = shifted[..., 0], shifted[..., 1]
    # Rᵀ applied to each point, written out: several times faster than einsum here.
    return np.stack([cos * x + sin * y, cos * y - sin * x], axis=-1)


def to_world(points: NDArrayF64, origin: NDArrayF64, rotation: NDArrayF64) -> NDArrayF64:
    """(B, ..., 2) agent-frame points mapped back to world metres (inverse of to_agent).

    Args:
        points: (B, ..., 2) positions in each agent frame, metres.
        origin: (B, 2) world position of each agent at t0, metres.
        rotation: (B, 2, 2) agent-to-world rotations.
    """
    cos, sin = rotation_cos_sin(rotation, points.ndim - 1)
    x, y = points[..., 0], points[..., 1]
    shift = origin.reshape(len(origin), *([1] * (points.ndim - 2)), 2)
    return np.stack([cos * x - sin * y, sin * x + cos * y], axis=-1) + shift


def rotation_cos_sin(rotation: NDArrayF64, ndim: int) -> tuple[NDArrayF64, NDArrayF64]:
    """cos and sin of each (B, 2, 2) rotation, shaped (B, 1, ...) to broadcast over arrays
    of ``ndim`` dimensions whose first one is B."""
    shape = (len(rotation), *([1] * (ndim - 1)))
    return rotation[:, 0, 0].reshape(shape), rotation[:, 1, 0].reshape(shape)


def motion_features(agent_positions: NDArrayF64, timestamps: NDArrayF64) -> NDArrayF64:
    """(B, H, 4) per-step network inputs: agent-frame x, y (m) and vx, vy (m/s).

    The first row's velocity repeats the second's, so every row has a velocity.

    Args:
        agent_positions: (B, H, 2) history in the agent frame, metres; H >= 2.
        timestamps: (H,) seconds relative to t0.
    """
    velocities = step_velocities(agent_positions, timestamps)
    velocities = np.concatenate([velocities[:, :1], velocities], axis=1)
    return np.concatenate([agent_positions, velocities], axis=-1)

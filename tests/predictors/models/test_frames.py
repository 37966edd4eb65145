"""Agent-centred frames: heading estimate, round trips, covariance rotation, features."""

from __future__ import annotations

import numpy as np
import pytest

from predictors.models import frames

TIMES = np.arange(-9, 1) * 0.1


def _walk(speed: float, heading: float, steps: int = 10) -> np.ndarray:
    direction = np.array([np.cos(heading), np.sin(heading)])
    return np.array([3.0, -2.0]) + speed * (TIMES[-steps:, None] * direction)


@pytest.mark.parametrize(
    ("case", "speed", "heading", "expected"),
    [
        ("walking north", 1.4, np.pi / 2, np.pi / 2),
        ("walking south-west", 1.0, -3 * np.pi / 4, -3 * np.pi / 4),
        ("standing", 0.0, 1.0, 0.0),
        ("shuffling below the low threshold", 0.08, 2.0, 0.0),
        ("half-way through the blend", 0.2, 1.0, 0.5),
    ],
)
def test_heading(case: str, speed: float, heading: float, expected: float) -> None:
    theta = frames.estimate_heading(_walk(speed, heading)[None], TIMES)
    assert theta == pytest.approx([expected], abs=1e-9), case


def test_standing_jitter_never_turns_the_frame_much() -> None:
    rng = np.random.default_rng(0)
    jitter = np.array([5.0, 5.0]) + rng.normal(0.0, 0.005, size=(1000, 10, 2))
    assert np.abs(frames.estimate_heading(jitter, TIMES)).max() < 0.05


def test_heading_is_continuous_in_speed() -> None:
    speeds = np.linspace(0.0, 0.5, 501)
    histories = np.stack([_walk(s, 1.2) for s in speeds])
    theta = frames.estimate_heading(histories, TIMES)
    assert np.abs(np.diff(theta)).max() < 0.01
    assert np.all(np.diff(theta) >= -1e-12)  # monotone blend from 0 to the heading


def test_recent_steps_weigh_more() -> None:
    # East for the first half, north for the second: the heading leans north.
    history = np.zeros((1, 10, 2))
    history[0, 1:6, 0] = np.arange(1, 6) * 0.1
    history[0, 6:, 0] = 0.5
    history[0, 6:, 1] = np.arange(1, 5) * 0.1
    assert np.pi / 4 < frames.estimate_heading(history, TIMES)[0] < np.pi / 2


def test_to_agent_and_back_round_trip_and_put_the_walk_on_plus_x() -> None:
    history = _walk(1.2, 2.5)[None]
    rotation = frames.rotations(frames.estimate_heading(history, TIMES))
    agent = frames.to_agent(history, history[:, -1], rotation)
    np.testing.assert_allclose(agent[0, :, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(agent[0, :, 0], 1.2 * TIMES, atol=1e-12)
    back = frames.to_world(agent, history[:, -1], rotation)
    np.testing.assert_allclose(back, history, atol=1e-12)


def test_to_world_broadcasts_over_modes_and_steps() -> None:
    rng = np.random.default_rng(1)
    points = rng.normal(size=(4, 5, 30, 2))
    origin, rotation = rng.normal(size=(4, 2)), frames.rotations(rng.uniform(-3, 3, size=4))
    expected = np.einsum("bij,bktj->bkti", rotation, points) + origin[:, None, None]
    np.testing.assert_allclose(frames.to_world(points, origin, rotation), expected, atol=1e-12)


def test_motion_features_are_positions_and_velocities() -> None:
    agent = np.zeros((1, 10, 2))
    agent[0, :, 0] = 1.5 * TIMES
    features = frames.motion_features(agent, TIMES)
    assert features.shape == (1, 10, frames.MOTION_CHANNELS)
    np.testing.assert_allclose(features[0, :, :2], agent[0])
    np.testing.assert_allclose(features[0, :, 2], 1.5)
    np.testing.assert_allclose(features[0, :, 3], 0.0)

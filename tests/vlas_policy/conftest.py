"""The limit check every /joint_cmd test applies: finite differences at the cycle period."""

import numpy as np
import pytest

# Relative tolerance on each limit. ruckig's trajectories are exactly jerk-limited and C2 at
# the cycle boundaries, so finite differences only see float rounding (about 1e-9 here).
LIMIT_RTOL = 1e-6


def limit_ratios(positions, dt, limits, start=None) -> dict:
    """Largest |value| / limit for position (as overshoot), velocity, acceleration and jerk.

    `start` (a state at rest before the first sample) is prepended three times, so the first
    samples are checked against standing still.
    """
    p = np.asarray(positions, dtype=float)
    if start is not None:
        p = np.vstack([np.tile(np.asarray(start, dtype=float), (3, 1)), p])
    span = limits.upper - limits.lower
    over = np.maximum(limits.lower - p, p - limits.upper) / span
    return {
        "position": float(np.max(over, initial=-1.0)) + 1.0,  # <= 1: inside
        "velocity": float(np.max(np.abs(np.diff(p, 1, axis=0)) / dt / limits.velocity)),
        "acceleration": float(np.max(np.abs(np.diff(p, 2, axis=0)) / dt**2 / limits.acceleration)),
        "jerk": float(np.max(np.abs(np.diff(p, 3, axis=0)) / dt**3 / limits.jerk)),
    }


def assert_within_limits(positions, dt, limits, start=None, scale=1.0):
    ratios = limit_ratios(positions, dt, limits, start)
    for key, r in ratios.items():
        bound = 1.0 if key == "position" else scale
        assert r <= bound * (1.0 + LIMIT_RTOL), f"{key} limit exceeded: {r:.9f} x limit"
    return ratios


@pytest.fixture
def within_limits():
    return assert_within_limits

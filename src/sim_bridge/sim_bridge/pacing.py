"""How many physics steps a wall-clock tick of sim_node runs (no rclpy: unit-tested directly)."""

from __future__ import annotations

import math


def steps_due(behind_s: float, dt: float, max_catch_up_s: float) -> tuple[int, float]:
    """(physics steps to run now, lag to drop) for a sim `behind_s` behind the wall clock.

    At most `max_catch_up_s` (at least one step) is stepped per tick; a lag beyond one more
    tick's worth is dropped rather than made up, so a machine too slow for real time runs the
    sim slower instead of ever-longer bursts; a fraction of a step is kept for the next tick."""
    cap = max(1, round(max_catch_up_s / dt))
    n = max(0, min(math.floor(behind_s / dt), cap))
    return n, max(0.0, behind_s - (n + cap) * dt)

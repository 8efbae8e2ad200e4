"""sim_node's pacing: real time when the machine keeps up, slower (never bursts) when not."""

import pytest
from sim_bridge.pacing import steps_due

DT = 1.0 / 240


def run(tick_cost_s: float, step_cost_s: float, seconds: float, max_catch_up_s: float):
    """Simulate sim_node's loop on a machine where a tick costs `tick_cost_s` plus
    `step_cost_s` per physics step; returns (sim seconds, wall seconds, most steps in a tick)."""
    wall = sim_start = sim = 0.0
    period = 1.0 / 120
    most = 0
    while wall < seconds:
        n, dropped = steps_due(wall - (sim - sim_start), DT, max_catch_up_s)
        sim += n * DT
        sim_start -= dropped
        most = max(most, n)
        wall += max(period, tick_cost_s + n * step_cost_s)
    return sim, wall, most


def test_a_machine_that_keeps_up_runs_in_real_time_without_dropping():
    sim, wall, most = run(0.001, 0.001, 10.0, 0.5)
    assert sim == pytest.approx(wall, abs=4 * DT)  # the last tick's steps still due
    assert most <= 3


@pytest.mark.parametrize("cap", [0.5, 1.0 / 120])
def test_a_slow_machine_runs_the_sim_slower_in_bounded_ticks(cap):
    # 5 ms per physics step: real time would need 1.2 s of CPU per second.
    sim, wall, most = run(0.004, 0.005, 10.0, cap)
    assert most <= max(1, round(cap / DT))  # never a burst longer than the cap
    assert 0.2 * wall < sim < 0.85 * wall  # slower than real time, but running


def test_a_stall_is_dropped_not_made_up():
    n, dropped = steps_due(3.0, DT, 0.5)
    assert n == 120 and dropped == pytest.approx(2.0)
    n, dropped = steps_due(2.5 * DT, DT, 0.5)
    assert (n, dropped) == (2, 0.0)  # the half step waits for the next tick
    assert steps_due(-0.01, DT, 0.5) == (0, 0.0)  # ahead of the wall (a reset): wait


def test_after_a_stall_the_sim_is_back_to_small_real_time_ticks():
    behind, sizes = 1.5, []  # e.g. the other nodes loading their models
    for _ in range(240):
        n, dropped = steps_due(behind, DT, 0.5)
        sizes.append(n)
        behind = behind - n * DT - dropped + 1.0 / 120  # a tick later, on a fast machine
    assert sizes[0] == 120 and max(sizes[5:]) <= 3

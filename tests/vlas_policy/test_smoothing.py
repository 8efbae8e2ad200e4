"""The ruckig streamer: every output sequence stays within position, velocity, acceleration
and jerk limits by finite differences at the cycle period, whatever the targets do."""

import numpy as np
import pytest
from vlas_description.robots import ROBOTS, load_robot
from vlas_policy.smoothing import JointCommand, JointStreamer

RATE_HZ = 125.0
DT = 1.0 / RATE_HZ


def run(streamer, targets_at, n):
    """Step `n` cycles; `targets_at(k)` returns a target (or None: keep, "brake": brake)."""
    out = []
    for k in range(n):
        t = targets_at(k)
        if isinstance(t, str):
            streamer.brake()
        elif t is not None:
            streamer.set_target(t)
        out.append(streamer.step())
    return out


def start_state(robot):
    return np.append(robot.home, robot.gripper_closed)


@pytest.mark.parametrize("name", ROBOTS)
def test_random_targets_stay_within_limits(name, within_limits):
    robot = load_robot(name)
    lim = robot.limits
    rng = np.random.default_rng(1)
    s = JointStreamer(lim, RATE_HZ)
    q0 = start_state(robot)
    s.reset(q0)
    cmds = run(s, lambda k: rng.uniform(lim.lower, lim.upper) if k % 9 == 0 else None, 3000)
    ratios = within_limits([c.position for c in cmds], DT, lim, start=q0)
    assert ratios["velocity"] > 0.5  # the test drove the arm hard, not just idling
    assert s.errors == 0 and s.clamps == 0
    vel = np.array([c.velocity for c in cmds])
    assert np.all(np.abs(vel) <= lim.velocity * (1 + 1e-6))


@pytest.mark.parametrize("name", ROBOTS)
def test_adversarial_targets_stay_within_limits(name, within_limits):
    """Full-range jumps, reversals every cycle, targets far outside the limits, brakes."""
    robot = load_robot(name)
    lim = robot.limits
    s = JointStreamer(lim, RATE_HZ)
    q0 = start_state(robot)
    s.reset(q0)
    far_hi, far_lo = lim.upper + 10.0, lim.lower - 10.0

    def targets(k):
        phase = k // 400
        if phase == 0:  # bang-bang across the whole range, switching every 50 cycles
            return far_hi if (k // 50) % 2 else far_lo
        if phase == 1:  # reverse every single cycle
            return far_hi if k % 2 else far_lo
        if phase == 2:  # brake in the middle of fast motion, then restart
            return "brake" if k % 100 == 60 else (far_hi if k % 100 == 0 else None)
        return q0 if k % 3 == 0 else lim.upper  # chatter between two targets

    cmds = run(s, targets, 1600)
    pos = np.array([c.position for c in cmds])
    within_limits(pos, DT, lim, start=q0)
    assert np.all(pos >= lim.lower) and np.all(pos <= lim.upper)
    assert s.errors == 0 and s.clamps == 0


def test_scaled_limits_are_respected(within_limits):
    robot = load_robot("ur5")
    s = JointStreamer(robot.limits, RATE_HZ, limit_scale=0.25)
    q0 = start_state(robot)
    s.reset(q0)
    cmds = run(s, lambda k: q0 + (1.0 if (k // 200) % 2 else -1.0), 800)
    within_limits([c.position for c in cmds], DT, robot.limits, start=q0, scale=0.25)


def test_retarget_mid_motion_is_continuous():
    robot = load_robot("ur5")
    s = JointStreamer(robot.limits, RATE_HZ)
    q0 = start_state(robot)
    s.reset(q0)
    before = run(s, lambda k: q0 + 0.5 if k == 0 else None, 40)
    after = run(s, lambda k: q0 - 0.5 if k == 0 else None, 3)
    # Velocity and acceleration change by at most one cycle's worth of acceleration / jerk.
    dv = np.abs(after[0].velocity - before[-1].velocity)
    da = np.abs(after[0].acceleration - before[-1].acceleration)
    assert np.all(dv <= robot.limits.acceleration * DT * (1 + 1e-6))
    assert np.all(da <= robot.limits.jerk * DT * (1 + 1e-6))
    assert np.max(np.abs(before[-1].velocity)) > 0.1  # it really was moving


def test_brake_stops_and_holds():
    robot = load_robot("ur5")
    s = JointStreamer(robot.limits, RATE_HZ)
    q0 = start_state(robot)
    s.reset(q0)
    goal = q0 + np.append(np.full(6, 1.0), 0.03)
    run(s, lambda k: goal if k == 0 else None, 40)
    s.brake()
    cmds = run(s, lambda k: None, 250)
    assert s.at_rest
    rest = np.array([c.position for c in cmds[-50:]])
    assert np.ptp(rest, axis=0).max() < 1e-12
    assert np.all(np.abs(rest[-1] - goal) > 0.005)  # stopped short of the old goal


def test_reaches_a_target_and_settles():
    robot = load_robot("panda")
    s = JointStreamer(robot.limits, RATE_HZ)
    q0 = start_state(robot)
    s.reset(q0)
    goal = q0 + np.array([0.3, -0.2, 0.1, 0.2, -0.3, 0.1, 0.2, 0.03])
    cmds = run(s, lambda k: goal if k == 0 else None, 500)
    np.testing.assert_allclose(cmds[-1].position, goal, atol=1e-9)
    assert s.at_rest


def test_bad_targets_raise_and_step_needs_a_start():
    robot = load_robot("ur5")
    s = JointStreamer(robot.limits, RATE_HZ)
    with pytest.raises(RuntimeError, match="reset"):
        s.step()
    s.reset(start_state(robot))
    with pytest.raises(ValueError, match="finite"):
        s.set_target(np.full(7, np.nan))
    with pytest.raises(ValueError, match="finite"):
        s.set_target(np.zeros(3))
    with pytest.raises(ValueError, match="limit_scale"):
        JointStreamer(robot.limits, RATE_HZ, limit_scale=0.0)


def test_the_limit_check_catches_a_jump(within_limits):
    robot = load_robot("ur5")
    q0 = start_state(robot)
    ramp = [q0 + 1e-4 * k for k in range(10)]
    within_limits(ramp[:1], DT, robot.limits, start=q0)
    with pytest.raises(AssertionError, match="acceleration|jerk"):
        within_limits(ramp, DT, robot.limits, start=q0)  # a velocity step
    with pytest.raises(AssertionError, match="position"):
        within_limits([robot.limits.upper + 0.01], DT, robot.limits, start=robot.limits.upper)


def test_the_output_guard_clamps_and_counts_a_bad_update():
    robot = load_robot("ur5")
    lim = robot.limits
    s = JointStreamer(lim, RATE_HZ)
    q0 = start_state(robot)
    s.reset(q0)
    zero = np.zeros_like(q0)
    s._update = lambda: JointCommand(q0 + 1.0, zero + 100.0, zero + 1e3)  # a broken update
    cmd = s.step()
    assert s.clamps == 1
    assert np.all(np.abs(cmd.position - q0) <= lim.velocity * DT * (1 + 1e-6))
    assert np.all(np.abs(cmd.velocity) <= lim.velocity * (1 + 1e-6))
    assert np.all(np.abs(cmd.acceleration) <= lim.jerk * DT * (1 + 1e-6))
    s._update = lambda: JointCommand(zero + np.nan, zero, zero)
    np.testing.assert_array_equal(s.step().position, cmd.position)  # non-finite: hold
    assert s.clamps == 2

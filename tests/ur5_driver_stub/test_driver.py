"""The driver stub core: what it accepts, what it rejects, the watchdog, the emulated arm."""

import numpy as np
import pytest
from ur5_driver_stub.driver import DriverParams, DriverStub

PERIOD = 1.0 / 125.0


@pytest.fixture
def stub():
    return DriverStub(DriverParams())


def cmd(stub, q, t, velocities=(), names=None):
    names = list(stub.names) if names is None else names
    return stub.command(names, list(q), list(velocities), stamp_s=t, now_s=t)


def test_accepts_a_slow_stream_and_forwards_arm_joints_in_ur_order(stub):
    q = stub.measured.copy()
    for k in range(1, 50):
        q[:6] += 0.01  # 1.25 rad/s
        v = cmd(stub, q, k * PERIOD)
        assert v.accepted, v.reason
        assert v.forward == q[:6].tolist()
    assert stub.names[:6] == (
        "shoulder_pan_joint",
        "shoulder_lift_joint",
        "elbow_joint",
        "wrist_1_joint",
        "wrist_2_joint",
        "wrist_3_joint",
    )
    assert stub.rejected == 0 and stub.accepted == 49


def test_names_may_come_in_any_order_and_the_gripper_is_optional(stub):
    names = list(reversed(stub.names[:6]))
    q = stub.measured[:6][::-1].copy()
    v = cmd(stub, q, PERIOD, names=names)
    assert v.accepted, v.reason
    np.testing.assert_allclose(v.forward, stub.measured[:6])


@pytest.mark.parametrize(
    "mutate,reason",
    [
        (lambda n, q: (n + ["extra_joint"], q + [0.0]), "unknown joints"),
        (lambda n, q: (n[1:], q[1:]), "missing arm joints"),
        (lambda n, q: (n, q[:-1]), "names but"),
        (lambda n, q: (n, [np.nan] + q[1:]), "non-finite"),
        (lambda n, q: (n, [np.inf] + q[1:]), "non-finite"),
        (lambda n, q: (n, q[:2] + [3.5] + q[3:]), "outside the limits"),  # elbow > pi
        (lambda n, q: (n, q[:6] + [0.05]), "outside the limits"),  # gripper > 0.04
        (lambda n, q: (n, [q[0] + 0.2] + q[1:]), "faster than the velocity limit"),
        (lambda n, q: ([n[0]] + n[:-1], q), "duplicate"),
    ],
)
def test_rejects_bad_commands_and_holds(stub, mutate, reason):
    before = stub.target.copy()
    names, q = mutate(list(stub.names), stub.measured.tolist())
    v = cmd(stub, q, PERIOD, names=names)
    assert not v.accepted and reason in v.reason
    assert stub.rejected == 1
    np.testing.assert_array_equal(stub.target, before)


def test_rejects_velocities_over_the_limit(stub):
    q = stub.measured.tolist()
    v = cmd(stub, q, PERIOD, velocities=[10.0] + [0.0] * 6)
    assert not v.accepted and "velocities" in v.reason


def test_velocity_uses_the_elapsed_time_between_commands(stub):
    q = stub.measured.copy()
    assert cmd(stub, q, 1.0).accepted
    q[0] += 0.1  # 0.1 rad in 50 ms = 2 rad/s: fine
    assert cmd(stub, q, 1.05).accepted
    q[0] += 0.1  # 0.1 rad in 8 ms = 12.5 rad/s: too fast
    assert not cmd(stub, q, 1.058).accepted


def test_watchdog_holds_where_the_arm_is(stub):
    q = stub.measured.copy()
    assert cmd(stub, q, 0.0).accepted
    q[0] += 0.02
    assert cmd(stub, q, PERIOD).accepted
    assert not stub.check_watchdog(0.1)
    stub.emulate(0.005)  # the arm is part way to the target
    assert stub.check_watchdog(0.5)
    assert not stub.check_watchdog(0.6)  # trips once
    np.testing.assert_array_equal(stub.target, stub.measured)
    # After a long silence a command far from the arm is still a jump.
    far = stub.measured.copy()
    far[0] += 0.3
    assert not cmd(stub, far, 5.0).accepted


def test_emulated_arm_tracks_the_target_within_the_velocity_limit(stub):
    q0 = stub.measured.copy()
    goal = q0.copy()
    goal[:6] += 0.02
    goal[6] -= 0.001  # the gripper closes a little
    assert cmd(stub, goal, PERIOD).accepted
    prev = q0
    for _ in range(200):
        q = stub.emulate(PERIOD)
        assert np.all(np.abs(q - prev) <= stub.limits.velocity * PERIOD + 1e-12)
        prev = q
    np.testing.assert_allclose(q, goal, atol=1e-6)


def test_params_name_the_bad_field():
    with pytest.raises(ValueError, match="watchdog_s"):
        DriverParams(watchdog_s=0.0)

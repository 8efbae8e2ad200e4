"""ur5_driver_stub as a process: garbage on /joint_cmd never moves the emulated arm and is
reported; a valid stream is forwarded in UR order and tracked; silence trips the watchdog."""

import time

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from vlas_common.qos import COMMAND_QOS, SENSOR_QOS, STATUS_QOS
from vlas_common.status import decode_event
from vlas_description.robots import load_robot

from vlas_common import topics

pytestmark = pytest.mark.ros


def spin_for(client, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        client.executor.spin_once(timeout_sec=0.002)


def named(names, positions):
    msg = JointState()
    msg.name, msg.position = list(names), [float(p) for p in positions]
    return msg


def test_driver_stub_filters_forwards_and_watches(ros_graph, ros_client):
    robot = load_robot("ur5")
    ros_graph.start("ur5_driver_stub", "ur5_driver_stub", params={"watchdog_s": 0.2})
    states = ros_client.collect(topics.JOINT_STATES, SENSOR_QOS)
    forward = ros_client.collect(topics.FORWARD_POSITION_COMMANDS, COMMAND_QOS)
    status = ros_client.collect(topics.STATUS, STATUS_QOS)
    pub = ros_client.node.create_publisher(JointState, topics.JOINT_CMD.name, COMMAND_QOS)
    ros_client.wait_for(
        lambda: (
            len(states) > 5
            and pub.get_subscription_count() > 0
            and ros_client.node.count_publishers(topics.STATUS.name) >= 1
        ),
        30.0,
        "/joint_states from the standalone ur5_driver_stub",
    )
    home = np.array(states[-1].position)
    np.testing.assert_allclose(home[:6], robot.home)

    names = list(robot.joint_names)
    garbage = [
        named(names, [np.nan] * 7),
        named(names[:5], home[:5]),
        named(names + ["bogus"], list(home) + [0.0]),
        named(names, list(home[:2]) + [4.0] + list(home[3:])),
        named(names, list(home[:6] + 1.0) + [home[6]]),  # a 1 rad jump
    ]
    for msg in garbage:
        pub.publish(msg)
    ros_client.wait_for(
        lambda: sum(decode_event(m.data)["event"] == "command_rejected" for m in status) >= 5,
        10.0,
        "five command_rejected events",
    )
    spin_for(ros_client, 0.3)
    assert not forward
    np.testing.assert_allclose(states[-1].position, home, atol=1e-12)

    # A valid slow stream: shoulder_pan +0.2 rad over 0.5 s.
    q = home.copy()
    for _ in range(50):
        q[0] += 0.004
        pub.publish(named(names, q))
        spin_for(ros_client, 0.01)
    spin_for(ros_client, 0.5)
    assert len(forward) >= 45
    assert all(len(m.data) == 6 for m in forward)
    assert any(np.array_equal(m.data, q[:6]) for m in forward)  # the last accepted target
    np.testing.assert_allclose(forward[-1].data, q[:6], atol=1e-3)  # the watchdog's hold
    np.testing.assert_allclose(states[-1].position[:6], q[:6], atol=1e-3)
    events = [decode_event(m.data)["event"] for m in status]
    assert "watchdog_hold" in events  # the stream stopped 0.5 s ago
    assert events.count("command_rejected") == 5
    assert ros_graph.nodes[0].alive()

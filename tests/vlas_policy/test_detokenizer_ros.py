"""detokenizer_node and ur5_driver_stub (standalone) as real processes over DDS: token chunks
in, limit-respecting /joint_cmd and forward-controller commands out, the emulated arm moves
the TCP the commanded way; garbage chunks give /vlas/status events and no motion."""

import time

import numpy as np
import pytest
from std_msgs.msg import Int32MultiArray, MultiArrayDimension
from vlas_common.qos import COMMAND_QOS, SENSOR_QOS, STATUS_QOS
from vlas_common.status import decode_event
from vlas_description.kinematics import Kinematics
from vlas_description.robots import load_robot

from vlas_common import topics
from vlas_policy import action_tokens as tok

pytestmark = pytest.mark.ros

VOCAB = tok.DEFAULT_VOCAB_SIZE
DT = 1.0 / 125.0
STARTUP_S = 30.0


def spin_until(client, predicate, timeout_s, what):
    """Spin without sleeping (hundreds of messages a second arrive), until `predicate`."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        client.executor.spin_once(timeout_sec=0.002)
        if predicate():
            return
    raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def spin_for(client, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        client.executor.spin_once(timeout_sec=0.002)


def tokens_msg(ids, dims):
    msg = Int32MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(label=label, size=size, stride=stride)
        for label, size, stride in zip(("step", "token"), dims, (dims[0] * 7, 7), strict=False)
    ]
    msg.data = [int(i) for i in np.asarray(ids).reshape(-1)]
    return msg


def contiguous_runs(msgs):
    """Split /joint_cmd messages where the stamps show a gap (a message not received)."""
    stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in msgs])
    cuts = np.flatnonzero(np.diff(stamps) > 1.5 * DT) + 1
    return [r for r in np.split(np.arange(len(msgs)), cuts) if len(r) >= 4]


def events(status_msgs, node, name):
    out = []
    for m in status_msgs:
        evt = decode_event(m.data)
        if evt["node"] == node and evt["event"] == name:
            out.append(evt)
    return out


def test_token_chunks_drive_the_emulated_ur5(ros_graph, ros_client, within_limits):
    robot = load_robot("ur5")
    kin = Kinematics(robot)
    ros_graph.start("ur5_driver_stub", "ur5_driver_stub", params={"standalone": True})
    ros_graph.start("vlas_policy", "detokenizer_node", params={"robot": "ur5"})
    cmds = ros_client.collect(topics.JOINT_CMD, COMMAND_QOS)
    forward = ros_client.collect(topics.FORWARD_POSITION_COMMANDS, COMMAND_QOS)
    states = ros_client.collect(topics.JOINT_STATES, SENSOR_QOS)
    status = ros_client.collect(topics.STATUS, STATUS_QOS)
    pub = ros_client.node.create_publisher(Int32MultiArray, topics.ACTION_TOKENS.name, COMMAND_QOS)
    spin_until(
        ros_client,
        lambda: (
            len(forward) > 20
            and len(cmds) > 20
            and len(states) > 20
            and pub.get_subscription_count() > 0
            and ros_client.node.count_publishers(topics.STATUS.name) >= 2
        ),
        STARTUP_S,
        "/forward_position_controller/commands from the stub fed by detokenizer_node",
    )
    assert all(len(m.data) == 6 and np.all(np.isfinite(m.data)) for m in forward)
    assert list(cmds[-1].name) == list(robot.joint_names)

    def tcp_now():
        by_name = dict(zip(states[-1].name, states[-1].position, strict=True))
        return kin.fk(np.array([by_name[n] for n in robot.arm_joints])).pos

    # Garbage: wrong layout, ids outside the action range, a ragged chunk.
    p_before = tcp_now()
    garbage = [
        tokens_msg(np.full(30, VOCAB - 1), (5, 6)),
        tokens_msg(np.full(35, 7), (5, 7)),
        tokens_msg(np.full(10, VOCAB - 1), (2, 5)),
    ]
    for msg in garbage:
        pub.publish(msg)
    spin_until(
        ros_client,
        lambda: len(events(status, "detokenizer_node", "chunk_rejected")) >= 3,
        10.0,
        "three chunk_rejected events: " + ros_graph.logs()[-3000:],
    )
    spin_for(ros_client, 0.5)
    assert np.linalg.norm(tcp_now() - p_before) < 1e-6  # garbage never moved it

    # Two chunks of "+x at full step, gripper open", the second replacing the first.
    n_cmd0 = len(cmds)
    a = np.zeros(7)
    a[0], a[6] = 1.0, 1.0
    pub.publish(tokens_msg(tok.encode(np.tile(a, (5, 1)), VOCAB), (5, 7)))
    spin_for(ros_client, 0.3)
    pub.publish(tokens_msg(tok.encode(np.tile(a, (5, 1)), VOCAB), (5, 7)))
    spin_for(ros_client, 2.0)
    moved = tcp_now() - p_before
    assert moved[0] > 0.06, moved  # at least 3 of the 8..10 steps of 2 cm got executed
    assert abs(moved[1]) < 0.01 and abs(moved[2]) < 0.01, moved
    assert len(events(status, "detokenizer_node", "chunk_accepted")) == 2

    # Every /joint_cmd within the UR5 limits. The stamps are the trajectory's sample times
    # (multiples of the cycle period; a tick the loaded machine missed shows as a gap): velocity
    # over every pair of messages, acceleration and jerk by finite differences on the runs
    # without a gap.
    sent = cmds[n_cmd0:]
    pos = np.array([m.position for m in sent])
    stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in sent])
    gaps = np.diff(stamps)
    assert np.all(gaps > 0.5 * DT)
    speed = np.abs(np.diff(pos, axis=0)) / gaps[:, None]
    assert np.all(speed <= robot.limits.velocity * (1 + 1e-6))
    runs = contiguous_runs(sent)
    assert sum(len(r) for r in runs) > 50
    for r in runs:
        pos = np.array([sent[i].position for i in r])
        within_limits(pos, DT, robot.limits)
        vel = np.abs(np.array([sent[i].velocity for i in r]))
        assert np.all(vel <= robot.limits.velocity * (1 + 1e-6))
    assert not events(status, "ur5_driver_stub", "command_rejected"), ros_graph.logs()
    for node in ros_graph.nodes:
        assert node.alive(), node.log()

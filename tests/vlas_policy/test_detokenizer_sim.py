"""detokenizer_node driving the pybullet cell (sim_node) on sim time: the sim arm follows the
detokenizer's /joint_cmd to the commanded TCP pose."""

import time

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Int32MultiArray, MultiArrayDimension
from vlas_common.qos import COMMAND_QOS, SENSOR_QOS, STATUS_QOS
from vlas_common.status import decode_event
from vlas_description.ee_action import POS_SCALE_M
from vlas_description.kinematics import Kinematics
from vlas_description.robots import load_robot

from vlas_common import topics
from vlas_policy import action_tokens as tok

pytestmark = pytest.mark.ros

STARTUP_S = 40.0


def spin_for(client, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        client.executor.spin_once(timeout_sec=0.002)


def chunk_msg(actions):
    a = np.asarray(actions, dtype=float)
    msg = Int32MultiArray(data=tok.encode(a, tok.DEFAULT_VOCAB_SIZE).reshape(-1).tolist())
    msg.layout.dim = [
        MultiArrayDimension(label="step", size=a.shape[0], stride=a.shape[0] * 7),
        MultiArrayDimension(label="token", size=7, stride=7),
    ]
    return msg


def test_sim_arm_follows_the_detokenizer_to_the_commanded_pose(ros_graph, ros_client):
    robot = load_robot("ur5")
    kin = Kinematics(robot)
    ros_graph.start(
        "sim_bridge",
        "sim_node",
        params={"robot": "ur5", "camera_rate_hz": 1.0, "camera_width": 32, "camera_height": 32},
    )
    ros_graph.start("vlas_policy", "detokenizer_node", params={"use_sim_time": True})
    states = ros_client.collect(topics.JOINT_STATES, SENSOR_QOS)
    cmds = ros_client.collect(topics.JOINT_CMD, COMMAND_QOS)
    status = ros_client.collect(topics.STATUS, STATUS_QOS)
    pub = ros_client.node.create_publisher(Int32MultiArray, topics.ACTION_TOKENS.name, COMMAND_QOS)
    ros_client.wait_for(
        lambda: len(states) > 5 and len(cmds) > 20 and pub.get_subscription_count() > 0,
        STARTUP_S,
        "/joint_states from sim_node and /joint_cmd from detokenizer_node: " + ros_graph.logs(),
    )

    def tcp(msg: JointState):
        by_name = dict(zip(msg.name, msg.position, strict=True))
        return kin.fk(np.array([by_name[n] for n in robot.arm_joints])).pos

    def events(name):
        return [e for e in map(decode_event, (m.data for m in status)) if e["event"] == name]

    p0 = tcp(states[-1])
    a = np.zeros(7)
    a[0], a[2], a[6] = 0.5, -0.5, -1.0  # forward and down, closing the gripper
    pub.publish(chunk_msg([a] * 5))
    spin_for(ros_client, 0.3)
    pub.publish(chunk_msg([a] * 5))  # replaces the rest of the first
    # Everything runs on sim time, which may be slower than the wall clock here: wait for the
    # detokenizer to finish the chunk (its timeout), then for the arm to come to rest.
    ros_client.wait_for(lambda: events("chunk_timeout"), 60.0, "the end of the chunks")
    assert events("chunk_timeout")[0]["dropped_steps"] == 0
    ros_client.wait_for(
        lambda: (
            np.max(np.abs(cmds[-1].velocity)) < 1e-9
            and np.max(np.abs(np.subtract(states[-1].position[:6], cmds[-1].position[:6]))) < 0.01
        ),
        30.0,
        "the sim arm at rest at the last command",
    )

    commanded, reached = tcp(cmds[-1]) - p0, tcp(states[-1]) - p0
    step = 0.5 * POS_SCALE_M
    # The second chunk's 5 steps and at least one of the first ran, all along +x / -z.
    assert commanded[0] > 5.8 * step and commanded[2] < -5.8 * step, (
        commanded,
        [m.data for m in status],
    )
    assert commanded[0] == pytest.approx(-commanded[2], abs=2e-3)
    assert abs(commanded[1]) < 2e-3
    # The sim arm got there: TCP within 5 mm of the commanded pose, joints within 0.01 rad.
    assert np.linalg.norm(reached - commanded) < 5e-3, (reached, commanded)
    q_sim = np.array(states[-1].position[:6])
    assert np.max(np.abs(q_sim - np.array(cmds[-1].position[:6]))) < 0.01
    by_name = dict(zip(states[-1].name, states[-1].position, strict=True))
    assert by_name[robot.gripper_joint] < robot.gripper_open / 2  # the gripper closed
    rejected = [m for m in status if decode_event(m.data)["event"] == "joint_cmd_rejected"]
    assert not rejected, rejected[0].data
    for node in ros_graph.nodes:
        assert node.alive(), node.log()

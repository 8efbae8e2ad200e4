"""sim_node as a real process over DDS: an independent client reads the joints and both
cameras, drives the arm on /joint_cmd, sees garbage rejected, and resets the scene."""

import json
import time

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from vlas_common.qos import COMMAND_QOS, LATCHED_QOS, SENSOR_QOS, STATUS_QOS
from vlas_common.status import decode_event
from vlas_description.robots import load_robot

from vlas_common import topics

pytestmark = pytest.mark.ros
UR5 = load_robot("ur5")
STARTUP_S = 40.0


def _cmd(names, positions):
    msg = JointState()
    msg.name = list(names)
    msg.position = [float(v) for v in positions]
    return msg


def _latest_positions(states):
    msg = states[-1]
    return dict(zip(msg.name, msg.position, strict=True))


def _call(client, name, timeout_s=20.0):
    cli = client.node.create_client(Trigger, name)
    assert cli.wait_for_service(timeout_sec=timeout_s), f"service {name} not available"
    future = cli.call_async(Trigger.Request())
    client.wait_for(future.done, timeout_s, f"reply from {name}")
    return future.result()


def test_sim_node_streams_tracks_rejects_and_resets(ros_graph, ros_client):
    ros_graph.start("sim_bridge", "sim_node", params={"seed": 3, "task": "stack"})
    states = ros_client.collect(topics.JOINT_STATES, SENSOR_QOS)
    static = ros_client.collect(topics.CAMERA_STATIC, SENSOR_QOS)
    gripper = ros_client.collect(topics.CAMERA_GRIPPER, SENSOR_QOS)
    infos = ros_client.collect(topics.CAMERA_GRIPPER_INFO, SENSOR_QOS)
    clock = ros_client.collect(topics.CLOCK, 10)
    events = ros_client.collect(topics.STATUS, STATUS_QOS)
    scene = ros_client.collect(topics.SCENE_STATE, LATCHED_QOS)
    pub = ros_client.node.create_publisher(JointState, topics.JOINT_CMD.name, COMMAND_QOS)
    ros_client.wait_for(
        lambda: states and static and gripper and infos and clock and scene,
        STARTUP_S,
        "joint states, both cameras, camera_info, clock and scene state",
    )
    assert list(states[-1].name) == list(UR5.joint_names)
    for img in (static[-1], gripper[-1]):
        assert (img.encoding, img.width, img.height) == ("rgb8", 128, 128)
        pixels = np.frombuffer(bytes(img.data), np.uint8).reshape(128, 128, 3)
        assert pixels.std() > 5.0  # a rendered scene, not a blank frame
    state = json.loads(scene[-1].data)
    assert state["task"]["family"] == "stack" and len(state["objects"]) >= 7
    resets = state["resets"]  # counts resets, so a client tells a new scene from a moved one

    # Drive the arm: the measured joints converge to the targets.
    goal = UR5.home + np.array([0.3, -0.2, 0.25, 0.1, 0.2, -0.4])
    names = [*UR5.arm_joints, UR5.gripper_joint]
    for _ in range(3):
        pub.publish(_cmd(names, [*goal, 0.01]))
        ros_client.spin_for(0.1)

    def converged():
        q = _latest_positions(states)
        return all(abs(q[n] - g) < 0.01 for n, g in zip(UR5.arm_joints, goal, strict=True))

    ros_client.wait_for(converged, 20.0, "arm joints to reach the /joint_cmd targets")
    assert abs(_latest_positions(states)[UR5.gripper_joint] - 0.01) < 0.003
    held = np.array([_latest_positions(states)[n] for n in UR5.arm_joints])

    # Garbage never moves it, and each one is reported.
    n_before = sum(decode_event(e.data)["event"] == "joint_cmd_rejected" for e in events)
    garbage = [
        _cmd(names, [float("nan"), *goal[1:], 0.01]),
        _cmd(["no_such_joint"], [0.0]),
        _cmd(names, [0.0, 0.0]),
        _cmd(["elbow_joint"], [4.0]),  # elbow is +-pi
        _cmd(["shoulder_pan_joint"], [float("inf")]),
    ]
    for msg in garbage:
        pub.publish(msg)

    def rejected():
        return [
            decode_event(e.data)
            for e in events
            if decode_event(e.data)["event"] == "joint_cmd_rejected"
        ]

    ros_client.wait_for(
        lambda: len(rejected()) - n_before >= len(garbage), 30.0, "rejection events"
    )
    reasons = {e["reason"] for e in rejected()}
    assert {"non_finite", "unknown_joint", "length_mismatch", "out_of_limits"} <= reasons
    ros_client.spin_for(1.0)
    now = np.array([_latest_positions(states)[n] for n in UR5.arm_joints])
    assert np.max(np.abs(now - held)) < 0.005

    # Reset over the service: a new scene from the seed/task parameters.
    reply = _call(ros_client, "/vlas/sim/reset")
    assert reply.success, reply.message
    assert json.loads(reply.message)["task"]["family"] == "stack"
    ros_client.wait_for(
        lambda: (
            np.max(
                np.abs(np.array([_latest_positions(states)[n] for n in UR5.arm_joints]) - UR5.home)
            )
            < 0.01
        ),
        10.0,
        "the arm back at home after reset",
    )
    reply = _call(ros_client, "/vlas/sim/task_success")
    assert reply.success is False and json.loads(reply.message)["stage"] == 0

    # A reset request topic with another seed and family.
    scene.clear()
    req = ros_client.node.create_publisher(String, "/vlas/sim/reset_request", COMMAND_QOS)
    deadline = time.monotonic() + 15.0
    while time.monotonic() < deadline and not any(json.loads(m.data)["seed"] == 11 for m in scene):
        req.publish(String(data=json.dumps({"seed": 11, "task": "lift"})))
        ros_client.spin_for(0.5)
    latest = json.loads(scene[-1].data)
    assert latest["seed"] == 11 and latest["task"]["family"] == "lift"
    assert latest["resets"] >= resets + 2  # the service's reset, then the request's

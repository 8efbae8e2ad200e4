"""policy_node as a real process over DDS, with a tiny randomly initialised checkpoint: chunks
while a task runs (each once the one before has run and the arm is at rest), the context gate
by clip_id, preemption, a sim reset, the sim's success signal, and bad
input (undecodable audio, stale cameras, a missing checkpoint) as /vlas/status with no chunk."""

import json
import subprocess
import time

import numpy as np
import pytest
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Int32MultiArray, String, UInt8MultiArray
from vlas_common.qos import COMMAND_QOS, LATCHED_QOS, SENSOR_QOS, SPEECH_QOS, STATUS_QOS
from vlas_common.status import decode_event
from vlas_description.robots import load_robot
from vlas_policy.action_tokens import DEFAULT_VOCAB_SIZE, action_token_range
from vlas_policy.model.checkpoint import tiny_checkpoint
from vlas_speech.frontend import clip_id

from vlas_common import topics

pytestmark = pytest.mark.ros

STARTUP_S = 120.0  # a loaded 2-core machine can take a minute to import torch + Whisper


def events(status, name):
    out = []
    for m in status:
        evt = decode_event(m.data)
        if evt["node"] == "policy_node" and evt["event"] == name:
            out.append(evt)
    return out


class Sensors:
    """Publishes both camera frames and /joint_states, as sim_node would."""

    def __init__(self, client):
        node = client.node
        self.cams = [node.create_publisher(Image, t.name, SENSOR_QOS)
                     for t in (topics.CAMERA_STATIC, topics.CAMERA_GRIPPER)]  # fmt: skip
        self.joints = node.create_publisher(JointState, topics.JOINT_STATES.name, SENSOR_QOS)
        robot = load_robot("ur5")
        self.js = JointState(name=list(robot.joint_names), position=[*robot.home, 0.02])
        self.img = Image(height=64, width=64, encoding="rgb8", step=192, data=bytes(64 * 64 * 3))

    def publish(self):
        for p in self.cams:
            p.publish(self.img)
        self.joints.publish(self.js)


def spin_with_sensors(client, sensors, seconds, until=None):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        sensors.publish()
        client.spin_for(0.05)
        if until is not None and until():
            return True
    return until is None


def test_policy_node_runs_tasks_and_survives_bad_input(ros_graph, ros_client, tmp_path):
    ckpt = tiny_checkpoint(tmp_path / "tiny", robot="ur5", seed=0)
    ros_graph.start("vlas_policy", "policy_node", params={
        "checkpoint": str(ckpt), "context_timeout_s": 2.0, "image_timeout_s": 0.5,
        "task_timeout_s": 30.0, "stop_patience": 1000, "threads": 1,
    })  # fmt: skip
    status = ros_client.collect(topics.STATUS, STATUS_QOS)
    chunks = ros_client.collect(topics.ACTION_TOKENS, COMMAND_QOS)
    node = ros_client.node
    arrivals = []
    node.create_subscription(Int32MultiArray, topics.ACTION_TOKENS.name,
                             lambda _: arrivals.append(time.monotonic()), COMMAND_QOS)  # fmt: skip
    text = node.create_publisher(String, topics.TEXT_CMD.name, COMMAND_QOS)
    speech = node.create_publisher(UInt8MultiArray, topics.SPEECH_CMD.name, SPEECH_QOS)
    context = node.create_publisher(String, topics.CONTEXT.name, COMMAND_QOS)
    scene = node.create_publisher(String, topics.SCENE_STATE.name, LATCHED_QOS)
    sensors = Sensors(ros_client)
    # Readiness by discovery (the chunk publisher comes after the checkpoint loaded): a
    # volatile "ready" event sent before our subscription matched would be lost.
    ros_client.wait_for(
        lambda: node.count_publishers(topics.ACTION_TOKENS.name) > 0,
        STARTUP_S,
        "policy_node's /vlas/action_tokens publisher",
    )
    pubs = (text, speech, context, scene)
    ros_client.wait_for(lambda: all(p.get_subscription_count() for p in pubs), 10.0, "discovery")
    lo, hi = action_token_range(DEFAULT_VOCAB_SIZE)

    # A text task: chunks [5, 7] of action ids, each predicted once the one before has run
    # its 5 steps at 10 Hz (never on top of it, however long an inference takes).
    text.publish(String(data="pick up the red block"))
    assert spin_with_sensors(ros_client, sensors, 20.0, lambda: len(chunks) >= 4), ros_graph.logs()
    msg = chunks[-1]
    assert [d.size for d in msg.layout.dim] == [5, 7]
    assert all(lo <= v <= hi for v in msg.data)
    assert min(np.diff(arrivals[:4])) > 0.45, arrivals
    # An arm still moving after the chunk's steps: the next waits for it to come to rest,
    # at most settle_timeout_s (0.5 s) longer.
    sensors.js.velocity = [0.3] * len(sensors.js.name)
    n = len(arrivals)
    assert spin_with_sensors(ros_client, sensors, 20.0, lambda: len(arrivals) >= n + 3)
    assert min(np.diff(arrivals[n:])) > 0.95, arrivals
    sensors.js.velocity = []

    # Stale cameras: the task holds with one error event and no chunk.
    ros_client.spin_for(1.5)
    n = len(chunks)
    ros_client.spin_for(1.0)
    assert len(chunks) == n and events(status, "stale_images")

    # Undecodable audio: an error, no crash, no chunk.
    speech.publish(UInt8MultiArray(data=b"not a wav file"))
    ros_client.wait_for(lambda: events(status, "bad_audio"), 10.0, "bad_audio")
    n = len(chunks)
    spin_with_sensors(ros_client, sensors, 1.0)
    assert len(chunks) == n

    # A spoken task waits for its /vlas/context (matched by clip_id) and takes its knowledge.
    wav = subprocess.run(["espeak-ng", "--stdout", "pick up my cup"], check=True,
                         capture_output=True).stdout  # fmt: skip
    speech.publish(UInt8MultiArray(data=wav))
    ros_client.wait_for(lambda: events(status, "speech_encoded"), 20.0, "speech_encoded")
    assert not [e for e in events(status, "task_started") if e.get("clip_id")]
    context.publish(String(data=json.dumps({"clip_id": "0" * 16, "knowledge": "not this one"})))
    context.publish(String(data=json.dumps({"clip_id": clip_id(wav), "knowledge": "my cup is the blue cup."})))  # fmt: skip
    ros_client.wait_for(lambda: [e for e in events(status, "task_started") if e.get("clip_id")],
                        10.0, "the spoken task to start")  # fmt: skip
    started = [e for e in events(status, "task_started") if e.get("clip_id")][-1]
    assert started["clip_id"] == clip_id(wav) and started["knowledge"] == "my cup is the blue cup."
    n = len(chunks)
    assert spin_with_sensors(ros_client, sensors, 20.0, lambda: len(chunks) >= n + 2)

    # A new instruction preempts; a sim reset ends the task (its scene is gone), and so does
    # the sim's success; then the chunks stop.
    def ended(reason):
        return [e for e in events(status, "task_ended") if e["reason"] == reason]

    scene.publish(String(data=json.dumps({"success": False, "resets": 1})))
    text.publish(String(data="open the drawer"))
    ros_client.wait_for(lambda: ended("new instruction"), 10.0, "preemption")
    n = len(chunks)
    assert spin_with_sensors(ros_client, sensors, 20.0, lambda: len(chunks) >= n + 1)
    scene.publish(String(data=json.dumps({"success": False, "resets": 2})))
    ros_client.wait_for(lambda: ended("scene_reset"), 10.0, "scene reset end")
    text.publish(String(data="lift the cup"))
    ros_client.wait_for(lambda: len(events(status, "task_started")) >= 4, 10.0, "a new task")
    scene.publish(String(data=json.dumps({"success": True, "resets": 2})))
    ros_client.wait_for(lambda: ended("success"), 10.0, "success end")
    n = len(chunks)
    spin_with_sensors(ros_client, sensors, 1.5)
    assert len(chunks) <= n + 1  # at most one chunk that was already being computed
    assert all(nd.alive for nd in ros_graph.nodes), ros_graph.logs()


def test_missing_checkpoint_is_an_error_not_a_crash(ros_graph, ros_client, tmp_path):
    ros_graph.start("vlas_policy", "policy_node", params={"checkpoint": str(tmp_path / "none")})
    status = ros_client.collect(topics.STATUS, STATUS_QOS)
    chunks = ros_client.collect(topics.ACTION_TOKENS, COMMAND_QOS)
    # The error is raised while the node is built, before our subscription can have matched
    # (a volatile event): the node's log has it; /vlas/status says so on every instruction.
    ros_client.wait_for(lambda: "checkpoint_missing" in ros_graph.logs(), STARTUP_S, "the error")
    text = ros_client.node.create_publisher(String, topics.TEXT_CMD.name, COMMAND_QOS)
    sensors = Sensors(ros_client)
    ros_client.wait_for(  # both ways: its status must reach us, volatile as it is
        lambda: (
            text.get_subscription_count()
            and ros_client.node.count_publishers(topics.STATUS.name) >= 1
        ),
        10.0,
        "discovery",
    )
    text.publish(String(data="pick up the red block"))
    ros_client.wait_for(lambda: events(status, "policy_unavailable"), 10.0, "the status event")
    spin_with_sensors(ros_client, sensors, 2.0)
    assert events(status, "policy_unavailable") and not chunks
    assert ros_graph.nodes[0].alive, ros_graph.logs()

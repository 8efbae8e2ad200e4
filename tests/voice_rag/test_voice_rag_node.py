"""voice_rag_node as a process, driven by an independent rclpy client: a WAV on /speech_cmd
gives the enrolled speaker and their knowledge on /vlas/context, "unknown" and no knowledge
for a stranger; bad clips are /vlas/status errors and the node keeps answering; enrollment
and knowledge updates over topics take effect at once."""

import json

import numpy as np
import pytest
from std_msgs.msg import MultiArrayDimension, String, UInt8MultiArray
from vlas_common.qos import COMMAND_QOS, LATCHED_QOS, SPEECH_QOS, STATUS_QOS
from vlas_common.status import decode_event
from vlas_speech.frontend import clip_id, encode_wav
from vlas_speech.voices import ENROLLMENT_SENTENCES, Voice, synthesize
from voice_rag.cli import main as voice_profiles

from vlas_common import topics

pytestmark = pytest.mark.ros

ALICE = "en-us+f2:p65:s160"
STRANGER = Voice.from_key("en-gb-scotland+m4:p45:s180")
CAROL = Voice.from_key("en-029+boris:p35:s140")


def test_context_enrollment_and_bad_clips_over_ros(tmp_path, ros_graph, ros_client):
    db = tmp_path / "profiles.db"
    assert voice_profiles(["--db", str(db), "enroll", "alice", "--voice", ALICE, "--n", "8"]) == 0
    assert voice_profiles(["--db", str(db), "own", "alice", "blue cup"]) == 0
    # threshold: the shipped one rejects most genuine clips (see test_service.py)
    params = {"db_path": str(db), "threshold": -0.3}
    node = ros_graph.start("voice_rag", "voice_rag_node", params=params)
    contexts = ros_client.collect(topics.CONTEXT, LATCHED_QOS)
    status = ros_client.collect(topics.STATUS, STATUS_QOS)
    speech = ros_client.node.create_publisher(UInt8MultiArray, topics.SPEECH_CMD.name, SPEECH_QOS)
    enroll = ros_client.node.create_publisher(UInt8MultiArray, topics.VOICE_ENROLL.name, SPEECH_QOS)
    knowledge = ros_client.node.create_publisher(String, topics.VOICE_KNOWLEDGE.name, COMMAND_QOS)

    def events(name):
        return [e for e in map(lambda m: decode_event(m.data), status) if e["event"] == name]

    # Readiness by discovery: a volatile "ready" event sent before our subscription matched
    # would be lost.
    ros_client.wait_for(
        lambda: (
            ros_client.node.count_publishers(topics.CONTEXT.name)
            and speech.get_subscription_count()
            and enroll.get_subscription_count()
            and knowledge.get_subscription_count()
        ),
        60.0,
        "voice_rag_node's /vlas/context publisher and subscriptions",
    )

    def ask(data: bytes) -> dict:
        n = len(contexts)
        speech.publish(UInt8MultiArray(data=data))
        ros_client.wait_for(lambda: len(contexts) > n, 60.0, "an answer on /vlas/context")
        ctx = json.loads(contexts[-1].data)
        assert ctx["clip_id"] == clip_id(data)
        return ctx

    ctx = ask(synthesize("please pick up my cup", Voice.from_key(ALICE)))
    assert (ctx["speaker"], ctx["knowledge"]) == ("alice", "my cup is the blue cup.")
    assert ctx["score"] >= ctx["threshold"] and ctx["latency_s"] > 0
    ctx = ask(synthesize("please pick up my cup", STRANGER))
    assert (ctx["speaker"], ctx["knowledge"]) == ("unknown", "")

    bad = [b"", b"definitely not audio" * 50, encode_wav(np.zeros(16000)),
           encode_wav(np.full(31 * 8000, 0.1), 8000)]  # fmt: skip
    for i, data in enumerate(bad):  # one at a time: SPEECH_QOS keeps only the last 4
        speech.publish(UInt8MultiArray(data=data))
        ros_client.wait_for(lambda i=i: len(events("bad_clip")) > i, 60.0, "a bad_clip event")
    assert {e["clip_id"] for e in events("bad_clip")} == {clip_id(d) for d in bad}
    assert all(e["level"] == "error" and e["message"] for e in events("bad_clip"))
    assert events("bad_clip")[-1]["count"] == len(bad)
    assert node.alive()

    label = UInt8MultiArray().layout
    label.dim = [MultiArrayDimension(label="carol")]
    for i, text in enumerate(ENROLLMENT_SENTENCES[:8]):
        enroll.publish(UInt8MultiArray(layout=label, data=synthesize(text, CAROL)))
        ros_client.wait_for(lambda i=i: len(events("enrolled")) > i, 60.0, "an enrolled event")
    assert events("enrolled")[-1] | {"speaker": "carol", "n_clips": 8} == events("enrolled")[-1]
    update = {"speaker": "carol", "knowledge": {"preferences": [{"key": "place", "value": "left"}]}}
    knowledge.publish(String(data=json.dumps(update)))
    knowledge.publish(String(data="{not json"))
    ros_client.wait_for(lambda: events("knowledge_rejected"), 10.0, "knowledge_rejected")
    assert events("knowledge_updated")[-1]["knowledge"] == "i like things put on the left."
    ctx = ask(synthesize("put the red block away", CAROL))
    assert (ctx["speaker"], ctx["knowledge"]) == ("carol", "i like things put on the left.")
    assert node.alive()

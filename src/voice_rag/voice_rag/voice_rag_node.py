"""voice_rag_node: who is speaking, and what the cell knows about them.

Subscribes /speech_cmd (one encoded audio file per message), identifies the speaker against
the profile store and publishes /vlas/context JSON:
    {"clip_id", "speaker", "score", "threshold", "knowledge", "latency_s", "duration_s",
     "clipped_fraction", "candidates"}
"speaker" is "unknown" and "knowledge" is "" when the best score is below the threshold.

Enrollment over ROS (standard types only):
- /voice_rag/enroll (std_msgs/UInt8MultiArray): one audio file of the person to enroll,
  their name in layout.dim[0].label; result on /vlas/status ("enrolled" or "enroll_failed").
- /voice_rag/knowledge (std_msgs/String JSON): {"speaker": "alice", "knowledge": {knowledge
  dict, see voice_rag.knowledge}, "replace": false}; result "knowledge_updated".
Bad clips give an error event on /vlas/status (with a per-reason count) and nothing else.
"""

from __future__ import annotations

import json
import sqlite3
from dataclasses import dataclass

from rclpy.node import Node
from std_msgs.msg import String, UInt8MultiArray
from vlas_common.params import declare_params, param
from vlas_common.qos import COMMAND_QOS, LATCHED_QOS, SPEECH_QOS
from vlas_common.ros import StatusPublisher, run_node
from vlas_speech.frontend import clip_id

from vlas_common import topics
from voice_rag.knowledge import Knowledge
from voice_rag.scoring import DEFAULT_MODEL, ScoringModel
from voice_rag.service import ClipError, VoiceRag
from voice_rag.store import DEFAULT_DB, ProfileStore, StoreError
from voice_rag.voiceprint import Voiceprinter


@dataclass(frozen=True)
class VoiceRagParams:
    db_path: str = param(DEFAULT_DB, "SQLite profile store (created if missing)")
    model_path: str = param(
        "", "scoring model .safetensors; empty: the calibrated one shipped in voice_rag"
    )
    threshold: float = param(
        float("nan"),
        "accept score (cosine less the speaker offset); NaN keeps the model's calibrated one",
    )
    torch_threads: int = param(1, "CPU threads for the speaker encoder")


class VoiceRagNode(Node):
    def __init__(self):
        super().__init__("voice_rag_node")
        self.params = declare_params(self, VoiceRagParams)
        self.status = StatusPublisher(self)
        model = ScoringModel.load(self.params.model_path or DEFAULT_MODEL)
        if self.params.threshold == self.params.threshold:  # not NaN
            model = model.with_threshold(self.params.threshold)
        self.store = ProfileStore(self.params.db_path)
        self.rag = VoiceRag(self.store, model, Voiceprinter(self.params.torch_threads))
        self.context_pub = self.create_publisher(String, topics.CONTEXT.name, LATCHED_QOS)
        self.create_subscription(
            topics.SPEECH_CMD.msg_class(), topics.SPEECH_CMD.name, self.on_speech, SPEECH_QOS
        )
        self.create_subscription(
            UInt8MultiArray, topics.VOICE_ENROLL.name, self.on_enroll, SPEECH_QOS
        )
        self.create_subscription(
            String, topics.VOICE_KNOWLEDGE.name, self.on_knowledge, COMMAND_QOS
        )
        self.status(
            "ready",
            speakers=self.store.speakers(),
            threshold=self.rag.model.threshold_for(len(self.rag.centroids)),
            db_path=str(self.store.path),
        )

    def on_speech(self, msg: UInt8MultiArray) -> None:
        data = bytes(msg.data)
        try:
            ctx = self.rag.context(data)
        except ClipError as exc:
            self.status(
                "bad_clip", "error", reason=exc.reason, clip_id=exc.clip_id, message=str(exc)
            )
            return
        except Exception as exc:  # noqa: BLE001 - a clip must never take the node down
            self.status("context_failed", "error", clip_id=clip_id(data), message=repr(exc))
            return
        self.context_pub.publish(String(data=json.dumps(ctx)))
        if ctx["clipped_fraction"] > 0.01:
            self.status(
                "clip_clipping", "warn", clip_id=ctx["clip_id"], fraction=ctx["clipped_fraction"]
            )
        self.get_logger().info(
            f"clip {ctx['clip_id']}: {ctx['speaker']} (score {ctx['score']}, {ctx['latency_s']} s)"
        )

    def on_enroll(self, msg: UInt8MultiArray) -> None:
        name = msg.layout.dim[0].label if msg.layout.dim else ""
        try:
            n = self.rag.enroll(name, [bytes(msg.data)])
        except (ClipError, StoreError, sqlite3.Error) as exc:
            reason = getattr(exc, "reason", "bad_request")
            self.status("enroll_failed", "error", speaker=name, reason=reason, message=str(exc))
            return
        self.status("enrolled", speaker=name, n_clips=n)

    def on_knowledge(self, msg: String) -> None:
        try:
            req = json.loads(msg.data)
            name = req["speaker"]
            knowledge = Knowledge.from_dict(req.get("knowledge", {}))
            text = self.rag.tell(name, knowledge, replace=bool(req.get("replace", False)))
        except (ValueError, KeyError, TypeError, AttributeError, sqlite3.Error) as exc:
            # json, Knowledge and Store errors are ValueErrors
            self.status("knowledge_rejected", "error", message=repr(exc))
            return
        self.status("knowledge_updated", speaker=name, knowledge=text)

    def close(self) -> None:
        self.store.close()


def main(args=None):
    run_node(VoiceRagNode, args)


if __name__ == "__main__":
    main()

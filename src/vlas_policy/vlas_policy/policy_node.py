"""policy_node: speech or text instruction + cameras + joints -> /vlas/action_tokens chunks.

    ros2 run vlas_policy policy_node --ros-args --params-file share/vlas_policy/config/policy.yaml

A thin wrapper around `vlas_policy.policy.VLASPolicy`. A spoken command (/speech_cmd) is
decoded and encoded by Whisper once, then waits up to `context_timeout_s` for the
/vlas/context with its clip_id (Voice RAG knowledge) and starts without knowledge after
that (a later matching context is still applied). A text command starts at once. While a
task runs, each chunk [r, 7] is executed for r / control_rate_hz seconds, and once the arm
has come to rest (`settle_speed`, at most `settle_timeout_s` later) the next one is predicted
from the first camera frames after that: from the state its predecessor left, as the model
was trained and is evaluated (an observation taken mid-chunk would be a whole inference
time behind the arm the new chunk moves). A task ends on a new instruction,
`task_timeout_s`, the sim's success flag or a sim reset on /vlas/scene_state, or the
model's own <stop> (`stop_patience` chunks in a row). The schedule, the timeouts and image
ages run on the node clock: sim time under use_sim_time (scripts/cell.py sets it with the
sim). Bad input (no checkpoint, undecodable audio, a missing or stale camera, no joint
states) gives an error on /vlas/status and no chunk: the detokenizer then holds.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Int32MultiArray, MultiArrayDimension, String
from vlas_common.params import declare_params, param
from vlas_common.qos import COMMAND_QOS, LATCHED_QOS, SENSOR_QOS, SPEECH_QOS
from vlas_common.ros import StatusPublisher, run_node

from vlas_common import topics
from vlas_policy.policy import STOP_PATIENCE

DEFAULT_CHECKPOINT = "checkpoints/default"  # under share/vlas_policy


@dataclass(frozen=True)
class PolicyParams:
    checkpoint: str = param(
        "", "VLAS checkpoint directory; '' = share/vlas_policy/checkpoints/default"
    )
    device: str = param("cpu", "torch device for the model and the Whisper encoder: cpu or cuda")
    chunk_size: int = param(0, "r, action steps per inference; 0 = the checkpoint's trained r")
    control_rate_hz: float = param(
        10.0, "action steps per second: a chunk goes out every r / rate s"
    )
    context_timeout_s: float = param(1.5, "how long a spoken command waits for its /vlas/context")
    task_timeout_s: float = param(60.0, "a task that has not ended by itself stops after this")
    image_timeout_s: float = param(
        1.0, "camera images older than this are stale and the task holds"
    )
    settle_speed: float = param(
        0.05, "a chunk has run when every joint is slower than this (rad/s; m/s for fingers)"
    )
    settle_timeout_s: float = param(
        0.5, "after the chunk's r / rate s, go on at most this much later even if not at rest"
    )
    stop_patience: int = param(
        STOP_PATIENCE, "consecutive chunks ending in <stop> that end the task"
    )
    threads: int = param(
        1, "CPU threads for torch: on 2 cores with the sim busy, 2 threads wait on each other"
    )


def resolve_checkpoint(path: str) -> Path:
    if path:
        return Path(path).expanduser()
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        cand = Path(prefix) / "share" / "vlas_policy" / DEFAULT_CHECKPOINT
        if cand.is_dir():
            return cand
    return Path("share/vlas_policy") / DEFAULT_CHECKPOINT


def image_to_rgb(msg: Image) -> np.ndarray:
    """sensor_msgs/Image rgb8 or bgr8 -> (H, W, 3) uint8; ValueError otherwise."""
    if msg.encoding not in ("rgb8", "bgr8"):
        raise ValueError(f"image encoding {msg.encoding!r}, expected rgb8 or bgr8")
    h, w, step = msg.height, msg.width, msg.step
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if h == 0 or w == 0 or step < 3 * w or data.size < h * step:
        raise ValueError(f"image {w}x{h} step {step} with {data.size} bytes is inconsistent")
    img = data[: h * step].reshape(h, step)[:, : 3 * w].reshape(h, w, 3)
    return img[..., ::-1].copy() if msg.encoding == "bgr8" else img.copy()


class PolicyNode(Node):
    def __init__(self):
        super().__init__("policy_node")
        self.params = declare_params(self, PolicyParams)
        self.status = StatusPublisher(self)
        self.policy = None
        self.images: dict[str, tuple[np.ndarray, float]] = {}
        self.joints: tuple[list[str], list[float]] | None = None
        self.joint_speed = 0.0  # the fastest joint of the last /joint_states (0: none sent)
        self.task: dict | None = None
        self.hold_reason: str | None = None
        self.pending: dict | None = None  # a spoken instruction waiting for its context
        self.scene_success = False
        self.scene_resets: int | None = None  # sim_node's reset count on /vlas/scene_state
        self.bad_image = ""  # why the last rejected frame was rejected
        self._load()
        # One thread: a chunk is predicted from frames taken after its predecessor ran, so
        # nothing needs to arrive while it is computed (queued frames are taken after).
        self.pub = self.create_publisher(Int32MultiArray, topics.ACTION_TOKENS.name, COMMAND_QOS)
        sub = self.create_subscription
        sub(String, topics.TEXT_CMD.name, self.on_text, COMMAND_QOS)
        sub(topics.SPEECH_CMD.msg_class(), topics.SPEECH_CMD.name, self.on_speech, SPEECH_QOS)
        sub(String, topics.CONTEXT.name, self.on_context, COMMAND_QOS)
        sub(String, topics.SCENE_STATE.name, self.on_scene_state, LATCHED_QOS)
        for key, topic in (("static", topics.CAMERA_STATIC), ("gripper", topics.CAMERA_GRIPPER)):
            sub(Image, topic.name, lambda m, k=key: self.on_image(k, m), SENSOR_QOS)
        sub(JointState, topics.JOINT_STATES.name, self.on_joints, SENSOR_QOS)
        r = self.policy.r if self.policy else max(1, self.params.chunk_size)
        self.period_s = r / self.params.control_rate_hz
        self.create_timer(min(0.05, self.period_s), self.on_tick)

    def _load(self) -> None:
        from vlas_policy.policy import ContextGate

        self.gate = ContextGate(self.params.context_timeout_s)
        path = resolve_checkpoint(self.params.checkpoint)
        if self.params.control_rate_hz <= 0:
            self.status(
                "bad_parameter", "error", name="control_rate_hz", value=self.params.control_rate_hz
            )
            return
        try:
            import torch

            from vlas_policy.policy import ProprioBuilder, VLASPolicy

            torch.set_num_threads(self.params.threads)
            self.policy = VLASPolicy.from_checkpoint(
                path, self.params.device, self.params.chunk_size or None
            )
            cfg = self.policy.model.cfg
            self.proprio = ProprioBuilder(cfg.robot, cfg.proprio_joints, cfg.proprio_tcp)
        except Exception as exc:  # a missing or broken checkpoint must not kill the node
            self.policy = None
            self.status("checkpoint_missing", "error", path=str(path), error=str(exc))
            return
        self.status(
            "ready", checkpoint=str(path), r=self.policy.r, vocab_size=self.policy.vocab_size
        )

    def now(self) -> float:
        """The node clock (s): sim time under use_sim_time, as the chunk schedule, the
        timeouts and the image ages must be when the sim runs slower than real time."""
        return self.get_clock().now().nanoseconds * 1e-9

    # ---- instructions ----------------------------------------------------------------
    def on_text(self, msg: String) -> None:
        text = msg.data.strip()
        if not text:
            self.status("empty_text_cmd", "warn")
            return
        if self._usable("text_cmd"):
            self._start(text=text)

    def on_speech(self, msg) -> None:
        from vlas_speech.frontend import AudioDecodeError, clip_id, decode_audio

        if not self._usable("speech_cmd"):
            return
        data = bytes(msg.data)
        self._end("new instruction")
        try:
            samples, info = decode_audio(data, max_seconds=self.policy.model.cfg.speech.max_seconds)
        except AudioDecodeError as exc:
            self.status("bad_audio", "error", error=str(exc), bytes=len(data))
            return
        t0 = time.monotonic()
        states = self.policy.speech_encoder.encode(samples)
        cid = clip_id(data)
        self.status("speech_encoded", clip_id=cid, seconds=info.duration_s, tokens=len(states) // 5,
                    encode_s=round(time.monotonic() - t0, 3))  # fmt: skip
        self.pending = {"speech_states": states, "clip_id": cid}
        knowledge = self.gate.wait(cid, self.now())
        if knowledge is not None:
            self._start(knowledge=knowledge, **self.pending)

    def on_context(self, msg: String) -> None:
        try:
            ctx = json.loads(msg.data)
            cid, knowledge = str(ctx["clip_id"]), str(ctx.get("knowledge") or "")
        except (ValueError, KeyError, TypeError) as exc:
            self.status("bad_context", "warn", error=str(exc))
            return
        if self.gate.offer(cid, knowledge) and self.policy is not None:
            self.gate.clear()
            self._start(knowledge=knowledge, **self.pending)
        elif self.task and self.task.get("clip_id") == cid and not self.task["knowledge"]:
            self.policy.set_knowledge(knowledge)
            self.task["knowledge"] = knowledge
            self.status("late_context", clip_id=cid, knowledge=knowledge)

    def on_scene_state(self, msg: String) -> None:
        """The sim's ground-truth success ends the task on its rising edge; a sim reset ends
        it too (the scene the instruction was about is gone)."""
        try:
            state = json.loads(msg.data)
            success = bool(state.get("success", False))
            resets = state.get("resets")
        except (ValueError, AttributeError):
            return
        reset = resets is not None and self.scene_resets is not None and resets != self.scene_resets
        self.scene_resets = resets
        rising, self.scene_success = success and not self.scene_success, success
        if self.task and reset:
            self._end("scene_reset")
        elif rising and self.task:
            self._end("success")

    def _usable(self, what: str) -> bool:
        if self.policy is None:
            self.status("policy_unavailable", "error", ignored=what)
            return False
        return True

    def _start(self, text=None, speech_states=None, clip_id=None, knowledge="") -> None:
        self._end("new instruction")
        self.policy.set_instruction(text=text, speech_states=speech_states, knowledge=knowledge)
        now = self.now()
        self.task = {"started": now, "next": now, "settled": None, "chunks": 0, "stops": 0,
                     "clip_id": clip_id, "knowledge": knowledge}  # fmt: skip
        self.hold_reason = None
        self.status("task_started", modality="speech" if clip_id else "text", text=text,
                    clip_id=clip_id, knowledge=knowledge)  # fmt: skip

    def _end(self, reason: str) -> None:
        self.gate.clear()
        if self.task is not None:
            self.status("task_ended", reason=reason, chunks=self.task["chunks"],
                        seconds=round(self.now() - self.task["started"], 2))  # fmt: skip
            self.task = None
        if self.policy is not None:
            self.policy.reset()

    # ---- observations ----------------------------------------------------------------
    def on_image(self, key: str, msg: Image) -> None:
        try:
            self.images[key] = (image_to_rgb(msg), self.now())
        except ValueError as exc:
            self.images.pop(key, None)
            self.bad_image = f"{key}: {exc}"

    def on_joints(self, msg: JointState) -> None:
        self.joints = (list(msg.name), list(msg.position))
        self.joint_speed = float(np.max(np.abs(msg.velocity))) if len(msg.velocity) else 0.0

    def _hold(self, event: str, **details) -> None:
        """One error event per change of reason while holding, not one per tick."""
        if self.hold_reason != event:
            self.hold_reason = event
            self.status(event, "error", **details)

    def _observation(self, since: float):
        """Both views received after `since` and the latest joints; None while waiting for
        such frames or holding (a missing or stale camera, bad joint states: one event)."""
        from vlas_policy.policy import Observation

        now = self.now()
        for key in ("static", "gripper"):
            if key not in self.images:
                return self._hold("missing_camera", camera=key, last_error=self.bad_image)
            age = now - self.images[key][1]
            if age > self.params.image_timeout_s:
                return self._hold("stale_images", camera=key, age_s=round(age, 2))
        if any(self.images[key][1] < since for key in ("static", "gripper")):
            return None  # the next frame is due within a camera period
        if self.joints is None:
            return self._hold("missing_joint_states")
        try:
            proprio = self.proprio(*self.joints)
        except KeyError as exc:
            return self._hold("bad_joint_states", error=str(exc))
        return Observation(self.images["static"][0], self.images["gripper"][0], proprio)

    # ---- control ---------------------------------------------------------------------
    def on_tick(self) -> None:
        now = self.now()
        if self.gate.expired(now):
            self.gate.clear()
            self.status("context_timeout", "warn", clip_id=self.pending["clip_id"])
            self._start(knowledge="", **self.pending)
        task = self.task
        if task is not None and now < task["started"]:
            return self._end("clock jumped back")  # the sim restarted: its schedule is void
        if task is None or now < task["next"]:
            return
        if now - task["started"] > self.params.task_timeout_s:
            return self._end("timeout")
        if task["settled"] is None:  # the chunk's steps are out; the arm may still be moving
            if (self.joint_speed >= self.params.settle_speed
                    and now < task["next"] + self.params.settle_timeout_s):  # fmt: skip
                return
            task["settled"] = now
        obs = self._observation(since=task["settled"])
        if obs is None:
            return
        self.hold_reason = None
        try:
            chunk = self.policy.predict_chunk(obs)
        except (ValueError, RuntimeError) as exc:  # e.g. a frame or proprio of the wrong shape
            self.status("inference_error", "error", error=str(exc))
            return self._end("inference_error")
        msg = Int32MultiArray()
        r = chunk.tokens.shape[0]
        msg.layout.dim = [MultiArrayDimension(label="steps", size=r, stride=r * 7),
                          MultiArrayDimension(label="action", size=7, stride=7)]  # fmt: skip
        msg.data = chunk.tokens.reshape(-1).astype(int).tolist()
        self.pub.publish(msg)
        task["chunks"] += 1
        task["next"] = self.now() + self.period_s  # its r steps are out
        task["settled"] = None
        task["stops"] = task["stops"] + 1 if chunk.stop else 0
        if task["stops"] >= self.params.stop_patience:
            self._end("model_stop")


def main(args=None) -> None:
    run_node(PolicyNode, args)


if __name__ == "__main__":
    main()

"""Trials against the running cell over its topics: the voice demo of scripts/cell.py
(`--demo`) and the evaluation through the ROS graph (bench/eval_graph.py).

Everything goes over the graph's own topics, as any client would do it:
1. enroll the demo people over /voice_rag/enroll (synthesized enrollment sentences in their
   voices) when the profile store lacks them;
2. per trial: a new scene and personal task on /vlas/sim/reset_request; the speaker's
   profile gets the task's ground truth (what they own, where they like things) over
   /voice_rag/knowledge, as a person would tell the cell; the instruction is synthesized in
   their voice and published on /speech_cmd (two-stage tasks: the second instruction once the
   first stage is done);
3. the trial ends when the sim reports success, the policy ends the task, or on a timeout;
   both camera views are recorded side by side into one video per trial.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from sim_bridge.tasks import canonical_knowledge
from vlas_common.qos import COMMAND_QOS, SENSOR_QOS, SPEECH_QOS
from vlas_speech.voices import ENROLLMENT_SENTENCES, Voice, held_out_voices, synthesize
from voice_rag.store import ProfileStore

from vlas_common import topics

# The demo people speak in held-out voices: voices the policy never heard in training.
DEMO_PEOPLE = ("alice", "bob", "carol")
DEMO_FAMILIES = ("ownership", "compound", "preference", "two_stage")
ENROLL_CLIPS = 20  # as the threshold was calibrated (bench/train_voice_scoring.py n_enroll)
VIDEO_FPS = 10.0
SIM_STALL_FACTOR = 4.0  # wall seconds per sim second of timeout before a stopped sim ends a trial


def demo_voices() -> dict[str, Voice]:
    """A fixed, distinct held-out voice per demo person."""
    bank = held_out_voices()
    step = max(1, len(bank) // len(DEMO_PEOPLE))
    return {name: bank[i * step] for i, name in enumerate(DEMO_PEOPLE)}


@dataclass
class TrialResult:
    person: str
    voice: str
    family: str
    seed: int
    instructions: list[str]
    knowledge: str
    speaker_heard: str
    success: bool
    ended_by: str
    seconds: float
    video: str


class DemoClient:
    """The demo's publishers and subscribers on the orchestrator's node."""

    def __init__(self, node, spin):
        from sensor_msgs.msg import Image
        from std_msgs.msg import String, UInt8MultiArray

        self.node, self.spin = node, spin
        self.String, self.UInt8MultiArray = String, UInt8MultiArray
        self.speech = node.create_publisher(UInt8MultiArray, topics.SPEECH_CMD.name, SPEECH_QOS)
        self.enroll = node.create_publisher(UInt8MultiArray, topics.VOICE_ENROLL.name, SPEECH_QOS)
        self.knowledge = node.create_publisher(String, topics.VOICE_KNOWLEDGE.name, COMMAND_QOS)
        self.reset = node.create_publisher(String, topics.SIM_RESET_REQUEST.name, COMMAND_QOS)
        self.events: list[dict] = []
        self.contexts: list[dict] = []
        self.scene: dict = {}
        self.frames: dict[str, np.ndarray] = {}
        node.create_subscription(String, topics.STATUS.name, self._on_status, 100)
        node.create_subscription(String, topics.CONTEXT.name, self._on_context, COMMAND_QOS)
        node.create_subscription(String, topics.SCENE_STATE.name, self._on_scene, COMMAND_QOS)
        for view, topic in (("static", topics.CAMERA_STATIC), ("gripper", topics.CAMERA_GRIPPER)):
            node.create_subscription(
                Image, topic.name, lambda m, v=view: self._on_image(v, m), SENSOR_QOS
            )

    def _on_status(self, msg) -> None:
        try:
            self.events.append(json.loads(msg.data))
        except ValueError:
            pass

    def _on_context(self, msg) -> None:
        self.contexts.append(json.loads(msg.data))

    def _on_scene(self, msg) -> None:
        self.scene = json.loads(msg.data)

    def _on_image(self, view: str, msg) -> None:
        self.frames[view] = np.frombuffer(bytes(msg.data), np.uint8).reshape(
            msg.height, msg.width, 3
        )

    def wait_subscribers(self, timeout_s: float = 20.0) -> None:
        """Until every publisher has matched its node (a message sent before is lost)."""
        pubs = (self.speech, self.enroll, self.knowledge, self.reset)
        end = time.monotonic() + timeout_s
        while not all(p.get_subscription_count() > 0 for p in pubs):
            if time.monotonic() > end:
                missing = [p.topic_name for p in pubs if p.get_subscription_count() == 0]
                raise RuntimeError(f"no subscriber on {missing} after {timeout_s:.0f} s")
            self.spin(0.05)

    def wait_event(self, name: str, since: int, timeout_s: float, **match) -> dict | None:
        """The first /vlas/status event `name` after index `since` whose fields match."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for ev in self.events[since:]:
                if ev.get("event") == name and all(ev.get(k) == v for k, v in match.items()):
                    return ev
            self.spin(0.05)
        return None

    def publish_audio(self, pub, wav: bytes, label: str = "") -> None:
        from std_msgs.msg import MultiArrayDimension

        msg = self.UInt8MultiArray(data=list(wav))
        if label:
            msg.layout.dim = [MultiArrayDimension(label=label, size=len(wav), stride=len(wav))]
        pub.publish(msg)


def enrollment_clips(voice: Voice) -> list[bytes]:
    """What a person says to enroll: ENROLL_CLIPS sentences in their voice."""
    return [synthesize(sentence, voice) for sentence in ENROLLMENT_SENTENCES[:ENROLL_CLIPS]]


def enroll_missing(client: DemoClient, db_path: str, voices: dict[str, Voice]) -> list[str]:
    """Enroll the demo people the store lacks; returns who was enrolled."""
    with ProfileStore(db_path) as store:
        known = set(store.speakers())
    enrolled = []
    for name, voice in voices.items():
        if name in known:
            continue
        for clip in enrollment_clips(voice):
            since = len(client.events)
            client.publish_audio(client.enroll, clip, label=name)
            if client.wait_event("enrolled", since, 30.0, speaker=name) is None:
                raise RuntimeError(f"voice_rag_node did not confirm enrolling {name}")
        enrolled.append(name)
        print(f"[demo] enrolled {name} ({voice.key})", flush=True)
    return enrolled


class VideoRecorder:
    """Both camera views side by side, one frame per VIDEO_FPS tick of wall time."""

    def __init__(self, path: Path):
        self.path, self.frames, self.next_t = path, [], 0.0

    def maybe_add(self, frames: dict[str, np.ndarray]) -> None:
        now = time.monotonic()
        if now < self.next_t or len(frames) < 2:
            return
        self.next_t = now + 1.0 / VIDEO_FPS
        static, gripper = frames["static"], frames["gripper"]
        if gripper.shape != static.shape:
            import cv2

            gripper = cv2.resize(gripper, static.shape[1::-1])
        self.frames.append(np.hstack([static, gripper]))

    def save(self) -> str:
        import cv2

        if not self.frames:
            return ""
        h, w = self.frames[0].shape[:2]
        out = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), VIDEO_FPS, (w, h))
        for f in self.frames:
            out.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
        out.release()
        return str(self.path)


def run_trial(
    client: DemoClient,
    person: str,
    voice: Voice,
    task_request: str | dict,
    seed: int,
    out: Path,
    timeout_s: float,
    instructions: list[str] | None = None,
    profile: dict | None = None,
) -> TrialResult:
    """One trial: reset to `task_request` (a family, or a task dict), give `person` the
    `profile` knowledge (default: the task's own, each object called by its kind), speak
    `instructions` (default: the task's canonical ones) in `voice`, wait for the end.
    `timeout_s` is sim time (/vlas/scene_state's clock: the graph may run slower than real
    time), the stages sharing it; a sim that stops ends the trial after SIM_STALL_FACTOR as long."""
    since = len(client.events)
    request = {"seed": seed, "task": task_request}
    client.reset.publish(client.String(data=json.dumps(request)))
    reset = client.wait_event("sim_reset", since, 20.0, seed=seed)
    if reset is None or not reset.get("task"):
        raise RuntimeError(f"sim_node did not reset to the task {task_request} (seed {seed})")
    task = reset["task"]
    family = task["family"]
    client.scene = {}
    while not client.scene:  # the scene state of the new task (sim_node latches it)
        client.spin(0.05)
    if profile is None:
        profile = canonical_knowledge(task.get("knowledge", {})).to_dict()
    since = len(client.events)
    req = {"speaker": person, "knowledge": profile, "replace": True}
    client.knowledge.publish(client.String(data=json.dumps(req)))
    ev = client.wait_event("knowledge_updated", since, 10.0, speaker=person)
    instructions = instructions or [s["instruction"] for s in task["stages"]]
    video = VideoRecorder(out / f"trial_{seed}_{person}_{family}.mp4")
    t0, sim_t0 = time.monotonic(), client.scene.get("time", 0.0)
    heard, ended_by, success = "", "timeout", False
    for stage, text in enumerate(instructions):
        wav = synthesize(text, voice)
        (out / f"trial_{seed}_{person}_stage{stage}.wav").write_bytes(wav)
        since = len(client.events)
        n_ctx = len(client.contexts)
        client.publish_audio(client.speech, wav)
        print(f'[demo] {person} ({voice.key}): "{text}"', flush=True)
        deadline = sim_t0 + timeout_s * (stage + 1) / len(instructions)
        stalled = time.monotonic() + SIM_STALL_FACTOR * timeout_s
        while client.scene.get("time", sim_t0) < deadline and time.monotonic() < stalled:
            client.spin(0.05)
            video.maybe_add(client.frames)
            if len(client.contexts) > n_ctx and not heard:
                heard = client.contexts[n_ctx].get("speaker", "")
            scene = client.scene
            if scene.get("success"):
                ended_by, success = "success", True
                break
            if (scene.get("stage") or 0) > stage:
                break  # the next instruction of a two-stage task
            ended = [e for e in client.events[since:] if e.get("event") == "task_ended"]
            if ended:
                ended_by = f"policy: {ended[0].get('reason')}"
                break
        if success or ended_by.startswith("policy"):
            break
    for _ in range(int(VIDEO_FPS)):  # a second of the end state
        client.spin(1.0 / VIDEO_FPS)
        video.maybe_add(client.frames)
    return TrialResult(
        person, voice.key, family, seed, instructions, ev.get("knowledge", "") if ev else "",
        heard, success, ended_by, round(time.monotonic() - t0, 1), video.save(),
    )  # fmt: skip


def run_demo(node, spin, db_path: str, out: Path, trials: int, seed: int, timeout_s: float):
    """Enroll if needed, run `trials` personal trials, print each outcome; returns the results."""
    out.mkdir(parents=True, exist_ok=True)
    client = DemoClient(node, spin)
    voices = demo_voices()
    client.wait_subscribers()
    enroll_missing(client, db_path, voices)
    results = []
    for i in range(trials):
        person = DEMO_PEOPLE[i % len(DEMO_PEOPLE)]
        family = DEMO_FAMILIES[i % len(DEMO_FAMILIES)]
        r = run_trial(client, person, voices[person], family, seed + i, out, timeout_s)
        results.append(r)
        print(
            f"[demo] trial {i + 1}/{trials} {family}: heard {r.speaker_heard or '?'}, "
            f"{'SUCCESS' if r.success else 'no success'} ({r.ended_by}, {r.seconds} s) {r.video}",
            flush=True,
        )
    (out / "demo_results.json").write_text(json.dumps([asdict(r) for r in results], indent=2))
    n_ok = sum(r.success for r in results)
    print(f"[demo] {n_ok}/{len(results)} trials succeeded; results in {out}", flush=True)
    return results

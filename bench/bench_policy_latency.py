"""Policy latency per chunk and actions/s at r = 1, 5, 12, 20; what the caches save; node memory.

    source env.sh && python bench/bench_policy_latency.py [--checkpoint DIR] [--chunks 10]

For each r, `VLASPolicy.predict_chunk` on a spoken instruction with the speaker's knowledge,
timed over --chunks chunks after one warm-up, in three set-ups side by side. The instruction
and the observations (64x64 views and joint states) are those of one evaluation episode in
closed loop (vlas_policy.evaluation's first ownership episode: an unseen scene, a held-out
voice and phrasing), recorded once and replayed for every set-up: the drafted decoding's
guesses (the step before, per axis) stand as often as the motion the policy sees allows,
which noise frames would not show.
    cached     speech states computed once per instruction, prefix KV cache reused
    no_prefix  speech states cached, the prefix (speech + knowledge) run again every chunk
    none       neither: Whisper and the prefix run again every chunk
actions/s = r / chunk latency (the rate the policy alone could sustain). The model was
trained at r = 5; other r measure speed only (positions past 35 tokens were never trained).
Then, as in the cell where the sim and the other nodes share the cores, the cached r = 5
chunk with one core kept busy by a spinning process beside it, at 1 and at 2 torch threads,
and the cached r = 5 chunk decoded one token per forward against the drafted decoding (the
forwards per chunk of each). Then policy_node is started as a process with the checkpoint,
given a text instruction, camera frames and joint states until it publishes a chunk, and its
resident memory (VmRSS) is read. Wall times on this shared 2-core machine; the load average is printed with them.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

RS = (1, 5, 12, 20)
SETUPS = {"cached": (True, True), "no_prefix": (False, True), "none": (False, False)}


def episode(base, n: int):
    """The first ownership evaluation episode's clip samples and knowledge, and the
    observations of its first n chunks (fewer where it ends sooner) in closed loop."""
    from sim_bridge.cell import SimCell
    from vlas_policy.data.record import quiet_native_output
    from vlas_policy.policy import VLASPolicy
    from vlas_speech.frontend import decode_audio
    from vlas_speech.voices import synthesize

    from vlas_policy import evaluation as ev

    with quiet_native_output():
        cell = SimCell(base.model.cfg.robot, camera_size=(64, 64))
    try:
        spec = ev.make_spec(cell, "ownership", 0, "held_out", None)
        samples, info = decode_audio(synthesize(spec.instructions[0], spec.voice))
        cell.reset(seed=spec.seed, task=spec.task)
        pol = VLASPolicy(base.model, base.proc, base.speech_encoder)
        pol.set_instruction(speech_samples=samples, knowledge=spec.knowledge)
        seen = []
        ev.run_stage(cell, pol, n * pol.r, stop_patience=n + 1,
                     on_chunk=lambda obs, chunk, given: seen.append(given))  # fmt: skip
    finally:
        cell.close()
    return samples, info, spec, seen[:n]


def chunk_latencies(base, r, setup, samples, knowledge, frames, n, **kw) -> list[float]:
    """`frames`: the Observations replayed in turn; `kw`: more VLASPolicy options
    (draft_tokens)."""
    from vlas_policy.policy import VLASPolicy

    prefix_cache, speech_cache = SETUPS[setup]
    pol = VLASPolicy(base.model, base.proc, base.speech_encoder, r=r,
                     prefix_cache=prefix_cache, speech_cache=speech_cache, **kw)  # fmt: skip
    pol.set_instruction(speech_samples=samples, knowledge=knowledge)
    out = []
    for i in range(n + 1):
        t0 = time.perf_counter()
        pol.predict_chunk(frames[i % len(frames)])
        if i:  # the first chunk of an instruction also pays Whisper and the prefix: warm-up
            out.append(time.perf_counter() - t0)
    return out


def first_chunk(pol, samples, knowledge, frames) -> dict:
    """The once-per-instruction costs: Whisper encode, prefix prefill, first chunk."""
    pol.speech_encoder.encode(samples)  # warm-up (first call allocates)
    t0 = time.perf_counter()
    states = pol.speech_encoder.encode(samples)
    t1 = time.perf_counter()
    pol.set_instruction(speech_states=states, knowledge=knowledge)
    pol.predict_chunk(frames[0])
    t2 = time.perf_counter()
    return {"whisper_ms": 1000 * (t1 - t0), "first_chunk_ms": 1000 * (t2 - t1),
            "speech_tokens": len(states) // pol.model.cfg.speech.reduction}  # fmt: skip


def under_load(base, samples, knowledge, frames, n: int) -> dict:
    """Torch threads -> the cached r = 5 chunk's median ms with one core kept busy."""
    import torch

    threads = torch.get_num_threads()
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        out = {}
        for t in (1, 2):
            torch.set_num_threads(t)
            lat = chunk_latencies(base, 5, "cached", samples, knowledge, frames, n)
            out[t] = round(1000 * statistics.median(lat), 1)
        return out
    finally:
        busy.kill()
        busy.wait()
        torch.set_num_threads(threads)


def drafting(base, samples, knowledge, frames, n: int) -> dict:
    """The cached r = 5 chunk with drafted decoding (VLASModel._greedy) and with one token per
    forward: median ms and forwards per chunk of each."""
    from vlas_policy.model.llama_step import LlamaStepper
    from vlas_policy.model.modeling import DRAFT_TOKENS

    feed, forwards = LlamaStepper.__call__, []
    LlamaStepper.__call__ = lambda s, x: forwards.append(1) or feed(s, x)  # counts forwards
    out = {}
    try:
        for name, tokens in (("drafted", DRAFT_TOKENS), ("one_token", 0)):
            forwards.clear()
            lat = chunk_latencies(base, 5, "cached", samples, knowledge, frames, n,
                                  draft_tokens=tokens)  # fmt: skip
            out[name] = {"median_ms": round(1000 * statistics.median(lat), 1),
                         "forwards": round(len(forwards) / (n + 1), 1)}  # fmt: skip
    finally:
        LlamaStepper.__call__ = feed
    return out


def untrimmed(base, samples, knowledge, frames) -> dict:
    """The same with the full 30 s window and all 1500 states (300 speech tokens)."""
    import dataclasses

    from vlas_policy.model.speech_encoder import SpeechEncoder
    from vlas_policy.policy import VLASPolicy

    cfg = dataclasses.replace(base.model.cfg.speech, trim_to_utterance=False)
    pol = VLASPolicy(base.model, base.proc, SpeechEncoder(cfg))
    return first_chunk(pol, samples, knowledge, frames)


def node_rss(ckpt: str, timeout_s: float = 120.0) -> dict:
    """policy_node as a process: ready, one text task, one published chunk, then VmRSS."""
    from sensor_msgs.msg import Image, JointState
    from std_msgs.msg import String
    from vlas_common.qos import COMMAND_QOS, SENSOR_QOS
    from vlas_common.testing import RosClient, RosGraph
    from vlas_description.robots import load_robot

    from vlas_common import topics

    graph = RosGraph()
    client = RosClient(graph.domain_id, "bench_client")
    try:
        node = graph.start("vlas_policy", "policy_node", params={"checkpoint": ckpt})
        chunks = client.collect(topics.ACTION_TOKENS, COMMAND_QOS)
        t0 = time.monotonic()
        # ready by discovery: its chunk publisher comes once the checkpoint has loaded (a
        # volatile "ready" event sent before this client matched would be lost)
        client.wait_for(lambda: client.node.count_publishers(topics.ACTION_TOKENS.name) > 0
                        or not node.alive, timeout_s, "policy_node ready")  # fmt: skip
        if not node.alive:
            raise RuntimeError(f"policy_node exited:\n{node.log()}")
        ready_s = time.monotonic() - t0
        rss_ready = _rss_mb(node.proc.pid)
        pubs = {k: client.node.create_publisher(Image, t.name, SENSOR_QOS)
                for k, t in (("s", topics.CAMERA_STATIC), ("g", topics.CAMERA_GRIPPER))}  # fmt: skip
        jpub = client.node.create_publisher(JointState, topics.JOINT_STATES.name, SENSOR_QOS)
        tpub = client.node.create_publisher(String, topics.TEXT_CMD.name, COMMAND_QOS)
        robot = load_robot("ur5")
        img = Image(height=64, width=64, encoding="rgb8", step=192, data=bytes(64 * 64 * 3))
        js = JointState(name=list(robot.joint_names), position=[*robot.home, 0.02])
        client.spin_for(1.0)
        tpub.publish(String(data="pick up the red block"))
        deadline = time.monotonic() + timeout_s
        while len(chunks) < 3 and time.monotonic() < deadline:
            for p in pubs.values():
                p.publish(img)
            jpub.publish(js)
            client.spin_for(0.05)
        return {"ready_s": round(ready_s, 1), "rss_ready_mb": rss_ready,
                "rss_running_mb": _rss_mb(node.proc.pid), "chunks_received": len(chunks)}  # fmt: skip
    finally:
        client.close()
        graph.close()


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return round(int(line.split()[1]) / 1024, 1)
    return float("nan")


def main(argv=None) -> int:
    from vlas_policy.policy_node import resolve_checkpoint

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default="", help="default: the shipped checkpoint")
    ap.add_argument("--chunks", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (policy_node runs 1)")
    ap.add_argument("--no-node", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    import torch
    from vlas_policy.policy import VLASPolicy

    torch.set_num_threads(a.threads)
    ckpt = str(resolve_checkpoint(a.checkpoint))
    base = VLASPolicy.from_checkpoint(ckpt)
    samples, info, spec, frames = episode(base, a.chunks + 1)
    knowledge = spec.knowledge
    print(f"checkpoint {ckpt}; \"{spec.instructions[0]}\" ({spec.voice.key}, "
          f"{info.duration_s:.2f} s), {len(frames)} observations; threads {a.threads}; "
          f"load average {os.getloadavg()[0]:.1f}")  # fmt: skip
    once = first_chunk(base, samples, knowledge, frames)
    print(f"per instruction, trimmed to the clip: Whisper-base encode {once['whisper_ms']:.0f} ms "
          f"({once['speech_tokens']} speech tokens), first chunk {once['first_chunk_ms']:.0f} ms")  # fmt: skip
    full = untrimmed(base, samples, knowledge, frames)
    print(f"per instruction, full 30 s window: Whisper-base encode {full['whisper_ms']:.0f} ms "
          f"({full['speech_tokens']} speech tokens), first chunk {full['first_chunk_ms']:.0f} ms")  # fmt: skip
    rows = {}
    print(f"{'r':>3} " + "".join(f"{s + ' ms/chunk':>20}{'act/s':>8}" for s in SETUPS))
    for r in RS:
        row = {}
        for setup in SETUPS:
            lat = chunk_latencies(base, r, setup, samples, knowledge, frames, a.chunks)
            med = statistics.median(lat)
            row[setup] = {"median_ms": round(1000 * med, 1), "actions_per_s": round(r / med, 1),
                          "p90_ms": round(1000 * float(np.quantile(lat, 0.9)), 1)}  # fmt: skip
        rows[r] = row
        print(f"{r:>3} " + "".join(f"{row[s]['median_ms']:>20.1f}{row[s]['actions_per_s']:>8.1f}"
                                   for s in SETUPS))  # fmt: skip
    loaded = under_load(base, samples, knowledge, frames, max(3, a.chunks // 2))
    print(
        "r = 5, cached, one core busy beside it: "
        + ", ".join(f"{t} torch thread(s) {ms:.1f} ms/chunk" for t, ms in loaded.items())
    )
    drafted = drafting(base, samples, knowledge, frames, a.chunks)
    print("r = 5, cached, " + ", ".join(f"{k.replace('_', ' ')}: {v['median_ms']:.1f} ms/chunk, "
                                        f"{v['forwards']} forwards" for k, v in drafted.items()))  # fmt: skip
    report = {"checkpoint": ckpt, "instruction": spec.instructions[0], "voice": spec.voice.key,
              "observations": len(frames), "load_average": os.getloadavg()[0], "per_instruction": once,
              "per_instruction_untrimmed": full, "chunks": rows,
              "one_core_busy_ms": loaded, "decoding": drafted}  # fmt: skip
    if not a.no_node:
        report["policy_node"] = node_rss(ckpt)
        n = report["policy_node"]
        print(f"policy_node: ready in {n['ready_s']} s, VmRSS {n['rss_ready_mb']} MB at ready, "
              f"{n['rss_running_mb']} MB while running ({n['chunks_received']} chunks)")  # fmt: skip
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

#!/usr/bin/env python3
"""The whole graph as a user starts it: time to ready, resident memory, speech to motion.

    python bench/bench_graph.py --out out/bench/graph.json [--trials 3]

Starts `scripts/cell.py` as its own process (a fresh ROS_DOMAIN_ID), takes the time from its
start to its "graph ready" line (target <= 30 s), sums the resident memory of every node
process under it (target <= 4 GB), then, as an independent client, resets the scene to a
lift task, speaks its instruction in a held-out voice on /speech_cmd and times the first
/vlas/context, the first /vlas/action_tokens chunk and the first /joint_cmd that moves the
arm after that chunk; the same for the ASR cascade (faster-whisper on the same Whisper-base
transcribes the clip, the transcript goes on /text_cmd; its transcription time counts) and for
the text itself, side by side in one run; and the sim's real-time factor over the trials
(its /clock against the wall: the graph slows down alike where the machine cannot keep up).
Prints one table and writes the JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from cell_process import CellProcess

MOVE_RAD = 1e-3  # a /joint_cmd this far from the first one counts as motion


def descendants(pid: int) -> list[int]:
    """Every live process under `pid` (from /proc)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(entry.name))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for c in children.get(p, []):
            out.append(c)
            todo.append(c)
    return out


def rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


class Probe:
    """An independent rclpy client: sends instructions, times what comes back."""

    def __init__(self):
        import rclpy
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Int32MultiArray, String, UInt8MultiArray
        from vlas_common.qos import COMMAND_QOS, SPEECH_QOS

        from vlas_common import topics

        rclpy.init()
        self.rclpy = rclpy
        self.node = rclpy.create_node("bench_graph")
        self.String, self.UInt8MultiArray = String, UInt8MultiArray
        self.speech = self.node.create_publisher(
            UInt8MultiArray, topics.SPEECH_CMD.name, SPEECH_QOS
        )
        self.text = self.node.create_publisher(String, topics.TEXT_CMD.name, COMMAND_QOS)
        self.reset = self.node.create_publisher(String, topics.SIM_RESET_REQUEST.name, COMMAND_QOS)
        self.t: dict[str, float] = {}
        self.first_cmd = None
        self.node.create_subscription(
            String, topics.CONTEXT.name, lambda m: self._mark("context"), COMMAND_QOS
        )
        self.node.create_subscription(
            Int32MultiArray, topics.ACTION_TOKENS.name, lambda m: self._mark("tokens"), COMMAND_QOS
        )
        self.node.create_subscription(JointState, topics.JOINT_CMD.name, self._on_cmd, COMMAND_QOS)
        self.node.create_subscription(String, topics.STATUS.name, self._on_status, 100)
        self.clock: list[tuple[float, float]] = []  # (wall s, sim s) of each /clock
        self.node.create_subscription(Clock, "/clock", self._on_clock, 10)

    def _on_clock(self, msg) -> None:
        self.clock.append((time.monotonic(), msg.clock.sec + 1e-9 * msg.clock.nanosec))

    def real_time_factor(self) -> float | None:
        """Sim seconds per wall second from the first trial's /clock to the last's."""
        if len(self.clock) < 2:
            return None
        (w0, s0), (w1, s1) = self.clock[0], self.clock[-1]
        return round((s1 - s0) / (w1 - w0), 3) if w1 > w0 else None

    def _mark(self, what: str) -> None:
        """Chunks and motion count from the new task's start (the last task may still run)."""
        if what == "context" or "started" in self.t:
            self.t.setdefault(what, time.monotonic())

    def _on_status(self, msg) -> None:
        if '"sim_reset"' in msg.data:
            self.reset_task = json.loads(msg.data).get("task")
        if '"task_started"' in msg.data and "started" not in self.t:
            self.t["started"] = time.monotonic()
            self.first_cmd = None

    def _on_cmd(self, msg) -> None:
        """Motion from the new task's first chunk on (before it the last task may still be
        braking)."""
        pos = np.asarray(msg.position)
        if "tokens" not in self.t:
            return
        if self.first_cmd is None or len(pos) != len(self.first_cmd):
            self.first_cmd = pos
        elif np.max(np.abs(pos - self.first_cmd)) > MOVE_RAD:
            self._mark("motion")

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.rclpy.spin_once(self.node, timeout_sec=0.01)

    def trial(self, seed: int, prepare, send, timeout_s: float) -> dict:
        """Reset the scene to a lift task, give its own instruction (`prepare(text)`: the
        clip, say, before the clock starts; `send(prepared)`), time the first reply of each
        kind."""
        self.reset_task = None
        self.reset.publish(self.String(data=json.dumps({"seed": seed, "task": "lift"})))
        self.spin(3.0)  # the arm settles at home; the detokenizer resyncs
        if not self.reset_task:
            raise RuntimeError(f"sim_node did not reset to a lift task (seed {seed})")
        prepared = prepare(self.reset_task["stages"][0]["instruction"])
        self.t, self.first_cmd = {}, None
        self.spin(0.5)
        t0 = time.monotonic()
        send(prepared)  # the ASR cascade transcribes inside send(): its time counts
        while time.monotonic() - t0 < timeout_s and "motion" not in self.t:
            self.spin(0.02)
        return {k: round(v - t0, 3) for k, v in self.t.items()}

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("out/bench/graph.json"))
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--timeout", type=float, default=20.0, help="seconds to first motion")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "91")))
    args = ap.parse_args(argv)
    os.environ["ROS_DOMAIN_ID"] = str(args.domain)

    from vlas_policy.asr import WhisperAsr
    from vlas_speech.frontend import decode_audio
    from vlas_speech.voices import held_out_voices, synthesize

    log_dir = args.out.parent / "graph_logs"
    cell = CellProcess("--log-dir", str(log_dir))
    try:
        ready_s = cell.wait_ready()
        if ready_s is None:
            print("the graph did not come up", file=sys.stderr)
            return 1
        probe = Probe()
        probe.spin(2.0)
        procs = {p: cmdline(p) for p in descendants(cell.pid)}
        rss = {p: rss_mb(p) for p in procs}
        voice = held_out_voices()[0]
        asr = WhisperAsr(threads=2)

        def speak(text: str) -> bytes:
            return synthesize(text, voice)

        paths = {  # (prepare before the clock starts, send)
            "speech (VLAS)": (
                speak,
                lambda wav: probe.speech.publish(probe.UInt8MultiArray(data=wav)),
            ),
            "ASR cascade": (
                speak,
                lambda wav: probe.text.publish(
                    probe.String(data=asr.transcribe(decode_audio(wav)[0]))
                ),
            ),
            "text": (str, lambda text: probe.text.publish(probe.String(data=text))),
        }
        # Warm-up, as a running cascade would be.
        asr.transcribe(decode_audio(speak("lift the red block"))[0])
        rows = {k: [] for k in paths}
        probe.clock.clear()
        for i in range(args.trials):
            for k, (name, (prepare, send)) in enumerate(paths.items()):
                rows[name].append(probe.trial(100 * (k + 1) + i, prepare, send, args.timeout))
        rss_after = {p: rss_mb(p) for p in procs}
        rtf = probe.real_time_factor()
        probe.close()
    finally:
        cell.stop()
    left = [p for p in procs if Path(f"/proc/{p}").exists()]

    def med(kind, key):
        vals = [r[key] for r in rows[kind] if key in r]
        return round(float(np.median(vals)), 3) if vals else None

    nodes = {
        next((a.rsplit("/", 1)[-1] for a in cmd.split() if "/lib/" in a), cmd[:40]): round(
            max(rss[p], rss_after[p]), 1
        )
        for p, cmd in procs.items()
    }
    report = {
        "machine": f"{os.cpu_count()} CPU cores",
        "date": time.strftime("%Y-%m-%d"),
        "ready_s": round(ready_s, 2),
        "rss_mb_total": round(sum(nodes.values()), 1),
        "rss_mb_per_process": nodes,
        "trials": rows,
        "median_s": {
            k: {key: med(k, key) for key in ("context", "started", "tokens", "motion")}
            for k in rows
        },
        "moved": {k: f"{sum('motion' in r for r in rows[k])} of {len(rows[k])}" for k in rows},
        "processes_left": len(left),
        "sim_real_time_factor": rtf,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    print(f"graph ready after {report['ready_s']} s (target <= 30 s)")
    print(f"resident memory, all nodes: {report['rss_mb_total']:.0f} MB (target <= 4096 MB)")
    for name, mb in sorted(nodes.items()):
        print(f"  {name:<24} {mb:8.1f} MB")
    print(f"{'instruction':<14} {'context s':>10} {'task start s':>13} {'1st chunk s':>12} "
          f"{'1st motion s':>13} {'moved':>8}")  # fmt: skip
    for k, m in report["median_s"].items():
        print(f"{k:<14} {m['context']!s:>10} {m['started']!s:>13} {m['tokens']!s:>12} "
              f"{m['motion']!s:>13} {report['moved'][k]:>8}")  # fmt: skip
    print(f"sim real-time factor over the trials: {rtf}")
    print(f"processes left after stop: {len(left)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

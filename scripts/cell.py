#!/usr/bin/env python3
"""Start the whole VLAS cell, one process per node, and keep it running.

    python scripts/cell.py                      # sim (UR5), detokenizer, policy, voice RAG
    python scripts/cell.py --robot panda        # the Franka Panda in the sim
    python scripts/cell.py --no-sim             # the UR5 driver stub instead of the sim
    python scripts/cell.py --mic                # plus audio_capture on the microphone
    python scripts/cell.py --text "lift the red block"   # send one text instruction
    python scripts/cell.py --demo --out out/demo_cell    # the voice demo (make demo-cell)

Every node runs from its installed executable (install/<pkg>/lib/<pkg>/<exe>, as `ros2 run`)
with its params file from share/<pkg>/config. The orchestrator waits until each node
publishes its topics, prefixes and keeps each node's log (--log-dir), restarts a crashed node
with backoff while the arm holds its last command, and on SIGINT or SIGTERM stops every node.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

from vlas_common.supervisor import NodeSpec, Supervisor
from vlas_common.testing import find_executable

from vlas_common import topics

READY_TIMEOUT_S = 60.0


def params_file(package: str, name: str) -> str:
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        path = Path(prefix) / "share" / package / "config" / name
        if prefix and path.exists():
            return str(path)
    raise FileNotFoundError(f"share/{package}/config/{name} not found; run `make build`")


def node_spec(
    name: str,
    package: str,
    executable: str,
    ready: tuple[topics.Topic, ...],
    config: str | None = None,
    params: dict | None = None,
) -> NodeSpec:
    cmd = [find_executable(package, executable), "--ros-args", "-r", f"__node:={name}"]
    if config:
        cmd += ["--params-file", params_file(package, config)]
    for key, value in (params or {}).items():
        cmd += ["-p", f"{key}:={json.dumps(value) if isinstance(value, str) else value}"]
    return NodeSpec(name, tuple(cmd), tuple(t.name for t in ready))


def build_graph(args) -> list[NodeSpec]:
    robot = "ur5" if args.no_sim else args.robot
    # The nodes that drive the sim follow its /clock: a machine too slow for real time slows
    # the whole loop down alike instead of leaving the arm behind the commands.
    clock = {} if args.no_sim else {"use_sim_time": True}
    specs = []
    if args.no_sim:
        specs.append(
            node_spec(
                "ur5_driver_stub",
                "ur5_driver_stub",
                "ur5_driver_stub",
                (topics.JOINT_STATES, topics.FORWARD_POSITION_COMMANDS),
                "ur5_driver_stub.yaml",
            )
        )
    else:
        specs.append(
            node_spec(
                "sim_node",
                "sim_bridge",
                "sim_node",
                (topics.JOINT_STATES, topics.CAMERA_STATIC, topics.CAMERA_GRIPPER),
                "sim.yaml",
                {"robot": robot, "seed": args.seed},
            )
        )
    specs.append(
        node_spec(
            "detokenizer_node",
            "vlas_policy",
            "detokenizer_node",
            (topics.JOINT_CMD,),
            f"detokenizer_{robot}.yaml",
            clock,
        )
    )
    rag_params = {"db_path": args.profiles} if args.profiles else {}
    specs.append(
        node_spec(
            "voice_rag_node",
            "voice_rag",
            "voice_rag_node",
            (topics.CONTEXT,),
            "voice_rag.yaml",
            rag_params,
        )
    )
    policy_params = {"checkpoint": args.checkpoint} if args.checkpoint else {}
    policy_params.update(clock)
    specs.append(
        node_spec(
            "policy_node",
            "vlas_policy",
            "policy_node",
            (topics.ACTION_TOKENS,),
            "policy.yaml",
            policy_params,
        )
    )
    if args.mic:
        specs.append(
            node_spec(
                "audio_capture",
                "vlas_speech",
                "audio_capture",
                (topics.SPEECH_CMD,),
                "audio_capture.yaml",
                {"source": "mic"},
            )
        )
    return specs


class GraphWatch:
    """An rclpy participant of the orchestrator: readiness checks, instructions, and the
    supervisor's node events on /vlas/status."""

    def __init__(self):
        import rclpy
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import String
        from vlas_common.qos import COMMAND_QOS
        from vlas_common.ros import StatusPublisher

        # The orchestrator handles SIGINT/SIGTERM itself: it must still report and stop nodes.
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        self.rclpy = rclpy
        self.node = rclpy.create_node("vlas_cell")
        self.report = StatusPublisher(self.node)  # node_started / node_crashed / node_down
        self.text_pub = self.node.create_publisher(String, topics.TEXT_CMD.name, COMMAND_QOS)

    def ready(self, spec: NodeSpec) -> bool:
        return all(self.node.count_publishers(t) > 0 for t in spec.ready_topics)

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.rclpy.spin_once(self.node, timeout_sec=0.02)

    def send_text(self, text: str) -> None:
        from std_msgs.msg import String

        self.text_pub.publish(String(data=text))

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def wait_ready(sup: Supervisor, watch: GraphWatch, timeout_s: float) -> float:
    """Seconds until every node publishes its topics; raises naming the nodes not ready."""
    start = time.monotonic()
    pending = {s.name: s for s in sup.specs}
    while pending:
        if time.monotonic() - start > timeout_s:
            raise TimeoutError(f"nodes not ready after {timeout_s:.0f} s: {sorted(pending)}")
        sup.poll()
        watch.spin(0.1)
        for name in [n for n, s in pending.items() if watch.ready(s)]:
            print(f"[cell] {name} ready after {time.monotonic() - start:.1f} s", flush=True)
            del pending[name]
    return time.monotonic() - start


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--robot", choices=("ur5", "panda"), default="ur5")
    p.add_argument("--no-sim", action="store_true", help="UR5 driver stub instead of the sim")
    p.add_argument("--mic", action="store_true", help="also run audio_capture on the microphone")
    p.add_argument("--text", help="send this text instruction once the graph is ready")
    p.add_argument("--checkpoint", help="policy checkpoint directory (default: the shipped one)")
    p.add_argument("--seed", type=int, default=0, help="sim scene seed")
    p.add_argument("--log-dir", default="log/cell", help="one log file per node")
    p.add_argument("--ready-timeout", type=float, default=READY_TIMEOUT_S)
    p.add_argument("--duration", type=float, default=0.0, help="stop after this long (0: never)")
    p.add_argument("--profiles", help="voice profile store (default: voice_rag's; --demo: OUT/)")
    d = p.add_argument_group("demo")
    d.add_argument("--demo", action="store_true", help="run the voice demo, then stop")
    d.add_argument("--out", default="out/demo_cell", help="demo videos, clips and results")
    d.add_argument("--trials", type=int, default=4, help="demo trials")
    d.add_argument("--trial-timeout", type=float, default=60.0, help="sim seconds per demo trial")
    args = p.parse_args(argv)
    if args.demo and not args.profiles:
        args.profiles = str(Path(args.out) / "voice_profiles.db")
    if args.demo and args.no_sim:
        p.error("--demo needs the sim (it judges each trial by the sim's success signal)")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    stop = {"now": False}

    def on_signal(signum, frame):
        stop["now"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    watch = GraphWatch()
    levels = {"crashed": "error", "down": "error"}

    def on_event(name, event, info):
        print(f"[cell] {name} {event} {json.dumps(info)}", flush=True)
        watch.report(f"node_{event}", levels.get(event, "info"), name=name, **info)

    sup = Supervisor(build_graph(args), dict(os.environ), Path(args.log_dir), on_event)
    t0 = time.monotonic()
    try:
        sup.start_all()
        ready_s = wait_ready(sup, watch, args.ready_timeout)
        print(f"[cell] graph ready in {ready_s:.1f} s", flush=True)
        if args.text:
            watch.send_text(args.text)
        if args.demo:
            from vlas_policy.cell_trials import run_demo

            def spin(seconds: float) -> None:
                sup.poll()  # a crashed node is restarted while the demo waits
                watch.spin(seconds)

            results = run_demo(
                watch.node, spin, args.profiles, Path(args.out), args.trials, args.seed,
                args.trial_timeout,
            )  # fmt: skip
            return 0 if results else 1
        while not stop["now"]:
            if sup.poll() and not sup.running:
                return 1
            watch.spin(0.2)
            if args.duration and time.monotonic() - t0 > args.duration:
                break
        return 0
    except TimeoutError as exc:
        print(f"[cell] {exc}", file=sys.stderr, flush=True)
        return 2
    finally:
        sup.stop_all()
        watch.close()


if __name__ == "__main__":
    sys.exit(main())

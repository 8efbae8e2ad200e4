"""Detokenizer timings: one control cycle, one IK solve, and the real loop's period jitter.

    source env.sh && python bench/bench_detokenizer.py [--robot ur5] [--loop-seconds 10]

(The nodes' log lines go to stderr; the figures to stdout.)

1. control cycle: one ruckig update (JointStreamer.step) plus building the /joint_cmd
   JointState, while the target changes every 12 cycles (as at 10 Hz policy steps);
   also the whole Detokenizer.tick including the IK of the cycles that take a step.
2. IK solve: Kinematics.ik for a goal one full relative action (2 cm, 0.05 rad per axis) away,
   seeded from the current joints, as the detokenizer calls it.
3. loop jitter (UR5): the real DetokenizerNode (its 125 Hz timer, subscriptions, /joint_cmd
   publisher) spins for `--loop-seconds` against ur5_driver_stub (standalone) as a process,
   with a 5-step chunk every 0.4 s; the period between timer callbacks is measured.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from sensor_msgs.msg import JointState
from vlas_description.kinematics import Kinematics
from vlas_description.robots import load_robot
from vlas_policy.detokenizer import Detokenizer, DetokenizerParams
from vlas_policy.smoothing import JointStreamer

from vlas_policy import action_tokens as tok


class Timer:
    """Wall time and this thread's CPU time of each timed block: on a loaded machine the wall
    tail is other processes preempting this one, the CPU tail is the work itself."""

    def __init__(self):
        self.wall, self.cpu = [], []

    def __enter__(self):
        self._w, self._c = time.perf_counter(), time.thread_time()

    def __exit__(self, *exc):
        self.wall.append(time.perf_counter() - self._w)
        self.cpu.append(time.thread_time() - self._c)

    def report(self) -> str:
        w, c = np.asarray(self.wall) * 1e3, np.asarray(self.cpu) * 1e3
        return (
            f"median {np.median(w):.3f} ms, p99 {np.percentile(w, 99):.3f} ms wall "
            f"(cpu median {np.median(c):.3f} ms, p99 {np.percentile(c, 99):.3f} ms; n={w.size})"
        )


def bench_cycle(robot, n: int) -> None:
    rng = np.random.default_rng(0)
    lim = robot.limits
    streamer = JointStreamer(lim, robot.control_rate_hz)
    q0 = np.append(robot.home, robot.gripper_open)
    streamer.reset(q0)
    names = list(robot.joint_names)
    timer = Timer()
    for k in range(n):
        if k % 12 == 0:
            streamer.set_target(q0 + rng.uniform(-0.3, 0.3, q0.size) * (lim.upper - lim.lower) / 8)
        with timer:
            cmd = streamer.step()
            msg = JointState()
            msg.name = names
            msg.position = cmd.position.tolist()
            msg.velocity = cmd.velocity.tolist()
    print(f"control cycle (ruckig update + JointState): {timer.report()}")

    detok = Detokenizer(DetokenizerParams(robot=robot.name))
    detok.set_joint_state(names, q0)
    timer, dt = Timer(), 1.0 / robot.control_rate_hz
    lo, hi = tok.action_token_range(detok.params.vocab_size)
    for k in range(n):
        now = k * dt
        if k % 50 == 0:  # a 5-step chunk every 0.4 s, as the policy sends them
            detok.submit_chunk(rng.integers(lo, hi + 1, 35), (5, 7), now)
        with timer:
            cmd = detok.tick(now)
        detok.set_joint_state(names, cmd.position)
    print(f"Detokenizer.tick (with IK on step cycles): {timer.report()}")


def bench_ik(robot, n: int) -> None:
    from vlas_description.ee_action import apply_action

    kin = Kinematics(robot)
    rng = np.random.default_rng(1)
    timer, ok, q = Timer(), 0, robot.home.copy()
    for _ in range(n):
        pose = kin.fk(q)
        action = np.append(rng.choice([-1.0, 1.0], 6), 1.0)
        goal = apply_action(pose, action, robot.workspace)
        with timer:
            res = kin.ik(goal, q)
        ok += res.success
        q = res.q if res.success else robot.home.copy()
    print(f"IK solve (one full action step away): {timer.report()}; converged {ok}/{n}")


def bench_loop(seconds: float, realtime_priority: int) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Int32MultiArray, MultiArrayDimension
    from vlas_common.qos import COMMAND_QOS
    from vlas_common.testing import RosGraph
    from vlas_policy.detokenizer_node import DetokenizerNode

    from vlas_common import topics

    graph = RosGraph()
    args = ["bench_detokenizer", "--ros-args", "-p", f"realtime_priority:={realtime_priority}"]
    rclpy.init(args=args, domain_id=graph.domain_id)
    try:
        graph.start("ur5_driver_stub", "ur5_driver_stub", params={"standalone": True})
        node = DetokenizerNode()  # the real node: its timer, subscriptions and publisher
        ticks: list[float] = []
        cycle = node.timer.callback

        def timed_cycle():
            ticks.append(time.perf_counter())
            cycle()

        node.timer.callback = timed_cycle
        feeder = rclpy.create_node("bench_feeder")
        pub = feeder.create_publisher(Int32MultiArray, topics.ACTION_TOKENS.name, COMMAND_QOS)
        rng = np.random.default_rng(2)

        def send_chunk():  # what the policy sends: 5 steps every 0.4 s
            if node.core.measured is None:
                return  # the stub's /joint_states not there yet
            ids = tok.encode(rng.uniform(-0.5, 0.5, (5, 7)), node.params.vocab_size)
            msg = Int32MultiArray(data=ids.reshape(-1).tolist())
            msg.layout.dim = [
                MultiArrayDimension(label="step", size=5, stride=35),
                MultiArrayDimension(label="token", size=7, stride=7),
            ]
            pub.publish(msg)

        feeder.create_timer(0.4, send_chunk)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.add_node(feeder)
        end = time.monotonic() + 3.0 + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
        accepted = node.core.counts["chunks"]
        executor.shutdown()
        feeder.destroy_node()
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
        graph.close()
    t = np.array(ticks)
    t = t[t >= t[-1] - seconds]  # the last `seconds`, after start-up
    period = np.diff(t)
    nominal = 1.0 / 125.0
    jitter = np.abs(period - nominal)
    print(
        f"timer loop at 125 Hz (realtime_priority {realtime_priority}), {seconds:.0f} s: {len(t)} cycles ({len(t) / (t[-1] - t[0]):.1f} Hz),"
        f" {accepted} chunks executed; period median {np.median(period) * 1e3:.3f} ms; "
        f"jitter |period - 8 ms| median {np.median(jitter) * 1e3:.3f} ms, "
        f"p99 {np.percentile(jitter, 99) * 1e3:.3f} ms, max {jitter.max() * 1e3:.3f} ms"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="ur5", choices=["ur5", "panda"])
    ap.add_argument("--cycles", type=int, default=5000)
    ap.add_argument("--ik-solves", type=int, default=1000)
    ap.add_argument("--loop-seconds", type=float, default=10.0)
    ap.add_argument(
        "--realtime-priority",
        type=int,
        nargs="+",
        default=[0, 10],
        help="detokenizer_node realtime_priority values to run the loop with (0: normal)",
    )
    args = ap.parse_args()
    robot = load_robot(args.robot)
    bench_cycle(robot, args.cycles)
    bench_ik(robot, args.ik_solves)
    if args.loop_seconds > 0:
        for priority in args.realtime_priority:
            bench_loop(args.loop_seconds, priority)


if __name__ == "__main__":
    main()

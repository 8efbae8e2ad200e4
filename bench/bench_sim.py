"""sim_node's real-time factor with both cameras on, and its resident memory.

    python bench/bench_sim.py [--seconds 20] [--robot ur5] [--size 128] [--max-catch-up 0.025]

Starts sim_node as a real process on a private ROS domain, listens to /clock and both camera
topics from an independent client, and prints sim-time advance / wall time, the camera
rates, the node's CPU time per simulated second (what one free core needs for real time,
independent of other load) and its peak and final RSS (/proc VmHWM, VmRSS).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from vlas_common.qos import SENSOR_QOS
from vlas_common.testing import RosClient, RosGraph

from vlas_common import topics


def _rss_mb(pid: int) -> tuple[float, float]:
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        fields[key] = value.strip()
    return int(fields["VmRSS"].split()[0]) / 1024, int(fields["VmHWM"].split()[0]) / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="measurement window (wall s)")
    ap.add_argument("--robot", default="ur5", choices=("ur5", "panda"))
    ap.add_argument(
        "--max-catch-up", type=float, default=None, help="sim_node's max_catch_up_s (s)"
    )
    ap.add_argument("--size", type=int, default=128, help="camera width = height, px")
    ap.add_argument("--warmup", type=float, default=5.0, help="seconds ignored after startup")
    args = ap.parse_args()

    graph = RosGraph()
    client = None
    try:
        node = graph.start(
            "sim_bridge",
            "sim_node",
            params={
                "robot": args.robot,
                "camera_width": args.size,
                "camera_height": args.size,
                "seed": 1,
                "task": "place_tray",
                **({} if args.max_catch_up is None else {"max_catch_up_s": args.max_catch_up}),
            },
        )
        client = RosClient(graph.domain_id, "bench_sim")
        clock = client.collect(topics.CLOCK, 10)
        static = client.collect(topics.CAMERA_STATIC, SENSOR_QOS)
        gripper = client.collect(topics.CAMERA_GRIPPER, SENSOR_QOS)
        client.wait_for(lambda: clock and static and gripper, 60.0, "clock and both cameras")
        client.spin_for(args.warmup)

        def sim_now() -> float:
            c = clock[-1].clock
            return c.sec + c.nanosec * 1e-9

        n_static, n_gripper = len(static), len(gripper)
        wall0, sim0 = time.monotonic(), sim_now()
        cpu0 = _cpu_s(node.proc.pid)
        client.spin_for(args.seconds)
        wall = time.monotonic() - wall0
        sim = sim_now() - sim0
        cpu = _cpu_s(node.proc.pid) - cpu0
        rss, hwm = _rss_mb(node.proc.pid)
        if not node.alive():
            raise SystemExit(f"sim_node died:\n{node.log()}")
    finally:
        if client is not None:
            client.close()
        graph.close()

    print(f"sim_node, robot {args.robot}, both cameras {args.size}x{args.size} at 10 Hz (default)")
    print("| metric | value | target |")
    print("|---|---|---|")
    print(f"| real-time factor (sim s / wall s over {wall:.1f} s) | {sim / wall:.3f} | >= 1.0 |")
    print(f"| static camera rate (wall) | {(len(static) - n_static) / wall:.1f} Hz | 10 |")
    print(f"| gripper camera rate (wall) | {(len(gripper) - n_gripper) / wall:.1f} Hz | 10 |")
    print(f"| sim_node CPU | {100 * cpu / wall:.0f} % of one core | |")
    # Load-independent: the real-time factor one free core would give is sim / cpu.
    print(f"| sim_node CPU per simulated second | {cpu / sim:.3f} s | < 1.0 |")
    print(f"| sim_node RSS now / peak | {rss:.0f} MB / {hwm:.0f} MB | <= 500 MB |")


def _cpu_s(pid: int) -> float:
    """utime + stime of a process, seconds."""
    import os

    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


if __name__ == "__main__":
    main()

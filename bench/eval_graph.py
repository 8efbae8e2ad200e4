#!/usr/bin/env python3
"""A part of the evaluation through the full ROS graph, beside the in-process numbers.

    python bench/eval_graph.py --episodes 2 --out out/ros_eval [--families ownership compound]

The episodes are vlas_policy.evaluation's (unseen scene seeds, held-out voices and
phrasings, the speaker's knowledge). Each runs twice on the same episode: in-process
(`run_episode`, VLAS speech + RAG, the evaluation's own loop) and through the graph that
scripts/cell.py starts, as an outside client drives it: the voice enrolled over
/voice_rag/enroll, the knowledge over /voice_rag/knowledge, the scene and task over
/vlas/sim/reset_request, the spoken instruction on /speech_cmd, success from the sim's
scene state (vlas_policy.cell_trials). Writes ros_eval.json and one video per graph episode.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from cell_process import CellProcess

DEFAULT_VLAS = "src/vlas_policy/checkpoints/default"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vlas", default=DEFAULT_VLAS, help="checkpoint (the graph's policy too)")
    ap.add_argument("--episodes", type=int, default=2, help="per family")
    ap.add_argument("--families", nargs="*", default=["lift", "ownership", "compound"])
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds per graph episode")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "92")))
    ap.add_argument("--out", type=Path, default=Path("out/ros_eval"))
    a = ap.parse_args(argv)
    os.environ["ROS_DOMAIN_ID"] = str(a.domain)

    import rclpy
    from sim_bridge.cell import SimCell
    from vlas_policy.cell_trials import DemoClient, enroll_missing, run_trial
    from vlas_policy.data.record import quiet_native_output
    from vlas_policy.policy import VLASPolicy

    from vlas_policy import evaluation as ev

    policy = VLASPolicy.from_checkpoint(a.vlas)
    with quiet_native_output():
        cell = SimCell(policy.model.cfg.robot, camera_size=(64, 64))
    cond = next(c for c in ev.PERSONAL_CONDITIONS if c.name == "vlas_rag")
    specs, inproc = [], []
    for family in a.families:
        for i in range(a.episodes):
            spec = ev.make_spec(cell, family, i, "held_out", policy.speech_encoder)
            if spec is not None:
                specs.append(spec)
                inproc.append(ev.run_episode(cell, policy, spec, cond).success)
    cell.close()
    del policy
    a.out.mkdir(parents=True, exist_ok=True)
    db = Path(tempfile.mkdtemp(prefix="ros_eval_")) / "profiles.db"
    proc = CellProcess("--checkpoint", a.vlas, "--profiles", str(db),
                       "--log-dir", str(a.out / "logs"))  # fmt: skip
    graph, t0 = [], time.monotonic()
    try:
        if proc.wait_ready() is None:
            print("the graph did not come up", file=sys.stderr)
            return 1
        rclpy.init()
        node = rclpy.create_node("eval_graph")

        def spin(seconds: float) -> None:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.01)

        client = DemoClient(node, spin)
        client.wait_subscribers()
        people = {f"speaker{k}": s.voice for k, s in enumerate(specs)}
        enroll_missing(client, str(db), people)
        for k, spec in enumerate(specs):
            r = run_trial(client, f"speaker{k}", spec.voice, spec.task.to_dict(), spec.seed,
                          a.out, a.timeout, spec.instructions, spec.profile)  # fmt: skip
            graph.append(r.success)
            print(f"{spec.family} #{spec.index}: graph {r.success} ({r.ended_by}), "
                  f"in-process {inproc[k]}; heard {r.speaker_heard}", flush=True)  # fmt: skip
        node.destroy_node()
        rclpy.try_shutdown()
    finally:
        proc.stop()
    families = {}
    for spec, g, i in zip(specs, graph, inproc, strict=False):
        row = families.setdefault(spec.family, {"n": 0, "graph": 0, "inprocess": 0})
        row["n"] += 1
        row["graph"] += int(g)
        row["inprocess"] += int(i)
    for row in families.values():
        row["graph_rate"] = row["graph"] / row["n"]
        row["inprocess_rate"] = row["inprocess"] / row["n"]
    report = {"vlas": a.vlas, "wall_s": round(time.monotonic() - t0, 1), "families": families}
    (a.out / "ros_eval.json").write_text(json.dumps(report, indent=1) + "\n")
    for fam, row in families.items():
        print(f"{fam:<12} n={row['n']}  graph {row['graph_rate']:.0%}  "
              f"in-process {row['inprocess_rate']:.0%}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())

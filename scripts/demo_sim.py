"""Demo: the UR5 in the pybullet cell does a task with the scripted expert; the two camera
views (static | gripper) are saved side by side as an MP4.

    python scripts/demo_sim.py --out out/demo [--family two_stage] [--seed 0] [--robot ur5]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
from sim_bridge.cell import SimCell
from sim_bridge.expert import run_expert_episode
from sim_bridge.tasks import FAMILIES, knowledge_text
from vlas_description.ee_action import DEFAULT_ACTION_RATE_HZ
from vlas_description.robots import ROBOTS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    ap.add_argument("--robot", default="ur5", choices=ROBOTS)
    ap.add_argument("--family", default="two_stage", choices=FAMILIES)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", type=int, default=256, help="camera width = height, px")
    args = ap.parse_args()

    cell = SimCell(args.robot, camera_size=(args.size, args.size))
    task = cell.reset(args.seed, family=args.family)
    print(
        f"robot {args.robot}, seed {args.seed}, task {task.family}: {' / '.join(task.instructions)}"
    )
    if task.knowledge:
        print(f"knowledge: {knowledge_text(task.knowledge)}")
    frames: list[np.ndarray] = []

    def record(obs, action) -> None:
        frame = np.hstack([obs.static_rgb, obs.gripper_rgb])
        label = cell.monitor.instruction or "done"
        frame = cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)
        h = frame.shape[0]
        cv2.rectangle(frame, (0, h - 24), (frame.shape[1], h), (0, 0, 0), -1)
        cv2.putText(frame, label, (6, h - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
        frames.append(frame)

    result = run_expert_episode(cell, images=True, on_step=record)
    obs = cell.observe()
    last = cv2.cvtColor(np.hstack([obs.static_rgb, obs.gripper_rgb]), cv2.COLOR_RGB2BGR)
    frames += [last] * int(DEFAULT_ACTION_RATE_HZ)  # hold the final view for a second
    cell.close()

    args.out.mkdir(parents=True, exist_ok=True)
    video = args.out / f"{args.robot}_{task.family}_seed{args.seed}.mp4"
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(
        str(video), cv2.VideoWriter_fourcc(*"mp4v"), DEFAULT_ACTION_RATE_HZ, (w, h)
    )
    if not writer.isOpened():
        raise SystemExit(f"OpenCV could not open a video writer for {video}")
    for frame in frames:
        writer.write(frame)
    writer.release()
    outcome = "success" if result.success else "FAILED"
    print(f"outcome: {outcome} after {result.steps} steps ({result.sim_time:.1f} s sim time)")
    print(f"video: {video}")


if __name__ == "__main__":
    main()

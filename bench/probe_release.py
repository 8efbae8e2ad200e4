#!/usr/bin/env python3
"""Where does the held pointer put the tray, or the block below? Its release point in closed
loop, read three ways.

    python bench/probe_release.py --vlas src/vlas_policy/checkpoints/default \\
        --first-episode 1000 --episodes 12 [--family stack] [--speech] [--held-peak on|off]

Runs the evaluation's place_tray (or stack) episodes (vlas_policy.evaluation: unseen scenes,
held-out phrasings, the knowledge given; typed, or with --speech spoken by the episode's
held-out voice) and at every chunk while the jaws hold something reads the release point
the place head gets from the pointer's attention: from the attention's expected cell over
every token (`held_peak` off), from the window around its most attended token of the static
view (TargetPointer.peak_cell, `held_peak` on), and the fine place's x, y (fine_place.py,
trained on objects waiting to be grasped, not read on held rows). Prints per reading the mean
and median distance (x, y) to the destination's centre (the tray's, the block's below) and
the share of readings over it (the tray's extent; for a block, within STACK_XY_TOL).
--held-peak picks the reading that drives the arm (default: the checkpoint's).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vlas", required=True)
    ap.add_argument("--episodes", type=int, default=12)
    ap.add_argument("--first-episode", type=int, default=1000,
                    help="as eval_policy.py's: 1000 on for episodes the benchmark never sees")  # fmt: skip
    ap.add_argument("--family", choices=("place_tray", "stack"), default="place_tray")
    ap.add_argument("--speech", action="store_true", help="spoken instructions")
    ap.add_argument("--held-peak", choices=("on", "off"), default=None)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None, help="every reading, as JSON")
    a = ap.parse_args(argv)

    import torch
    from sim_bridge.cell import SimCell
    from sim_bridge.scene import TRAY_HALF
    from sim_bridge.tasks import STACK_XY_TOL
    from vlas_policy.data.record import quiet_native_output
    from vlas_policy.policy import VLASPolicy

    from vlas_policy import evaluation as ev

    torch.set_num_threads(a.threads)
    policy = VLASPolicy.from_checkpoint(a.vlas)
    model = policy.model
    if not model.cfg.held_pointer:
        raise SystemExit(f"{a.vlas} has no held pointer")
    if a.held_peak is not None:
        model.set_held_peak(a.held_peak == "on")
    ptr = model.pointer
    cond = next(c for c in ev.conditions_for(a.family)
                if c.name == ("speech" if a.speech else "text"))  # fmt: skip
    with quiet_native_output():
        cell = SimCell(model.cfg.robot, camera_size=(64, 64))
    rows, successes, ran = [], 0, 0

    @torch.no_grad()
    def on_chunk(obs, chunk, seen):
        proprio = policy.proc.proprio(seen.proprio)[None]
        if not bool(ptr.fine.holds(proprio)[0]):
            return
        attn = torch.as_tensor(policy.pointer_readout(seen)[0])[None]
        pixels = policy.proc.pixels(seen.static_rgb, seen.gripper_rgb)[None]
        tokens = model._modal_tokens(pixels, None)[0]
        content, _, inside = ptr.look(tokens, attn)

        def place_at(where):
            return ptr.place.grasp_map(content, where)[0]

        stage = cell.monitor.stage
        goal = (cell.scene.tray_xy if a.family == "place_tray"
                else cell.scene.pose(stage.target).pos[:2])  # fmt: skip
        rows.append({
            "episode": spec.index, "goal": [float(v) for v in goal],
            "tcp": ptr.place.tcp(proprio)[0].tolist(), "mean": place_at(inside)[:2].tolist(),
            "peak": place_at(ptr.peak_cell(attn))[:2].tolist(),
            "fine": ptr.fine(pixels, attn, content)[0][0, :2].tolist(),
        })  # fmt: skip

    encoder = policy.speech_encoder if a.speech else None
    try:
        for i in range(a.first_episode, a.first_episode + a.episodes):
            spec = ev.make_spec(cell, a.family, i, "held_out", encoder)
            if spec is None:
                continue
            res = ev.run_episode(cell, policy, spec, cond, on_chunk=on_chunk)
            ran, successes = ran + 1, successes + res.success
    finally:
        cell.close()
    print(f"{a.vlas} (held peak {'on' if model.cfg.held_peak else 'off'}, "
          f"{cond.name}): {successes} of {ran} {a.family} episodes, {len(rows)} held chunks")  # fmt: skip
    if rows:
        goal = np.array([r["goal"] for r in rows])
        for name in ("mean", "peak", "fine"):
            xy = np.array([r[name] for r in rows])
            err = np.linalg.norm(xy - goal, axis=1)
            if a.family == "place_tray":
                over = (np.abs(xy - goal) <= TRAY_HALF[:2]).all(1)
            else:
                over = err < STACK_XY_TOL
            print(f"  {name:4s}: distance to the destination's centre {err.mean():.3f} m mean, "
                  f"{np.median(err):.3f} m median; over it {over.mean():.2f}")  # fmt: skip
    if a.json:
        a.json.write_text(json.dumps(rows) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

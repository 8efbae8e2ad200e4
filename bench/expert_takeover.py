#!/usr/bin/env python3
"""Can the scripted expert finish from the states a policy leaves? The labeler DAgger needs.

    python bench/expert_takeover.py --vlas runs/default/robot_servo --episodes 5 --chunks 15

For each evaluation episode (vlas_policy.evaluation: unseen scenes, held-out phrasings, text
instruction) of each family, the policy runs up to `--chunks` chunks on the first stage
(fewer when the stage passes or the model stops); then `ScriptedExpert.take_over()` goes on
from that state, the arm and the objects where the policy left them, for up to
`--expert-steps`. Prints per family how often the policy alone had passed the first stage,
how often the expert then finished the whole task, and the phases it started in.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter

DEFAULT_FAMILIES = ("lift", "place_tray", "stack", "rotate", "push")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vlas", required=True)
    ap.add_argument("--families", nargs="*", default=list(DEFAULT_FAMILIES))
    ap.add_argument("--episodes", type=int, default=5, help="per family")
    ap.add_argument("--chunks", type=int, default=15, help="policy chunks before the takeover")
    ap.add_argument("--expert-steps", type=int, default=400)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)

    import torch
    from sim_bridge.cell import SimCell
    from sim_bridge.expert import ScriptedExpert, run_expert_episode
    from vlas_policy.evaluation import make_spec, run_stage
    from vlas_policy.policy import VLASPolicy

    torch.set_num_threads(a.threads)
    policy = VLASPolicy.from_checkpoint(a.vlas)
    cell = SimCell(policy.model.cfg.robot, camera_size=(64, 64))
    summary = {}
    try:
        for family in a.families:
            rows = []
            for i in range(a.episodes):
                spec = make_spec(cell, family, i, "held_out", None)
                if spec is None:
                    continue
                cell.reset(seed=spec.seed, task=spec.task)
                policy.set_instruction(text=spec.instructions[0], knowledge=spec.knowledge)
                passed, steps, ended_by, _ = run_stage(cell, policy, a.chunks * policy.r)
                expert = ScriptedExpert(cell)
                expert.take_over()
                start = "done" if expert.done else expert.phase
                res = run_expert_episode(cell, a.expert_steps, expert=expert)
                rows.append({"seed": spec.seed, "policy_passed": passed, "policy_steps": steps,
                             "policy_ended_by": ended_by, "expert_start": start,
                             "expert_steps": res.steps, "success": res.success})  # fmt: skip
                print(json.dumps({"family": family, **rows[-1]}), flush=True)
            summary[family] = {
                "episodes": len(rows),
                "policy_passed_stage1": sum(r["policy_passed"] for r in rows),
                "expert_finished": sum(r["success"] for r in rows),
                "expert_start": dict(Counter(r["expert_start"] for r in rows)),
            }
    finally:
        cell.close()
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Which region does the destination reading send the held object to? Per evaluation episode
of the region families, against the region the task names.

    python bench/probe_destination.py --vlas src/vlas_policy/checkpoints/default \\
        --families place_region preference compound two_stage --first-episode 1000 \\
        --episodes 12 [--speech]

Builds the evaluation's episodes (vlas_policy.evaluation: unseen scenes, held-out phrasings;
typed, or with --speech spoken by the episode's held-out voice; the personal families with
the speaker's knowledge) and reads, for the stage that names a region (a two-stage task's
second), the region VLASPolicy.destination_readout gives, or none. No episode is run: this
tells a misread destination from a failure to carry or let go in closed loop.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

REGION_FAMILIES = ("place_region", "preference", "compound", "two_stage")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vlas", required=True)
    ap.add_argument("--families", nargs="+", choices=REGION_FAMILIES, default=REGION_FAMILIES)
    ap.add_argument("--episodes", type=int, default=12)
    ap.add_argument("--first-episode", type=int, default=1000,
                    help="as eval_policy.py's: 1000 on for episodes the benchmark never sees")  # fmt: skip
    ap.add_argument("--speech", action="store_true", help="spoken instructions")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None, help="every reading, as JSON")
    a = ap.parse_args(argv)

    import torch
    from sim_bridge.cell import SimCell
    from vlas_policy.data.record import quiet_native_output
    from vlas_policy.policy import VLASPolicy

    from vlas_policy import evaluation as ev

    torch.set_num_threads(a.threads)
    policy = VLASPolicy.from_checkpoint(a.vlas)
    if policy.model.destination is None:
        raise SystemExit(f"{a.vlas} has no destination reading")
    with quiet_native_output():
        cell = SimCell(policy.model.cfg.robot, camera_size=(64, 64))
    encoder = policy.speech_encoder if a.speech else None
    rows, counts = [], {}
    try:
        for family in a.families:
            for i in range(a.first_episode, a.first_episode + a.episodes):
                spec = ev.make_spec(cell, family, i, "held_out", encoder)
                if spec is None:
                    continue
                k = next(j for j, s in enumerate(spec.task.stages) if s.primitive == "place_region")
                knowledge = spec.knowledge if family in ev.PERSONAL_FAMILIES else ""
                if a.speech:
                    policy.set_instruction(speech_states=spec.speech_states[k], knowledge=knowledge)
                else:
                    policy.set_instruction(text=spec.instructions[k], knowledge=knowledge)
                read, want = policy.destination_readout(), spec.task.stages[k].target
                verdict = "right" if read == want else ("none" if read is None else "other")
                counts.setdefault(family, Counter())[verdict] += 1
                row = {"family": family, "seed": spec.seed, "instruction": spec.instructions[k],
                       "knowledge": knowledge, "region": want, "read": read}  # fmt: skip
                rows.append(row)
                print(json.dumps(row))
    finally:
        cell.close()
    for family, c in counts.items():
        n = sum(c.values())
        print(f"{family}: {c['right']} of {n} read right, {c['none']} none, "
              f"{c['other']} another region")  # fmt: skip
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

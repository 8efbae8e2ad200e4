#!/usr/bin/env python3
"""Which region does the destination reading send the held object to? Per evaluation episode
and stage, against the region the stage names, the tray, or none.

    python bench/probe_destination.py --vlas src/vlas_policy/checkpoints/default \\
        --families place_region preference compound two_stage --first-episode 1000 \\
        --episodes 12 [--speech] [--destination-margin L]

Builds the evaluation's episodes (vlas_policy.evaluation: unseen scenes, held-out phrasings;
typed, or with --speech spoken by the episode's held-out voice; with the speaker's knowledge,
as the evaluation gives it to VLAS) and reads, for each stage, the region
VLASPolicy.destination_readout gives, or none: a region stage's own region (a two-stage
task's second), a tray stage's tray where the checkpoint reads it (its destination has the
class and the drop spot), none for the rest (a block, a lift, a push, a turn). No episode is
run: this tells a misread destination from a failure to carry or let go in closed loop. The
inference settings' flags (train/servo_gate.py) apply, --destination-margin among them.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

REGION_FAMILIES = ("place_region", "preference", "compound", "two_stage")


def main(argv=None) -> int:
    from sim_bridge.tasks import FAMILIES
    from vlas_policy.model.destination import TRAY
    from vlas_policy.train.servo_gate import add_setting_flags, apply_settings, settings_given

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vlas", required=True)
    ap.add_argument("--families", nargs="+", choices=FAMILIES, default=REGION_FAMILIES)
    ap.add_argument("--episodes", type=int, default=12)
    ap.add_argument("--first-episode", type=int, default=1000,
                    help="as eval_policy.py's: 1000 on for episodes the benchmark never sees")  # fmt: skip
    ap.add_argument("--speech", action="store_true", help="spoken instructions")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None, help="every reading, as JSON")
    add_setting_flags(ap, on_off=True, default="default: the checkpoint's")
    a = ap.parse_args(argv)

    import torch
    from sim_bridge.cell import SimCell
    from vlas_policy.data.record import quiet_native_output
    from vlas_policy.policy import VLASPolicy

    from vlas_policy import evaluation as ev

    torch.set_num_threads(a.threads)
    policy = VLASPolicy.from_checkpoint(a.vlas)
    try:
        apply_settings(policy.model, **settings_given(a))
    except ValueError as exc:
        ap.error(str(exc))
    if policy.model.destination is None:
        raise SystemExit(f"{a.vlas} has no destination reading")
    with quiet_native_output():
        cell = SimCell(policy.model.cfg.robot, camera_size=(64, 64))
    encoder = policy.speech_encoder if a.speech else None
    # typed or spoken, with the speaker's knowledge, as the evaluation instructs VLAS
    cond = {c.name: c for c in ev.BASIC_CONDITIONS}["speech" if a.speech else "text"]
    rows, counts = [], {}
    tray = TRAY if policy.model.reads_tray else None
    try:
        for family in a.families:
            for i in range(a.first_episode, a.first_episode + a.episodes):
                spec = ev.make_spec(cell, family, i, "held_out", encoder)
                if spec is None:
                    continue
                for k, stage in enumerate(spec.task.stages):
                    ev.instruct(policy, spec, cond, k)
                    read = policy.destination_readout()
                    want = {"place_region": stage.target, "place_tray": tray}.get(stage.primitive)
                    verdict = "right" if read == want else ("none" if read is None else "other")
                    kind = "no place" if want is None else "tray" if want == TRAY else "region"
                    counts.setdefault((family, kind), Counter())[verdict] += 1
                    row = {"family": family, "seed": spec.seed, "stage": k,
                           "instruction": spec.instructions[k], "knowledge": spec.knowledge,
                           "region": want, "read": read}  # fmt: skip
                    rows.append(row)
                    print(json.dumps(row))
    finally:
        cell.close()
    for (family, kind), c in counts.items():
        print(f"{family}, stages to {kind}: {c['right']} of {sum(c.values())} read right, "
              f"{c['none']} none, {c['other']} another")  # fmt: skip
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

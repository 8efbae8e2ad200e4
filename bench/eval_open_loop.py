#!/usr/bin/env python3
"""Open-loop action error of a checkpoint on stored demonstrations, against predicting zero.

    python bench/eval_open_loop.py --vlas src/vlas_policy/checkpoints/default --data data/demos

For every --stride-th episode (text instructions, so no Whisper run is needed) and every
--every-th step: the policy (`VLASPolicy`, as policy_node and the evaluation run it) sees the
recorded views, proprio, instruction and knowledge; its first chunk is decoded with the
shared token scheme and compared with the expert's next r actions. Prints the mean absolute
error per action dimension beside that of always predicting 0 (a policy that learned nothing
about where to go). Closed-loop success needs the first well below the second, and above
all at the home pose (t = 0, printed apart): there the arm's pose says nothing about the
task, so that row shows whether the views and the instruction are used at all.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

DIMS = ("dx", "dy", "dz", "droll", "dpitch", "dyaw", "grip")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vlas", default="src/vlas_policy/checkpoints/default")
    ap.add_argument("--data", type=Path, default=Path("data/demos"))
    ap.add_argument("--stride", type=int, default=37, help="every n-th episode")
    ap.add_argument("--every", type=int, default=6, help="every n-th step of an episode")
    ap.add_argument("--max-samples", type=int, default=200)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)

    import torch
    from vlas_policy.action_tokens import decode
    from vlas_policy.data.loader import DemoDataset
    from vlas_policy.policy import Observation, VLASPolicy

    torch.set_num_threads(a.threads)
    policy = VLASPolicy.from_checkpoint(a.vlas)
    data = DemoDataset(a.data)
    err, zero, home = [], [], []
    for j in range(0, len(data), a.stride):
        ep = data[j]
        if ep.modality != "text":
            continue
        for t in range(0, ep.n_steps, a.every):
            policy.set_instruction(text=ep.instruction, knowledge=ep.knowledge)
            obs = Observation(ep.static_rgb[t], ep.gripper_rgb[t], ep.proprio(t))
            pred = decode(policy.predict_chunk(obs).tokens, policy.vocab_size)
            true = ep.action_chunk(t, policy.r)
            err.append(np.abs(pred - true).mean(0))
            zero.append(np.abs(true).mean(0))
            home.append(t == 0)
        if len(err) >= a.max_samples:
            break
    err, zero, home = np.array(err), np.array(zero), np.array(home)
    out = {"n": len(err), "n_home": int(home.sum())}
    for key, rows in (("policy", err), ("zero", zero)):
        out[key] = dict(zip(DIMS, rows.mean(0).round(4).tolist(), strict=True))
        out[f"{key}_home"] = dict(zip(DIMS, rows[home].mean(0).round(4).tolist(), strict=True))
    print(f"{len(err)} observations from {a.data} (text instructions), {home.sum()} at the home "
          f"pose (t = 0); mean |error| per dimension")  # fmt: skip
    print(f"{'':<14}" + "".join(f"{d:>8}" for d in DIMS))
    for key in ("policy", "zero", "policy_home", "zero_home"):
        print(f"{key:<14}" + "".join(f"{out[key][d]:>8.3f}" for d in DIMS))
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Can the network fit the home-pose decision at all? Fine-tune on the relabeled rows only.

    python bench/fit_home_pose.py --from runs/default/robot_goal --out runs/diag_home --steps 1500
    python bench/eval_open_loop.py --vlas runs/diag_home      # rows "home pose"

The relabeled samples (vlas_policy.train.relabel) are exactly the home-pose first chunks of
the demo scenes, so after this the home rows of the open-loop error measure how well the
model fits decisions it was trained on. Worse than predicting 0 there means the views as the
model sees them do not carry (or the tower cannot extract) where the named object is; better
means the closed-loop failure is one of steps and generalisation.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--from", dest="src", required=True, help="checkpoint to start from")
    ap.add_argument("--out", required=True)
    ap.add_argument("--relabel", type=Path, default=Path("data/relabel.npz"))
    ap.add_argument("--demos", type=Path, default=Path("data/demos"),
                    help="leave out the scenes stage III holds out of these demos")  # fmt: skip
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--freeze-vision", action="store_true", help="keep a grounded tower as is")
    ap.add_argument("--instruction-gate", action="store_true",
                    help="add the instruction gate (VisionConfig.instruction_gate) first")  # fmt: skip
    ap.add_argument("--pointer-weight", type=float, default=0.0,
                    help="add the target pointer (model/pointer.py) with this loss weight")  # fmt: skip
    ap.add_argument("--pointer-labels", type=Path, default=Path("data/grounding.npz"))
    a = ap.parse_args(argv)

    from vlas_policy.model.checkpoint import load_checkpoint
    from vlas_policy.train.batches import robot_batch
    from vlas_policy.train.loop import TrainConfig, train
    from vlas_policy.train.relabel import load_table
    from vlas_policy.train.run import held_out_episodes, trainable_params

    model, proc = load_checkpoint(a.src)
    if a.instruction_gate and not model.cfg.vision.instruction_gate:
        model.vision.add_instruction_gate(model.cfg.llm.hidden_size)
    labels = None
    if a.pointer_weight:
        from vlas_policy.train.pointer_labels import home_label_maps

        model.enable_pointer(a.pointer_weight)
        labels = home_label_maps(a.pointer_labels)
    table = load_table(a.relabel, proc, held_out_episodes(a.demos), labels)
    cfg = TrainConfig(stage="robot", out_dir=a.out, steps=a.steps, lr=a.lr, threads=a.threads,
                      bf16=True, ckpt_every=500, eval_every=a.steps)  # fmt: skip

    def make(step):
        rng = np.random.default_rng([cfg.seed, step])
        return robot_batch(table, rng.integers(len(table), size=cfg.batch_size), proc, None, 0.0,
                           rng)  # fmt: skip

    params = trainable_params(model, "robot", a.freeze_vision)
    log = train(cfg, model, proc, params, make)
    print(f"{len(log)} steps, last loss {log[-1]['loss']:.3f}; checkpoint in {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

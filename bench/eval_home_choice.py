#!/usr/bin/env python3
"""Does the first move from home follow the named object? Scenes of the relabeled samples.

    python bench/eval_home_choice.py --vlas runs/default/robot_goal --scenes 8
    python bench/eval_home_choice.py --vlas <ckpt> --scenes 16 --held-out data/demos   # unseen

For each scene (vlas_policy.train.relabel: the home frames of a demo scene, every object as
the target of "lift the <object>"), the policy's first chunk is decoded once per object and
its summed xy move compared with the expert's: the cosine to the named object's move against
the cosine to the other objects' moves (equal: the words do not steer the first move), and
how much the predicted moves differ between the objects of one scene (0: not at all).

--position-probe also asks whether the vision tokens, as the LLM receives them, say where
they are: a ridge regression from each token to its (row, column) in the token grid, fitted
on the tokens of 80 % of the probed scenes' home images and scored (R^2, mean absolute error
in grid cells) on the rest.

With a target pointer (model/pointer.py) it also reports how often the pointer's most
attended token shows the named object (train/pointer_labels.py), and the attention mass there.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def cosine(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1) + 1e-9)


def position_probe(policy, d: dict, n: int) -> dict:
    """R^2 and mean |error| (grid cells) of a ridge regression token -> (row, column)."""
    import torch

    model, proc = policy.model, policy.proc
    with torch.no_grad():
        pixels = torch.stack([proc.pixels(d["static"][s], d["gripper"][s]) for s in range(n)])
        tokens = model._modal_tokens(pixels, None)[0].float().numpy()  # (n, T, width)
    side = model.cfg.vision.token_side
    cells = np.array([(i // side, i % side) for i in range(tokens.shape[1])], float)
    x = np.c_[tokens.reshape(-1, tokens.shape[-1]), np.ones(n * tokens.shape[1])]
    y = np.tile(cells, (n, 1))
    fit = np.arange(len(x)) < int(0.8 * n) * tokens.shape[1]  # whole scenes on either side
    w = np.linalg.solve(x[fit].T @ x[fit] + 1e-2 * np.eye(x.shape[1]), x[fit].T @ y[fit])
    err = x[~fit] @ w - y[~fit]
    r2 = 1 - (err**2).sum(0) / ((y[~fit] - y[~fit].mean(0)) ** 2).sum(0)
    return {"tokens": int(tokens.shape[1]), "r2_row_col": r2.round(3).tolist(),
            "mae_row_col": np.abs(err).mean(0).round(3).tolist()}  # fmt: skip


def pointer_hit(policy, obs, target: np.ndarray) -> tuple[bool, float]:
    """Does the pointer's most attended token show the target, and how much mass is on it."""
    attn = policy.pointer_readout(obs)[0]
    return bool(target[attn.argmax()] > 0), float(attn[target > 0].sum())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vlas", required=True, help="VLAS checkpoint directory")
    ap.add_argument("--relabel", type=Path, default=Path("data/relabel.npz"))
    ap.add_argument("--first-scene", type=int, default=0)
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--held-out", type=Path, default=None, metavar="DEMOS",
                    help="only scenes of the episodes stage III held out of DEMOS")  # fmt: skip
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--position-probe", type=int, default=0, metavar="N",
                    help="also probe token positions on the first N scenes")  # fmt: skip
    ap.add_argument("--pointer-labels", type=Path, default=Path("data/grounding.npz"))
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)

    import torch
    from vlas_policy.action_tokens import decode
    from vlas_policy.policy import Observation, VLASPolicy

    torch.set_num_threads(a.threads)
    policy = VLASPolicy.from_checkpoint(a.vlas)
    with np.load(a.relabel) as f:
        d = {k: f[k] for k in f.files}
    own, other, spread, truth_spread, hits, mass = [], [], [], [], [], []
    labels = None
    if policy.model.pointer is not None:
        from vlas_policy.train.pointer_labels import home_label_maps, pointer_target

        labels = home_label_maps(a.pointer_labels)
    scenes = np.arange(len(d["episode"]))[a.first_scene :]
    if a.held_out:
        from vlas_policy.train.run import held_out_episodes

        scenes = scenes[np.isin(d["episode"][scenes], sorted(held_out_episodes(a.held_out)))]
    for s in scenes[: a.scenes]:
        rows = [i for i in np.flatnonzero(d["scene"] == s) if not str(d["knowledge"][i])]
        obs = Observation(d["static"][s], d["gripper"][s], d["proprio"][s])
        pred, true = [], []
        for i in rows:
            policy.set_instruction(text=str(d["instruction"][i]), knowledge="")
            pred.append(decode(policy.predict_chunk(obs).tokens, policy.vocab_size)[:, :2].sum(0))
            if labels is not None:
                lab = labels[int(d["episode"][s])]
                hit, m = pointer_hit(policy, obs, pointer_target(lab, str(d["target"][i]),
                                                                 policy.model.cfg.vision))  # fmt: skip
                hits.append(hit)
                mass.append(m)
            true.append(d["chunk"][i][:, :2].sum(0))
        pred, true = np.array(pred), np.array(true)
        own += cosine(pred, true).tolist()
        other += [float(cosine(pred[k], true[j])) for k in range(len(rows))
                  for j in range(len(rows)) if j != k]  # fmt: skip
        spread.append(float(pred.std(0).mean()))
        truth_spread.append(float(true.std(0).mean()))
    out = {"checkpoint": a.vlas, "scenes": len(spread), "moves": len(own),
           "cos_named": float(np.mean(own)), "cos_others": float(np.mean(other)),
           "spread_policy": float(np.mean(spread)), "spread_expert": float(np.mean(truth_spread))}  # fmt: skip
    print(f"{a.vlas}: {out['moves']} first moves in {out['scenes']} scenes; cosine to the named "
          f"object's move {out['cos_named']:.3f}, to the other objects' {out['cos_others']:.3f}; "
          f"spread between objects: policy {out['spread_policy']:.3f}, expert "
          f"{out['spread_expert']:.3f} (normalized units, summed over the chunk)")  # fmt: skip
    if hits:
        out.update(pointer_hit_rate=float(np.mean(hits)), pointer_mass=float(np.mean(mass)))
        print(f"pointer: most attended token shows the named object in {np.mean(hits):.1%} "
              f"of the moves; attention on it {np.mean(mass):.3f}")  # fmt: skip
    if a.position_probe:
        out["position_probe"] = position_probe(policy, d, a.position_probe)
        print(f"position probe: {out['position_probe']}")
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

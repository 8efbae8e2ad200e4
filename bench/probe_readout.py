#!/usr/bin/env python3
"""Does the hidden state at "action:" carry the first move? A ridge probe per LLM layer.

    python bench/probe_readout.py --vlas runs/diag_home_pointer --rows 2000

On the relabeled home samples (train/relabel.py: text "lift the <object>" rows), the hidden
state at the last prompt position ("action:", from which the first action token is read) of
each layer is regressed (ridge, 80 % of the rows to fit, 20 % to score) onto the expert's
summed xy move of the first chunk. With a target pointer (model/pointer.py) the same is done
from the pointer's expected (row, column) (quadratic features): how much of the move the
pointer's answer holds, against how much of it reaches the action position.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def ridge_r2(x: np.ndarray, y: np.ndarray, lam: float = 1.0) -> np.ndarray:
    x = np.c_[x, np.ones(len(x))]
    fit = np.arange(len(x)) < int(0.8 * len(x))
    w = np.linalg.solve(x[fit].T @ x[fit] + lam * np.eye(x.shape[1]), x[fit].T @ y[fit])
    err = x[~fit] @ w - y[~fit]
    return 1 - err.var(0) / y[~fit].var(0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vlas", required=True)
    ap.add_argument("--relabel", type=Path, default=Path("data/relabel.npz"))
    ap.add_argument("--pointer-labels", type=Path, default=Path("data/grounding.npz"))
    ap.add_argument("--rows", type=int, default=2000, help="text rows of the first scenes")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)

    import torch
    from vlas_policy.model.checkpoint import load_checkpoint
    from vlas_policy.train.batches import robot_batch
    from vlas_policy.train.pointer_labels import home_label_maps
    from vlas_policy.train.relabel import load_table

    torch.set_num_threads(a.threads)
    model, proc = load_checkpoint(a.vlas)
    model.eval()
    labels = home_label_maps(a.pointer_labels) if model.pointer is not None else None
    table = load_table(a.relabel, proc, labels=labels)
    rows = np.flatnonzero(np.array([not k for k in table.knowledge]))[: a.rows]
    layers, where = [], []
    with torch.no_grad():
        for k in range(0, len(rows), 32):
            b = robot_batch(table, rows[k : k + 32], proc, None, 0.0, np.random.default_rng(0))
            img, prop, _ = model._modal_tokens(b.pixels, b.proprio)
            ptr, log_attn, _ = model._pointer_tokens(b.prompts, img, b.proprio)
            states = model.last_states(b.prompts, img, prop, ptr, all_layers=True)
            layers.append([h.numpy() for h in states])
            if log_attn is not None:
                where.append((log_attn.exp() @ model.pointer.coords).numpy())
    move = table.chunks[rows][:, :, :2].sum(1)
    for layer in range(len(layers[0])):
        r2 = ridge_r2(np.concatenate([h[layer] for h in layers]), move)
        print(f"layer {layer}: R^2 of the first move's dx/dy from the hidden at 'action:' "
              f"{r2[0]:.3f} / {r2[1]:.3f}")  # fmt: skip
    if where:
        w = np.concatenate(where)
        r2 = ridge_r2(np.c_[w, w**2, w[:, :1] * w[:, 1:]], move, lam=1e-6)
        print(f"pointer's expected (row, column): R^2 {r2[0]:.3f} / {r2[1]:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Targets of the target pointer (model/pointer.py): where the object to act on is, per token.

The sim's label maps of each demo scene's home frame (data/grounding.npz, train/grounding.py)
say which pixels show which object. The static camera does not move, and the objects stay
put until the gripper first closes (or opens) on them, so for every step of a first-stage
demonstration up to that gripper event, and for the relabeled home samples, the pointer's
target is the share of the target object's static-view pixels in each vision token
(the gripper half is left out: it moves with the arm). Rows the labels do not cover (later
steps, second stages, an object hidden at home) are zeros: the pointer loss skips them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vlas_policy.model.config import VisionConfig


def home_label_maps(path: Path) -> dict[int, np.ndarray]:
    """Demo episode id -> (H, W) PIXEL_CLASSES map of its static view at the home pose (the
    first frame grounding.build wrote for the episode)."""
    with np.load(path) as f:
        episode = f["episode"]
        _, first = np.unique(episode, return_index=True)
        labels = f["static_labels"][first]
    return {int(episode[i]): lab for i, lab in zip(first, labels, strict=True)}


def pointer_target(static_labels: np.ndarray, obj: str, vcfg: VisionConfig) -> np.ndarray:
    """(n_tokens,) float32: the share of `obj`'s static-view pixels in each vision token
    (summing to 1), or zeros when the object shows no pixel."""
    from sim_bridge.scene import PIXEL_CLASSES

    from vlas_policy.train.grounding import patch_targets

    lab = np.asarray(static_labels)[None]
    shares = patch_targets(lab, np.zeros_like(lab), vcfg.image_size, vcfg.patch_size,
                           len(PIXEL_CLASSES))[0, :, PIXEL_CLASSES.index(obj)]  # fmt: skip
    side, k = vcfg.token_side, vcfg.token_pool
    pooled = shares.reshape(side, k, side, k).sum((1, 3)).reshape(-1)
    total = pooled.sum()
    return (pooled / total if total > 0 else pooled).astype(np.float32)


def episode_targets(ep, maps: dict[int, np.ndarray], vcfg: VisionConfig) -> np.ndarray:
    """(n_steps, n_tokens) pointer targets of a demo episode: its first stage's object up
    to the first gripper event, zeros after it and for episodes without a home label map."""
    from sim_bridge.tasks import Task

    from vlas_policy.train.batches import gripper_events

    out = np.zeros((ep.n_steps, vcfg.n_tokens), np.float32)
    labels = maps.get(int(ep.meta.get("episode", -1)))
    if labels is None or ep.meta.get("stage", 0) != 0:
        return out
    obj = Task.from_dict(ep.meta["task"]).stages[0].obj
    events = gripper_events(np.asarray(ep.actions)[:, 6])
    until = int(events[0]) if len(events) else ep.n_steps
    out[:until] = pointer_target(labels, obj, vcfg)
    return out


def calibrate_place(model, table) -> tuple[float, int]:
    """Fit the new place head's polynomial (model/pointer.py TargetPlace.calibrate) to the
    table's rows with a pointer label and a grasp place (StepTable.place): the labels'
    expected cell against the place. Returns the fit's mean error (m) and the rows used."""
    import torch

    rows = np.flatnonzero((table.pointer.sum(1) > 0) & np.isfinite(table.place).all(1))
    where = torch.from_numpy(table.pointer[rows]) @ model.pointer.coords.cpu()
    err = model.pointer.place.calibrate(where, torch.from_numpy(table.place[rows]))
    model.pointer.place.to(model.device)
    return err, len(rows)

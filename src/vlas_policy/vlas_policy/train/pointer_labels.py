"""Targets of the target pointer (model/pointer.py): where the object to act on is, per token.

The sim's label maps of each demo scene's home frame (data/grounding.npz, train/grounding.py)
say which pixels show which object. The static camera does not move, and the objects stay
put until the gripper first closes (or opens) on them, so for every step of a first-stage
demonstration up to that gripper event, and for the relabeled home samples, the pointer's
target is the share of the target object's static-view pixels in each vision token
(the gripper half is left out: it moves with the arm). Rows the labels do not cover (later
steps, second stages, an object hidden at home) are zeros: the pointer loss skips them.

With the held pointer (VLASConfig.held_pointer) the steps that hold the object (jaws closed
after the grasp, up to the release) are labeled too: their target is where the static camera
sees the TCP at the release (a lift: at the episode's end), as bilinear shares of the four
tokens around that point (`point_target`), and their place (batches.pointer_places) that
TCP; a region of the table has no pixels of its own, a point has.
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


def token_classes(static_labels: np.ndarray, vcfg: VisionConfig) -> np.ndarray:
    """(n_tokens, len(PIXEL_CLASSES)) float32: how much of each pixel class each vision token
    shows of the static view's (H, W) label map (its patches' shares, summed; the gripper
    view's tokens show none of the static view's)."""
    from sim_bridge.scene import PIXEL_CLASSES

    from vlas_policy.train.grounding import patch_targets

    lab = np.asarray(static_labels)[None]
    shares = patch_targets(lab, np.zeros_like(lab), vcfg.image_size, vcfg.patch_size,
                           len(PIXEL_CLASSES))[0]  # fmt: skip
    side, k = vcfg.token_side, vcfg.token_pool
    return shares.reshape(side, k, side, k, -1).sum((1, 3)).reshape(side * side, -1)


def pointer_target(static_labels: np.ndarray, obj: str, vcfg: VisionConfig) -> np.ndarray:
    """(n_tokens,) float32: the share of `obj`'s static-view pixels in each vision token
    (summing to 1), or zeros when the object shows no pixel."""
    from sim_bridge.scene import PIXEL_CLASSES

    pooled = token_classes(static_labels, vcfg)[:, PIXEL_CLASSES.index(obj)]
    total = pooled.sum()
    return (pooled / total if total > 0 else pooled).astype(np.float32)


def point_target(uv: np.ndarray, vcfg: VisionConfig) -> np.ndarray:
    """(n_tokens,) float32: a point the static camera sees at (u, v) (world.static_view_uv)
    as bilinear shares of the four static-view tokens around it, so that their expected cell
    is the point (held within the static half's token centres)."""
    side, rows = vcfg.token_side, vcfg.token_side // 2  # the static view: the top token rows
    r = float(np.clip(uv[1] * rows - 0.5, 0, rows - 1))
    c = float(np.clip(uv[0] * side - 0.5, 0, side - 1))
    r0, c0 = int(r), int(c)
    r1, c1 = min(r0 + 1, rows - 1), min(c0 + 1, side - 1)
    fr, fc = r - r0, c - c0
    out = np.zeros((side, side), np.float32)
    for i, wr in ((r0, 1 - fr), (r1, fr)):
        for j, wc in ((c0, 1 - fc), (c1, fc)):
            out[i, j] += wr * wc
    return out.reshape(-1)


def release_target(xyz: np.ndarray, image_hw: tuple[int, int], vcfg: VisionConfig) -> np.ndarray:
    """(n_tokens,) float32: the held pointer's target for a release point (m, base frame),
    `point_target` of where a static view of (height, width) `image_hw` sees it."""
    from sim_bridge.world import static_view_uv

    h, w = image_hw
    return point_target(static_view_uv(np.asarray(xyz)[None], w / h)[0], vcfg)


def holding(proprio: np.ndarray, cfg) -> np.ndarray:
    """(N,) bool: the (N, P) raw proprio rows the held pointer reads: the jaws closed (at or
    below RobotDescription.jaws_open_above) and, with cfg.held_with_object, stopped by an
    object (above jaws_empty_below), as the model's TargetPointer.held reads them."""
    from vlas_description.robots import load_robot

    robot = load_robot(cfg.robot)
    opening = np.asarray(proprio)[:, cfg.proprio_joints.index(robot.gripper_joint)]
    held = opening <= robot.jaws_open_above
    return held & (opening > robot.jaws_empty_below) if cfg.held_with_object else held


def episode_targets(ep, maps: dict[int, np.ndarray], cfg) -> np.ndarray:
    """(n_steps, n_tokens) pointer targets of a demo episode (`cfg` its VLASConfig): its
    first stage's object up to the first gripper event, zeros after it and for episodes
    without a home label map; with the held pointer also the held steps (module doc)."""
    from sim_bridge.tasks import Task

    from vlas_policy.train.batches import held_span, pointer_places

    vcfg = cfg.vision
    out = np.zeros((ep.n_steps, vcfg.n_tokens), np.float32)
    grip = np.asarray(ep.actions)[:, 6]
    span = held_span(grip)
    labels = maps.get(int(ep.meta.get("episode", -1)))
    if labels is not None and ep.meta.get("stage", 0) == 0:
        obj = Task.from_dict(ep.meta["task"]).stages[0].obj
        out[: span[0] if span else ep.n_steps] = pointer_target(labels, obj, vcfg)
    if cfg.held_pointer and span is not None:
        first, end = span
        proprio = np.stack([ep.proprio(t) for t in range(ep.n_steps)])
        j = len(cfg.proprio_joints)
        dest = pointer_places(proprio[:, j : j + 3], grip, held=True)[first]
        target = release_target(dest, np.asarray(ep.static_rgb).shape[1:3], vcfg)
        steps = first + np.flatnonzero(holding(proprio[first:end], cfg))
        out[steps] = target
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

"""Vision grounding: teach the tower what every patch shows before it learns to act.

    python -m vlas_policy.train.grounding build --data data/demos --out data/grounding.npz
    python -m vlas_policy.train.grounding train --from runs/default/robot \\
        --data data/grounding.npz --out runs/default/grounded --token-pool 1 --steps 1500
    python -m vlas_policy.train.grounding train --probe ...   # the head only: what the tower
                                                              # as loaded already encodes

The paper's tower is CLIP, pretrained on web images; none can be had here, and a tower
trained from scratch through the action loss alone did not learn where a named object is
(src/vlas_policy/EXPERIMENTS.md). The sim knows what each pixel shows (World.render_segmented), so
the tower is first trained to say, for every patch of the stacked image, which
PIXEL_CLASSES cover it (soft labels: the share of the patch's pixels), with the tower's class
head (VisionConfig.pixel_classes: it also gives the vision tokens the classes' word
embeddings), on the demo scenes' home frames and on frames on the way to random objects
(stepped kinematically). The frames come from the demo scenes only; the scenes of a fixed
share of the episodes are held out for the patch accuracy. The checkpoint written is the
whole VLAS model with the grounded tower (and the chosen `token_pool`): the start of stage III.
"""

from __future__ import annotations

import argparse
import sys
from itertools import islice
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from vlas_policy.model.vision import normalize_image, stacked_image


def build_frames(episodes, robot: str, previews: int, max_steps: int, seed: int = 0,
                 progress: bool = True) -> dict:  # fmt: skip
    """Per rebuilt demo scene its home frame plus `previews` frames 1..max_steps expert steps
    towards random objects: both views, their PIXEL_CLASSES label maps, the episode id."""
    from vlas_policy.train.relabel import expert_chunk, rebuilt_scenes

    rng = np.random.default_rng([seed, 47])
    out: dict[str, list] = {k: [] for k in ("static", "gripper", "static_labels",
                                            "gripper_labels", "episode")}  # fmt: skip
    skipped = [0]

    def grab(cell, episode):
        for cam in ("static", "gripper"):
            rgb, bodies = cell.world.render_segmented(cam)
            out[cam].append(rgb)
            out[f"{cam}_labels"].append(cell.scene.label_map(bodies))
        out["episode"].append(episode)

    for ep, cell in tqdm(rebuilt_scenes(episodes, robot, skipped), desc="grounding frames",
                         disable=not progress):  # fmt: skip
        episode = int(ep.meta["episode"])
        grab(cell, episode)
        names = cell.scene.object_names()
        for _ in range(previews):
            expert_chunk(cell, str(rng.choice(names)), int(rng.integers(1, max_steps + 1)))
            grab(cell, episode)
    if not out["episode"]:
        raise ValueError(
            f"no demo scene could be rebuilt ({skipped[0]} differed from their frames)"
        )
    if progress:
        print(f"grounding: {len(out['episode'])} frames; {skipped[0]} scenes skipped")
    return {k: np.stack(v) for k, v in out.items()}


def patch_targets(static_labels, gripper_labels, image_size: int, patch: int,
                  n_classes: int) -> np.ndarray:  # fmt: skip
    """(B, H, W) label maps of both views -> (B, P, C) float32: per patch of the stacked image
    (row-major, as the tower's tokens) the share of its pixels of each class. The label maps
    are resized (nearest) to the halves that `stacked_image` makes of the views."""
    half = image_size // 2

    def resize(lab):
        h, w = lab.shape[1:]
        rows = (np.arange(half) + 0.5) * h / half
        cols = (np.arange(image_size) + 0.5) * w / image_size
        return lab[:, rows.astype(int)][:, :, cols.astype(int)]

    lab = np.concatenate([resize(np.asarray(static_labels)), resize(np.asarray(gripper_labels))],
                         axis=1)  # fmt: skip
    b, side = len(lab), image_size // patch
    cells = (
        lab.reshape(b, side, patch, side, patch).transpose(0, 1, 3, 2, 4).reshape(b, side**2, -1)
    )
    counts = np.zeros((b, side**2, n_classes), np.float32)
    for c in range(n_classes):
        counts[:, :, c] = (cells == c).sum(-1)
    return counts / cells.shape[-1]


def soft_cross_entropy(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return -(target * F.log_softmax(logits.float(), dim=-1)).sum(-1).mean()


def object_patch_accuracy(logits: torch.Tensor, target: torch.Tensor) -> tuple[int, int]:
    """(correct, total) over patches whose largest class is an object (PIXEL_CLASSES: other,
    tray, then the objects)."""
    dominant = target.argmax(-1)
    mask = dominant >= 2
    return int((logits.argmax(-1)[mask] == dominant[mask]).sum()), int(mask.sum())


def train_grounding(args) -> dict:
    from sim_bridge.scene import PIXEL_CLASSES

    from vlas_policy.model.checkpoint import load_checkpoint
    from vlas_policy.train.loop import run_dir, train_head
    from vlas_policy.train.run import split

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    model, proc = load_checkpoint(args.src)
    vcfg = model.cfg.vision
    if args.token_pool is not None:
        vcfg.token_pool = args.token_pool
        vcfg.__post_init__()
    with np.load(args.data) as f:
        d = {k: f[k] for k in f.files}
    _, held_eps = split(sorted(set(d["episode"].tolist())), args.seed)
    held = np.isin(d["episode"], held_eps)
    images = np.stack([stacked_image(a, b, vcfg.image_size)
                       for a, b in zip(d["static"], d["gripper"], strict=True)])  # fmt: skip
    n_cls = len(PIXEL_CLASSES)  # label maps index these; class 0 is the background

    def batch(idx):
        pixels = torch.stack([normalize_image(images[i]) for i in idx])
        target = patch_targets(d["static_labels"][idx], d["gripper_labels"][idx],
                               vcfg.image_size, vcfg.patch_size, n_cls)  # fmt: skip
        return pixels, torch.from_numpy(target)

    if vcfg.pixel_classes is None:
        model.set_pixel_classes(list(PIXEL_CLASSES), proc.tok)
    elif vcfg.pixel_classes != list(PIXEL_CLASSES):
        raise ValueError(f"{args.src} is grounded on other classes: {vcfg.pixel_classes}")
    tower = model.vision  # the resume state holds it whole; only these parameters train
    trained = [*tower.class_head.parameters()]
    if not args.probe:  # --probe: the head alone, how much the tower already encodes
        trained += tower.encoder.parameters()
    tower.encoder.requires_grad_(not args.probe)

    def logits_of(pixels):
        return tower.class_head(tower.patch_states(pixels))

    opt = torch.optim.AdamW(trained, lr=args.lr, weight_decay=0.0)
    out = run_dir(args, "grounding_config.json")
    train_idx, held_idx = np.flatnonzero(~held), np.flatnonzero(held)

    @torch.no_grad()
    def evaluate():
        tower.eval()
        loss, ok, tot = 0.0, 0, 0
        chunks = [
            held_idx[i : i + args.batch_size] for i in range(0, len(held_idx), args.batch_size)
        ]
        for idx in chunks:
            pixels, target = batch(idx)
            logits = logits_of(pixels)
            loss += float(soft_cross_entropy(logits, target)) * len(idx)
            c, t = object_patch_accuracy(logits, target)
            ok, tot = ok + c, tot + t
        tower.train()
        return {"val_loss": loss / max(1, len(held_idx)), "val_object_acc": ok / max(1, tot)}

    def step_loss(step):
        rng = np.random.default_rng([args.seed, step])
        pixels, target = batch(np.sort(rng.choice(train_idx, args.batch_size)))
        logits = logits_of(pixels)
        c, t = object_patch_accuracy(logits.detach(), target)
        return soft_cross_entropy(logits, target), {"object_acc": c / max(1, t)}

    sizes = {"train_frames": int(len(train_idx)), "held_frames": int(len(held_idx))}
    return train_head(out, model, proc, tower, trained, opt, args.steps, args.lr, step_loss,
                      evaluate, args.eval_every, args.ckpt_every, ("grounding_loss.png", "vision grounding"), sizes)  # fmt: skip


def main(argv=None) -> int:
    from vlas_policy.train.loop import head_arguments

    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = ap.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="render labeled frames of the demo scenes")
    b.add_argument("--data", type=Path, required=True, help="a demos directory")
    b.add_argument("--out", type=Path, required=True)
    b.add_argument("--robot", default="ur5")
    b.add_argument("--previews", type=int, default=3, help="frames on the way per scene")
    b.add_argument("--max-steps", type=int, default=15, help="expert steps of a preview, at most")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--limit", type=int, default=None, help="first N records only")
    t = sub.add_parser("train", help="train the VLAS checkpoint's tower on the frames")
    t.add_argument("--from", dest="src", required=True, help="VLAS checkpoint to start from")
    t.add_argument("--data", type=Path, required=True)
    t.add_argument("--out", required=True)
    t.add_argument("--token-pool", type=int, default=None, help="set the checkpoint's token_pool")
    t.add_argument("--probe", action="store_true",
                   help="train the linear head only: a probe of the tower as loaded")  # fmt: skip
    head_arguments(t, steps=1500, batch_size=32, lr=5e-4)
    a = ap.parse_args(argv)
    if a.cmd == "build":
        from vlas_policy.data.loader import DemoDataset
        from vlas_policy.train.relabel import save

        episodes = islice(iter(DemoDataset(a.data, successful_only=True)), a.limit)
        save(build_frames(episodes, a.robot, a.previews, a.max_steps, a.seed), a.out)
        print(f"-> {a.out}")
    else:
        train_grounding(a)
    return 0


if __name__ == "__main__":
    sys.exit(main())

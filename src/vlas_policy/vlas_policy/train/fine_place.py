"""Train the fine place (model/fine_place.py) of a VLAS checkpoint on labeled sim frames.

    python -m vlas_policy.train.fine_place build --out data/fine_place.npz --scenes 4000
    python -m vlas_policy.train.fine_place train --from src/vlas_policy/checkpoints/default \\
        --data data/fine_place.npz --out runs/fine_place --steps 3000
    python -m vlas_policy.train.fine_place height --from runs/fine_place \
        --data data/fine_place.npz --out runs/grasp_height

`build` renders scenes the generator could draw (training seeds, every family's scene
sampling): per scene its home frame and frames on the way to random objects (the expert's
first 1 to `--max-steps` steps of lifting one, stepped kinematically: the objects stay
put), each as the stacked image at the model's resolution with the static view's label map,
and every object's x, y and the tray's (the drop spot's targets, train/drop_spot.py).
`train` keeps the whole model frozen and trains only the head: given the pointer's attention
on an object (its true share per token, blurred with noise as the trained pointer's is) and
the content the tower's tokens give under it, the heatmap over the static half is matched to
the object's pixels (cross-entropy) and the x, y read from it to the object's (smooth L1 in
cm: where the arm hides part of the object, the centroid of what shows is not its centre).
The cubic map from pixel to table is fitted first, by least squares on the objects' pixel
centroids in the home frames (where the arm hides none), and kept. The scenes of a fixed
share of the frames are held out for the x, y error, which is printed beside the error of
the same map read from the token shares alone (what the place head's resolution allows).
`height` adds the grasp height (FinePlace.add_height) to a checkpoint with a fine place: a
ridge fit of the expert's grasp height of each object view on the content pointed at it,
scored on the held-out scenes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from vlas_policy.model.fine_place import FINE_PLACE_CONFIG, FINE_PLACE_LOSS
from vlas_policy.model.vision import normalize_image, stacked_image

HELD_SHARE = 0.05  # of the scenes: their frames score the head
MIN_PIXELS = 2  # of the static view: an object showing fewer is no sample
XY_UNIT_M = 0.01  # the x, y loss is smooth L1 in centimetres
GRASP_HEIGHT_RECORD = "grasp_height.json"  # the height fit's record, beside the checkpoint


def build_frames(scenes: int, robot: str, previews: int, max_steps: int, size: int,
                 seed: int = 0, progress: bool = True) -> dict:  # fmt: skip
    """`scenes` scenes' home frames plus `previews` frames each towards random objects:
    stacked images (N, size, size, 3), static label maps (N, H, W), scene index (N,) and per
    scene every PIXEL_CLASSES object's x, y (S, C, 2; NaN: not in the scene) and the height
    the scripted expert grasps it at (S, C; its centre plus expert.GRASP_OFFSET), and the
    tray's x, y (S, 2)."""
    from sim_bridge.cell import SimCell
    from sim_bridge.expert import GRASP_OFFSET
    from sim_bridge.scene import PIXEL_CLASSES
    from sim_bridge.tasks import FAMILIES, TaskSamplingError

    from vlas_policy.data.record import quiet_native_output
    from vlas_policy.train.dagger import TRAIN_SEED_RANGE
    from vlas_policy.train.relabel import expert_chunk

    rng = np.random.default_rng([seed, 53])
    out: dict[str, list] = {k: [] for k in ("image", "labels", "scene", "xy", "grasp_z", "tray_xy")}
    with quiet_native_output():
        cell = SimCell(robot, camera_size=(size, size))
    try:

        def grab():
            obs = cell.observe(images=True)
            _, bodies = cell.world.render_segmented("static")
            out["image"].append(stacked_image(obs.static_rgb, obs.gripper_rgb, size))
            out["labels"].append(cell.scene.label_map(bodies))
            out["scene"].append(len(out["xy"]))

        for _ in tqdm(range(scenes), desc="fine place frames", disable=not progress):
            try:
                cell.reset(
                    seed=int(rng.integers(TRAIN_SEED_RANGE)), family=str(rng.choice(FAMILIES))
                )
            except TaskSamplingError:
                continue
            names = cell.scene.object_names()
            xy = np.full((len(PIXEL_CLASSES), 2), np.nan, np.float32)
            grasp_z = np.full(len(PIXEL_CLASSES), np.nan, np.float32)
            for n in names:
                pos = cell.scene.pose(n).pos
                xy[PIXEL_CLASSES.index(n)] = pos[:2]
                grasp_z[PIXEL_CLASSES.index(n)] = pos[2] + GRASP_OFFSET[cell.scene.objects[n].kind]
            grab()
            for _ in range(previews):
                expert_chunk(cell, str(rng.choice(names)), int(rng.integers(1, max_steps + 1)))
                grab()
            out["xy"].append(xy)
            out["grasp_z"].append(grasp_z)
            out["tray_xy"].append(cell.scene.tray_xy.astype(np.float32))
    finally:
        cell.close()
    return {k: np.stack(v) for k, v in out.items()}


def static_masks(labels: np.ndarray, half: int, width: int) -> np.ndarray:
    """(N, H, W) label maps -> (N, C, half, width) float32: each class's share of the pixels
    of every pixel of the static half of the stacked image (area resize)."""
    from sim_bridge.scene import PIXEL_CLASSES

    n, h, w = labels.shape
    if h % half or w % width:
        raise ValueError(f"label maps {h}x{w} do not tile the {half}x{width} static half")
    onehot = (
        labels[:, None] == np.arange(len(PIXEL_CLASSES), dtype=labels.dtype)[None, :, None, None]
    )
    a, b = h // half, w // width
    return onehot.reshape(n, len(PIXEL_CLASSES), half, a, width, b).mean((3, 5), dtype=np.float32)


def token_shares(mask: torch.Tensor, side: int, n_tokens: int) -> torch.Tensor:
    """(B, half, width) masks -> (B, n_tokens) the share of each static token (0 elsewhere)."""
    b, half, width = mask.shape
    px = width // side
    cells = mask.reshape(b, half // px, px, side, px).sum((2, 4)).reshape(b, -1)
    out = torch.zeros(b, n_tokens)
    out[:, : cells.shape[1]] = cells / cells.sum(1, keepdim=True).clamp_min(1e-9)
    return out


def centroids(mask: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
    """(B, half, width) masks -> (B, 2) their pixel centroid in the head's [-1, 1] units."""
    w = mask.flatten(1)
    return (w / w.sum(1, keepdim=True)) @ coords


def jaws_reading(cfg, stats) -> tuple[int, float, float]:
    """The gripper's index in the proprio and the normalized values above which the jaws are
    open (RobotDescription.jaws_open_above) and at or below which closed jaws hold nothing
    (jaws_empty_below)."""
    from vlas_description.robots import load_robot

    robot = load_robot(cfg.robot)
    name = robot.gripper_joint
    if name not in cfg.proprio_joints or (
        cfg.proprio_keep is not None and name not in cfg.proprio_keep
    ):
        raise SystemExit(f"the network does not see the gripper ({name}) in its proprio")
    at = cfg.proprio_joints.index(name)
    mean, std = stats.proprio_mean[at], stats.proprio_std[at]
    return at, (robot.jaws_open_above - mean) / std, (robot.jaws_empty_below - mean) / std


def train_fine_place(args) -> dict:
    from vlas_policy.model.checkpoint import load_checkpoint
    from vlas_policy.model.pointer import poly
    from vlas_policy.train.loop import run_dir, train_head

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    model, proc = load_checkpoint(args.src)
    if model.pointer is None or model.pointer.place is None:
        raise SystemExit(f"{args.src} has no place head to refine (place_weight)")
    fresh = model.enable_fine_place(*jaws_reading(model.cfg, proc.stats)[:2])
    fine, vcfg = model.pointer.fine, model.cfg.vision
    size = vcfg.image_size
    with np.load(args.data) as f:
        d = {k: f[k] for k in f.files}
    if d["image"].shape[1] != size:
        raise SystemExit(f"{args.data}: frames of {d['image'].shape[1]} px, the model takes {size}")
    frame, cls, scene, is_held = object_views(d, args.seed)
    xy = torch.from_numpy(d["xy"][scene, cls])
    if fresh:
        err, n = fit_pixel_map(fine, d, frame, cls, ~is_held, vcfg)
        print(f"pixel-to-table map fitted on {n} home-frame objects: mean error {err:.4f} m")

    model.requires_grad_(False)
    fine.requires_grad_(True)
    fine.calib.requires_grad_(False)  # the map stays the least-squares fit
    trained = [p for p in fine.parameters() if p.requires_grad]

    def batch(idx, rng):
        return pointed_views(model, d, frame, cls, idx, rng, args.attn_noise)

    opt = torch.optim.AdamW(trained, lr=args.lr, weight_decay=0.0)
    out = run_dir(args, FINE_PLACE_CONFIG)
    train_idx, held_idx = np.flatnonzero(~is_held), np.flatnonzero(is_held)

    @torch.no_grad()
    def evaluate():
        if not len(held_idx):
            return {}
        fine.eval()
        rng = np.random.default_rng([args.seed, 9])
        errs, coarse, loss = [], [], 0.0
        for i in range(0, len(held_idx), 256):
            idx = held_idx[i : i + 256]
            pixels, attn, content, target, shares = batch(idx, rng)
            got, log_heat = fine(pixels, attn, content)
            xy_loss = F.smooth_l1_loss((got - xy[idx]) / XY_UNIT_M, torch.zeros_like(got),
                                       reduction="none").mean(1)  # fmt: skip
            loss += float((-(target * log_heat).sum(1) + args.xy_weight * xy_loss).sum())
            errs.append((got - xy[idx]).norm(dim=1))
            where = shares @ model.pointer.coords  # the expected token cell, as the place head
            coarse.append((fine.calib(poly(tokens_to_pixels(where, vcfg))) - xy[idx]).norm(dim=1))
        fine.train()
        errs, coarse = torch.cat(errs), torch.cat(coarse)
        return {"val_loss": loss / max(1, len(held_idx)), "val_xy_err": float(errs.mean()),
                "val_xy_err_median": float(errs.median()),
                "val_within_2cm": float((errs < 0.02).float().mean()),
                "val_token_xy_err": float(coarse.mean())}  # fmt: skip

    def step_loss(step):
        rng = np.random.default_rng([args.seed, step])
        idx = rng.choice(train_idx, args.batch_size)
        pixels, attn, content, target, _ = batch(idx, rng)
        got, log_heat = fine(pixels, attn, content)
        heat_loss = -(target * log_heat).sum(1).mean()
        xy_loss = F.smooth_l1_loss((got - xy[idx]) / XY_UNIT_M, torch.zeros_like(got))
        more = {"heat_loss": float(heat_loss.detach()), "xy_loss": float(xy_loss.detach())}
        return heat_loss + args.xy_weight * xy_loss, more

    sizes = {"train_samples": int(len(train_idx)), "held_samples": int(len(held_idx))}
    return train_head(out, model, proc, fine, trained, opt, args.steps, args.lr, step_loss,
                      evaluate, args.eval_every, args.ckpt_every, (FINE_PLACE_LOSS, "fine place"), sizes)  # fmt: skip


def fit_pixel_map(fine, d: dict, frame, cls, use, vcfg) -> tuple[float, int]:
    """Fit `fine`'s pixel-to-table map (FinePlace.calibrate) to the pixel centroids and x, y of
    the object views of `object_views` in home frames (where the arm hides none) that (V,) bool
    `use` keeps; returns its mean error (m) and how many views it was fitted on."""
    home = np.r_[True, d["scene"][1:] != d["scene"][:-1]][frame]  # the first frame of a scene
    fit = np.flatnonzero(home & use)
    where = torch.cat([centroids(view_masks(d, frame, cls, fit[i : i + 512], vcfg), fine.coords)
                       for i in range(0, len(fit), 512)])  # fmt: skip
    xy = torch.from_numpy(d["xy"][d["scene"][frame[fit]], cls[fit]])
    return fine.calibrate(where, xy), len(fit)


def object_views(d: dict, seed: int):
    """The frames' object views a head learns from: (frame, class) pairs whose object shows
    in MIN_PIXELS or more static pixels and has an x, y, their scenes, and whether the scene
    is held out (HELD_SHARE of them, drawn from `seed`)."""
    n_cls = int(d["xy"].shape[1])
    counts = np.stack([np.bincount(lab.ravel(), minlength=n_cls) for lab in d["labels"]])
    frame, cls = np.nonzero(counts >= MIN_PIXELS)
    keep = np.isfinite(d["xy"][d["scene"][frame], cls]).all(1)  # the tray has no x, y here
    frame, cls = frame[keep], cls[keep]
    scene = d["scene"][frame]
    held = np.random.default_rng([seed, 5]).random(int(scene.max()) + 1) < HELD_SHARE
    return frame, cls, scene, held[scene]


def view_masks(d: dict, frame, cls, idx, vcfg) -> torch.Tensor:
    """(B, half, width) the static pixels the views `idx` of `object_views` cover."""
    half, size = vcfg.image_size // 2, vcfg.image_size
    masks = static_masks(d["labels"][frame[idx]], half, size)
    return torch.from_numpy(masks[np.arange(len(idx)), cls[idx]])


def pointed_views(model, d: dict, frame, cls, idx, rng, attn_noise: float):
    """For the views `idx`: pixels, the pointer's attention on the object (its true token
    shares mixed with up to `attn_noise` of random attention, as a trained pointer's is
    blurred), the content the tower's tokens give under it, the target heatmap, the shares."""
    vcfg = model.cfg.vision
    pixels = torch.stack([normalize_image(d["image"][frame[i]]) for i in idx])
    mask = view_masks(d, frame, cls, idx, vcfg)
    shares = token_shares(mask, vcfg.token_side, vcfg.n_tokens)
    mix = torch.from_numpy(rng.uniform(0, attn_noise, (len(idx), 1))).float()
    noise = torch.from_numpy(rng.normal(0, 2, shares.shape)).float().softmax(-1)
    attn = (1 - mix) * shares + mix * noise
    with torch.no_grad():
        tokens = model._modal_tokens(pixels, None)[0]
        content = (attn[..., None] * tokens).sum(1)
    target = mask.flatten(1) / mask.flatten(1).sum(1, keepdim=True)
    return pixels, attn, content, target, shares


def fit_grasp_height(args) -> dict:
    """Add the grasp height to a checkpoint's fine place (FinePlace.add_height), fitted by
    ridge least squares on the pointed content of the frames' object views, into --out."""
    from vlas_policy.model.checkpoint import FILES, copy_documents, load_checkpoint, save_checkpoint

    torch.set_num_threads(args.threads)
    model, proc = load_checkpoint(args.src)
    if not model.cfg.fine_place:
        raise SystemExit(f"{args.src} has no fine place (train it first: fine_place train)")
    with np.load(args.data) as f:
        d = {k: f[k] for k in f.files}
    if "grasp_z" not in d:
        raise SystemExit(f"{args.data} has no grasp heights: build it again")
    frame, cls, scene, is_held = object_views(d, args.seed)
    z = torch.from_numpy(d["grasp_z"][scene, cls])
    rng = np.random.default_rng([args.seed, 11])
    fit = np.flatnonzero(~is_held)
    fit = np.sort(rng.choice(fit, min(args.rows, len(fit)), replace=False))
    held = np.flatnonzero(is_held)

    def contents(idx):
        return torch.cat([pointed_views(model, d, frame, cls, idx[i : i + 256], rng,
                                        args.attn_noise)[2] for i in range(0, len(idx), 256)])  # fmt: skip

    model.enable_grasp_height()
    fine = model.pointer.fine
    fit_err = fine.calibrate_height(contents(fit), z[fit], args.ridge)
    record = {"fit_rows": len(fit), "held_out_rows": len(held), "fit_err": fit_err}
    if len(held):  # a few scenes may hold none out (HELD_SHARE): nothing to score then
        with torch.no_grad():
            err = (fine.grasp_z(contents(held))[:, 0] - z[held]).abs()
        record |= {"val_err": float(err.mean()),
                   "val_within_1cm": float((err < 0.01).float().mean()),
                   "val_err_constant": float((z[held] - z[fit].mean()).abs().mean())}  # fmt: skip
    record["args"] = {k: str(v) for k, v in vars(args).items()}
    out = save_checkpoint(args.out, model, proc)
    copy_documents(args.src, out, [p.name for p in Path(args.src).iterdir()
                                   if p.is_file() and p.name not in FILES])  # fmt: skip
    (out / GRASP_HEIGHT_RECORD).write_text(json.dumps(record, indent=1) + "\n")
    print(json.dumps(record))
    return record


def tokens_to_pixels(where: torch.Tensor, vcfg) -> torch.Tensor:
    """(B, 2) a token cell in the pointer's [-1, 1] units -> the pixel it centres on in the
    fine place's [-1, 1] units (static half: rows half the image, columns all of it)."""
    side, px, half = vcfg.token_side, vcfg.image_size // vcfg.token_side, vcfg.image_size // 2
    cell = (where + 1) / 2 * (side - 1)  # token row, column
    pixel = cell * px + (px - 1) / 2
    return torch.stack([pixel[:, 0] / (half - 1), pixel[:, 1] / (vcfg.image_size - 1)], 1) * 2 - 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = ap.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="render labeled frames of training scenes")
    b.add_argument("--out", type=Path, required=True)
    b.add_argument("--scenes", type=int, default=3000)
    b.add_argument("--robot", default="ur5")
    b.add_argument("--previews", type=int, default=6, help="frames on the way per scene")
    b.add_argument("--max-steps", type=int, default=40, help="expert steps of a preview, at most")
    b.add_argument("--image-size", type=int, default=64, help="the model's stacked image side")
    b.add_argument("--seed", type=int, default=0)
    t = sub.add_parser("train", help="train the checkpoint's fine place on the frames")
    t.add_argument("--from", dest="src", required=True, help="VLAS checkpoint with a place head")
    t.add_argument("--data", type=Path, required=True)
    t.add_argument("--out", required=True)
    t.add_argument("--steps", type=int, default=3000)
    t.add_argument("--batch-size", type=int, default=64)
    t.add_argument("--lr", type=float, default=2e-3)
    t.add_argument("--xy-weight", type=float, default=1.0,
                   help="weight of the x, y loss (smooth L1 in cm) beside the heatmap's")  # fmt: skip
    t.add_argument("--attn-noise", type=float, default=0.3,
                   help="the pointer attention given: the true shares mixed with up to this "
                        "share of random attention")  # fmt: skip
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--eval-every", type=int, default=500)
    t.add_argument("--ckpt-every", type=int, default=250)
    h = sub.add_parser("height", help="fit the fine place's grasp height on the frames")
    h.add_argument("--from", dest="src", required=True, help="VLAS checkpoint with a fine place")
    h.add_argument("--data", type=Path, required=True)
    h.add_argument("--out", required=True)
    h.add_argument("--rows", type=int, default=20000, help="object views fitted, at most")
    h.add_argument("--ridge", type=float, default=1e-2, help="shrinkage, per row")
    h.add_argument("--attn-noise", type=float, default=0.3, help="as for train")
    h.add_argument("--seed", type=int, default=0)
    h.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)
    if a.cmd == "build":
        from vlas_policy.train.relabel import save

        frames = build_frames(a.scenes, a.robot, a.previews, a.max_steps, a.image_size, a.seed)
        save(frames, a.out)
        print(f"fine place: {len(frames['image'])} frames of {len(frames['xy'])} scenes -> {a.out}")
    elif a.cmd == "height":
        fit_grasp_height(a)
    else:
        train_fine_place(a)
    return 0


if __name__ == "__main__":
    sys.exit(main())

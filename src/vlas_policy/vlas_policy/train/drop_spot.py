"""Train the drop spot (model/drop_spot.py) of a VLAS checkpoint on the fine place's frames.

    python -m vlas_policy.train.drop_spot --from src/vlas_policy/checkpoints/default \\
        --data data/fine_place.npz --out runs/drop_spot --steps 2000

Every frame of a scene (its home frame and those on the way to an object; the objects stay
put) is a sample for each class of the destination reading (a region, or the scene's tray)
that has a clear spot in that scene. The target heatmap is a softmax over the static pixels'
table points (through the fine place's map, which the head copies) of the expert's ranking
of drop spots among the scene's objects and tray (sim_bridge.tasks.drop_scores, at
SCORE_TEMPERATURE; on the tray, whose middle it prefers, among the objects), and the x, y
read from the head is matched to the best of them (smooth L1 in cm). The whole model is
frozen but the head. A fixed share of the scenes is held out: their x, y error, and how many
read spots are clear of everything (the expert's test), beside the share of the region's one
fitted release point (destination.places) that is.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch
import torch.nn.functional as F

from vlas_policy.model.destination import TRAY
from vlas_policy.model.vision import normalize_image
from vlas_policy.train.fine_place import HELD_SHARE, XY_UNIT_M

SCORE_TEMPERATURE = 0.003  # of drop_scores (m): 1 cm nearer the middle of a clear region is e
CONFIG, LOSS, RECORD = "drop_spot_config.json", "drop_spot_loss.png", "drop_spot.json"


def scene_obstacles(d: dict, scene: int, tray: bool = True) -> list[tuple[np.ndarray, float]]:
    """The (center xy, radius) of scene `scene`'s objects and (`tray`) its tray, as
    Scene.obstacles_xy."""
    from sim_bridge.scene import OBJECT_RADIUS, TRAY_RADIUS

    xy = d["xy"][scene]
    out = [(p, OBJECT_RADIUS) for p in xy[np.isfinite(xy).all(1)]]
    return [*out, (d["tray_xy"][scene], TRAY_RADIUS)] if tray else out


def spot_scores(points: np.ndarray, d: dict, scene: int, name: str) -> np.ndarray:
    """(N,) drop_scores of the (N, 2) `points` for destination class `name` in scene `scene`:
    a region among the objects and the tray, or the tray (destination.TRAY) among the
    objects."""
    from sim_bridge.scene import REGIONS, tray_box
    from sim_bridge.tasks import drop_scores

    if name == TRAY:
        return drop_scores(
            points, scene_obstacles(d, scene, tray=False), tray_box(d["tray_xy"][scene])
        )
    return drop_scores(points, scene_obstacles(d, scene), REGIONS[name])


def train_drop_spot(args) -> dict:
    from vlas_policy.train.loop import finish_head, frozen_start, train_head

    out, model, proc = frozen_start(args, CONFIG)
    try:
        model.enable_drop_spot()
    except ValueError as e:  # no destination reading or no fine place
        raise SystemExit(f"{args.src}: {e}") from e
    head = model.drop_spot
    regions = model.cfg.destination_regions
    with np.load(args.data) as f:
        d = {k: f[k] for k in f.files}
    if "tray_xy" not in d:
        raise SystemExit(f"{args.data} has no tray places: build it again (fine_place build)")
    points = head.table_xy().detach().double().numpy()
    n_scenes = len(d["xy"])
    scores = np.stack([np.stack([spot_scores(points, d, s, r) for r in regions])
                       for s in range(n_scenes)])  # (scenes, classes, pixels)  # fmt: skip
    feasible = np.isfinite(scores).any(-1)
    frame, region = np.nonzero(feasible[d["scene"]])
    scene = d["scene"][frame]
    held = np.random.default_rng([args.seed, 5]).random(n_scenes) < HELD_SHARE
    train_idx, held_idx = np.flatnonzero(~held[scene]), np.flatnonzero(held[scene])
    target = torch.from_numpy(scores).float().div(SCORE_TEMPERATURE).softmax(-1)
    best = torch.from_numpy(points[scores.argmax(-1)]).float()  # (scenes, regions, 2)

    def batch(idx):
        pixels = torch.stack([normalize_image(d["image"][i]) for i in frame[idx]])
        r = torch.from_numpy(region[idx])
        return pixels, r, target[scene[idx], region[idx]], best[scene[idx], region[idx]]

    head.requires_grad_(True)
    head.calib.requires_grad_(False)  # the fine place's map, as it is
    trained = [p for p in head.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(trained, lr=args.lr, weight_decay=0.0)

    def step_loss(step):
        rng = np.random.default_rng([args.seed, step])
        pixels, r, tgt, xy = batch(rng.choice(train_idx, args.batch_size))
        got, log_heat = head(pixels, r)
        heat = -(tgt * log_heat).sum(1).mean()
        xy_loss = F.smooth_l1_loss((got - xy) / XY_UNIT_M, torch.zeros_like(got))
        more = {"heat_loss": float(heat.detach()), "xy_loss": float(xy_loss.detach())}
        return heat + args.xy_weight * xy_loss, more

    @torch.no_grad()
    def evaluate():
        if not len(held_idx):
            return {}
        head.eval()
        got = torch.cat([head(*batch(held_idx[i : i + 256])[:2])[0]
                         for i in range(0, len(held_idx), 256)])  # fmt: skip
        head.train()
        s, r = scene[held_idx], region[held_idx]
        err = (got - best[s, r]).norm(dim=1)
        fixed = model.destination.places[torch.from_numpy(r), :2]

        def share_clear(xy):  # the share of the (N, 2) points the expert would drop at
            return np.array([np.isfinite(spot_scores(p[None], d, si, regions[ri]))[0]
                             for p, si, ri in zip(xy.double().numpy(), s, r, strict=True)])  # fmt: skip

        clear, clear_fixed = share_clear(got), share_clear(fixed)
        out = {"val_xy_err": float(err.mean()), "val_xy_err_median": float(err.median()),
               "val_clear": float(clear.mean()), "val_clear_fixed_place": float(clear_fixed.mean())}  # fmt: skip
        for k, name in enumerate(regions):  # per class
            on = r == k
            if on.any():
                out[f"val_xy_err_{name}"] = float(err[torch.from_numpy(on)].mean())
                out[f"val_clear_{name}"] = float(clear[on].mean())
        return out

    sizes = {"train_samples": int(len(train_idx)), "held_samples": int(len(held_idx))}
    last = train_head(out, model, proc, head, trained, opt, args.steps, args.lr, step_loss,
                      evaluate, args.eval_every, args.ckpt_every, (LOSS, "drop spot"), sizes)  # fmt: skip
    return finish_head(args.src, out, (CONFIG, LOSS, RECORD), last)


def main(argv=None) -> int:
    from vlas_policy.train.loop import head_arguments

    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--from", dest="src", required=True,
                    help="VLAS checkpoint with the destination reading and the fine place")  # fmt: skip
    ap.add_argument("--data", required=True, help="fine_place build's frames (with tray places)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--xy-weight", type=float, default=1.0,
                    help="weight of the x, y loss (smooth L1 in cm) beside the heatmap's")  # fmt: skip
    head_arguments(ap, steps=2000, batch_size=64, lr=2e-3)
    train_drop_spot(ap.parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())

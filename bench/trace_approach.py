#!/usr/bin/env python3
"""Where does a closed-loop episode go wrong? The approach to the target, chunk by chunk.

    python bench/trace_approach.py --vlas runs/default/robot_pointer --episodes 10

Runs the evaluation's episodes (vlas_policy.evaluation: unseen scene seeds, held-out
phrasings; text instructions, or with --speech spoken by the episode's held-out voice) of
one family and prints, per episode, the horizontal
distance from the TCP to the first stage's object at each chunk (m), its least value, the
TCP height when it was least, the cosine between the first chunk's horizontal move and the
direction to the object (1: straight at it), whether the gripper closed, the object's rise,
the outcome, its turn (rad about z, `object_turn`), and with a target pointer
(model/pointer.py) how often its most attended token shows the object in the current static
view (the sim's label map). A policy that reaches
the object and fails the grasp looks different here from one that never gets there.

Once the object is lifted (3 cm) in the jaws, the place the pointer reads is where it goes: its
horizontal distance to where the object was picked up (`held_to_pick`, m, per lifted chunk)
and, where the stage's target is an object (the block to stack on), to that object
(`held_to_goal`); the summary counts the episodes whose first lifted reading is within
HELD_NEAR_M of either.

--chunks also prints each chunk: the TCP, the object and its turn so far, the place the pointer
reads (with a place head), the chunk's summed move (m) and its gripper values.

--oracle-place makes the place head read the object's true x, y (its z as predicted), with
--oracle-noise M off by Gaussian noise of M m per axis drawn anew each chunk: how precise a
place the rest of the policy needs.

--oracle-grasp-z makes the place's z, while the jaws are open, the height the scripted expert
grasps the object at (its centre plus sim_bridge.expert.GRASP_OFFSET): how much the read
grasp height costs.

--oracle-destination makes the place head, while the jaws hold an object, read the true x, y
of the block to stack on (stack only): how far a right destination reading would take the
stack, which tells a misread base from the in-hand offset of the carried block.

--oracle-pointer replaces the pointer's attention by the object's true pixel shares per token
(the sim's label map of the current static view) and its expected (row, column) by the
object's exact pixel centroid: how far the approach gets when where the object is is known
exactly, which tells the pointer's error from the rest of the policy's.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

HELD_NEAR_M = 0.08  # m: a lifted object's read destination this near the pick point is that point


def main(argv=None) -> int:
    from vlas_policy.train.servo_gate import add_setting_flags, apply_flags

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vlas", required=True)
    ap.add_argument("--family", default="lift")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--first-episode", type=int, default=0,
                    help="as eval_policy.py's: 1000 on for episodes the benchmark never sees")  # fmt: skip
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--oracle-pointer", action="store_true", help="the true target instead")
    ap.add_argument("--oracle-place", action="store_true",
                    help="the place head reads the object's true x, y (its z as predicted)")  # fmt: skip
    ap.add_argument("--oracle-grasp-z", action="store_true",
                    help="the place's z, jaws open: the expert's grasp height")  # fmt: skip
    ap.add_argument("--oracle-noise", type=float, default=0.0, metavar="M",
                    help="with --oracle-place: that x, y off by Gaussian noise of M m per chunk")  # fmt: skip
    ap.add_argument("--oracle-destination", action="store_true",
                    help="jaws holding, the place head reads the true x, y of the block to stack on")  # fmt: skip
    ap.add_argument("--servo-gate", type=float, default=None, metavar="B",
                    help="set the servo prior's gate bias to B (TargetPlace.gate): how much "
                         "a wider-open prior would change")  # fmt: skip
    add_setting_flags(ap, on_off=True, default="default: the checkpoint's")
    ap.add_argument("--speech", action="store_true",
                    help="the instruction spoken (the evaluation's speech condition), not typed")  # fmt: skip
    ap.add_argument("--chunks", action="store_true",
                    help="also print every chunk: TCP, object, place read, the chunk's move")  # fmt: skip
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)

    import torch
    from sim_bridge.cell import SimCell
    from sim_bridge.tasks import yaw_change
    from vlas_description.ee_action import POS_SCALE_M
    from vlas_policy.action_tokens import decode
    from vlas_policy.evaluation import BASIC_CONDITIONS, make_spec, run_episode
    from vlas_policy.policy import VLASPolicy
    from vlas_policy.train.pointer_labels import pointer_target

    torch.set_num_threads(a.threads)
    policy = VLASPolicy.from_checkpoint(a.vlas)
    apply_flags(policy.model, a, ap.error)
    cell = SimCell("ur5", camera_size=(64, 64))
    modality = "speech" if a.speech else "text"
    cond = next(c for c in BASIC_CONDITIONS if c.modality == modality)
    encoder = policy.speech_encoder if a.speech else None
    rows, target = [], {}
    if a.oracle_pointer:
        oracle_pointer(policy, cell, target)
    if a.oracle_place:
        oracle_place(policy, cell, target, a.oracle_noise)
    if a.oracle_grasp_z:
        oracle_grasp_z(policy, cell, target)
    if a.oracle_destination:
        oracle_destination(policy, cell, target)
    try:
        for i in range(a.first_episode, a.first_episode + a.episodes):
            spec = make_spec(cell, a.family, i, "held_out", encoder)
            if spec is None:
                continue
            obj = target["obj"] = spec.task.stages[0].obj
            goal = spec.task.stages[0].target
            goal = target["goal"] = goal if goal in cell.scene.objects else None
            trace = {"dist": [], "z": [], "xy": [], "hits": [], "place": [], "closed": False,
                     "to_pick": [], "to_goal": []}  # fmt: skip

            def obj_xy(obj=obj):
                return cell.scene.pose(obj).pos[:2]

            def on_chunk(obs, chunk, seen, obj=obj, goal=goal, trace=trace, obj_xy=obj_xy):
                trace["dist"].append(float(np.linalg.norm(obs.tcp.pos[:2] - obj_xy())))
                trace["z"].append(float(obs.tcp.pos[2]))
                trace["xy"].append(obs.tcp.pos[:2].copy())
                trace.setdefault("obj_xy", cell.scene.pose(obj).pos[:2].copy())
                trace["closed"] |= bool(obs.gripper_opening < 0.035)
                read = policy.pointer_readout(seen)
                if read is not None:
                    target = pointer_target(cell.scene.label_map(
                        cell.world.render_segmented("static")[1]), obj, policy.model.cfg.vision)  # fmt: skip
                    if target.any():
                        trace["hits"].append(bool(target[read[0].argmax()] > 0))
                    if read[1] is not None and not trace["closed"]:
                        trace["place"].append(float(np.linalg.norm(read[1][:2] - obj_xy())))
                    lifted = cell.scene.pose(obj).pos[2] - trace["z0"] > 0.03
                    if read[1] is not None and obs.gripper_opening < 0.035 and lifted:
                        trace["to_pick"].append(
                            float(np.linalg.norm(read[1][:2] - trace["obj_xy"]))
                        )
                        if goal is not None:
                            to = read[1][:2] - cell.scene.pose(goal).pos[:2]
                            trace["to_goal"].append(float(np.linalg.norm(to)))
                if a.chunks:
                    acts = decode(chunk.tokens, policy.vocab_size)
                    place = None if read is None or read[1] is None else read[1].round(3).tolist()
                    print(json.dumps({"tcp": obs.tcp.pos.round(3).tolist(),
                                      "object": cell.scene.pose(obj).pos.round(3).tolist(),
                                      "turned": round(yaw_change(trace["start"],
                                                                 cell.scene.pose(obj)), 2),
                                      "place": place,
                                      "move": (acts[:, :3].sum(0) * POS_SCALE_M).round(3).tolist(),
                                      "gripper": acts[:, 6].round(1).tolist()}))  # fmt: skip

            cell.reset(seed=spec.seed, task=spec.task)
            z0 = trace["z0"] = target["z0"] = cell.scene.pose(obj).pos[2]
            trace["start"] = cell.scene.pose(obj)
            result = run_episode(cell, policy, spec, cond, on_chunk=on_chunk)
            best = int(np.argmin(trace["dist"]))
            to_obj = trace["obj_xy"] - trace["xy"][0]
            moved = trace["xy"][min(1, len(trace["xy"]) - 1)] - trace["xy"][0]
            cos = float(moved @ to_obj / (np.linalg.norm(moved) * np.linalg.norm(to_obj) + 1e-9))
            row = {"seed": spec.seed, "instruction": spec.instructions[0],
                   "success": result.success, "ended_by": result.ended_by,
                   "dist_first": round(trace["dist"][0], 3), "dist_min": round(trace["dist"][best], 3),
                   "z_at_min": round(trace["z"][best], 3), "first_move_cos": round(cos, 3),
                   "gripper_closed": trace["closed"],
                   "object_rise": round(float(cell.scene.pose(obj).pos[2] - z0), 3),
                   "object_turn": round(yaw_change(trace["start"], cell.scene.pose(obj)), 2),
                   "end_to_goal": None if goal is None else round(float(np.linalg.norm(
                       obj_xy() - cell.scene.pose(goal).pos[:2])), 3),
                   "pointer_hits": round(float(np.mean(trace["hits"])), 3) if trace["hits"] else None,
                   "place_err": round(float(np.mean(trace["place"])), 3) if trace["place"] else None,
                   "dist": [round(d, 3) for d in trace["dist"][:12]],
                   "held_to_pick": [round(d, 3) for d in trace["to_pick"][:12]],
                   "held_to_goal": [round(d, 3) for d in trace["to_goal"][:12]]}  # fmt: skip
            rows.append(row)
            print(json.dumps(row))
    finally:
        cell.close()
    first = np.array([r["dist_first"] for r in rows])
    least = np.array([r["dist_min"] for r in rows])
    print(f"{len(rows)} {a.family} episodes: success {np.mean([r['success'] for r in rows]):.0%}; "
          f"TCP-object distance at the first chunk {first.mean():.3f} m, least {least.mean():.3f} m "
          f"(median {np.median(least):.3f}); within 2 cm {np.mean(least < 0.02):.0%}; first move "
          f"cosine {np.mean([r['first_move_cos'] for r in rows]):.3f}; gripper "
          f"closed {np.mean([r['gripper_closed'] for r in rows]):.0%}")  # fmt: skip
    lifted = [r for r in rows if r["held_to_pick"]]
    if lifted:
        at_pick = sum(r["held_to_pick"][0] < HELD_NEAR_M for r in lifted)
        at_goal = sum(
            bool(r["held_to_goal"]) and r["held_to_goal"][0] < HELD_NEAR_M for r in lifted
        )
        print(f"{len(lifted)} lifted the object: its first read destination within "
              f"{HELD_NEAR_M:.2f} m of the pick point in {at_pick}, of the target object in "
              f"{at_goal}")  # fmt: skip
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    return 0


def oracle_pointer(policy, cell, target: dict) -> None:
    """Make `policy`'s pointer see the true `target["obj"]` in `cell` at every chunk."""
    import torch
    from sim_bridge.scene import PIXEL_CLASSES
    from vlas_policy.model.pointer import unit_coords
    from vlas_policy.train.pointer_labels import pointer_target

    pointer, predict, vcfg = policy.model.pointer, policy.predict_chunk, policy.model.cfg.vision
    cell_px = vcfg.patch_size * vcfg.token_pool  # a token's side in the stacked image

    def predict_chunk(obs):
        lab = cell.scene.label_map(cell.world.render_segmented("static")[1])
        shares = pointer_target(lab, target["obj"], vcfg)
        rows, cols = np.nonzero(lab == PIXEL_CLASSES.index(target["obj"]))
        target["now"] = None
        if shares.any():  # the static view is halved in height in the stacked image
            at = torch.tensor([rows.mean() / 2, cols.mean()], dtype=torch.float32) / cell_px - 0.5
            target["now"] = (torch.from_numpy(shares)[None], unit_coords(at, vcfg.token_side)[None])
        return predict(obs)

    def forward(state, tokens, proprio=None):
        if target["now"] is None:
            return type(pointer).forward(pointer, state, tokens, proprio)
        attn, where = target["now"]
        token, reading = pointer.read(tokens, attn, where, proprio)
        return token, torch.log(attn + 1e-9), reading

    policy.predict_chunk, pointer.forward = predict_chunk, forward


def oracle_place(policy, cell, target: dict, noise_m: float = 0.0) -> None:
    """Make `policy`'s place head read the true x, y of `target["obj"]` in `cell`, off by
    Gaussian noise of `noise_m` (m) drawn anew at every reading: given to it as a fine place
    that is always used (TargetPlace.forward's `fine`)."""
    import torch

    rng = np.random.default_rng(0)
    place = policy.model.pointer.place
    if place is None:
        raise SystemExit("--oracle-place: this checkpoint has no place head")

    def forward(content, where, proprio, fine=None):
        xy = cell.scene.pose(target["obj"]).pos[:2] + rng.normal(0, noise_m, 2) * (noise_m > 0)
        true = torch.as_tensor(xy, dtype=torch.float32)[None].expand(len(content), 2)
        use = torch.ones(len(content), dtype=torch.bool)
        return type(place).forward(place, content, where, proprio, (true, use))

    place.forward = forward


def oracle_destination(policy, cell, target: dict) -> None:
    """Make `policy`'s place head, while the jaws hold an object, read the true x, y of
    `target["goal"]` (the block to stack on) in `cell`: given to it as a fine place that is
    always used (TargetPlace.forward's `fine`); otherwise the head is left as it is."""
    import torch

    place = policy.model.pointer.place
    if place is None:
        raise SystemExit("--oracle-destination: this checkpoint has no place head")
    inner = place.forward

    def forward(content, where, proprio, fine=None, *args, **kwargs):
        goal, held = target.get("goal"), args[0] if args else kwargs.get("held")
        if goal is not None and held is not None and bool(held.all()):
            xy = torch.as_tensor(cell.scene.pose(goal).pos[:2], dtype=torch.float32)
            fine = xy[None].expand(len(content), 2), torch.ones(len(content), dtype=torch.bool)
        return inner(content, where, proprio, fine, *args, **kwargs)

    place.forward = forward


def oracle_grasp_z(policy, cell, target: dict) -> None:
    """Make `policy`'s place, on the rows whose jaws are open, sit at the height the scripted
    expert grasps `target["obj"]` at: given to the place head as the fine place's z
    (TargetPlace.forward's `fine` of three columns)."""
    import torch
    from sim_bridge.expert import GRASP_OFFSET

    place = policy.model.pointer.place
    if place is None or policy.model.pointer.fine is None:
        raise SystemExit("--oracle-grasp-z: this checkpoint has no place head and fine place")
    inner = place.forward

    def forward(content, where, proprio, fine=None, *args, **kwargs):
        if fine is not None:
            xy, use = fine
            obj = target["obj"]
            z = cell.scene.pose(obj).pos[2] + GRASP_OFFSET[cell.scene.objects[obj].kind]
            fine = torch.cat([xy[:, :2], torch.full_like(xy[:, :1], float(z))], 1), use
        return inner(content, where, proprio, fine, *args, **kwargs)

    place.forward = forward


if __name__ == "__main__":
    sys.exit(main())

"""The goal query: read once per instruction, used from the lift to the release, trained on
first frames of sampled scenes with only its own weights changing."""

from __future__ import annotations

import json
from argparse import Namespace

import torch
from safetensors.torch import load_file
from sim_bridge.scene import PIXEL_CLASSES
from sim_bridge.tasks import Stage, Task
from vlas_policy.model.checkpoint import load_checkpoint, save_checkpoint
from vlas_policy.model.destination import DestinationReading, GoalQuery
from vlas_policy.model.fine_place import PlaceHold
from vlas_policy.model.pointer import TargetPlace
from vlas_policy.train.goal_query import (
    GOAL_FAMILIES,
    OTHER_FAMILIES,
    family_of,
    goal_of,
    train_goal_query,
)


def test_goal_is_read_on_the_first_frame_and_used_from_the_lift_until_the_jaws_open():
    hold, reads = PlaceHold(), []
    base = torch.tensor([[0.55, -0.2]])

    def read():
        reads.append(1)
        return base, torch.tensor([True])

    yes, no, tcp = torch.tensor([True]), torch.tensor([False]), torch.zeros(1, 3)

    def use(held, lifted) -> bool:
        hold.note_held(held, lifted, tcp)  # the pointer's, once per chunk
        return bool(hold.goal_xy(read)[1][0])

    uses = [use(held, lifted) for held, lifted in (
        (no, no),  # the approach
        (yes, no),  # the jaws shut on the block, still low
        (yes, yes),  # lifted: carried to the base
        (yes, no),  # lowered onto it, below the lift's height: still there
        (no, no),  # let go
        (yes, no),  # a new grasp, not yet lifted
    )]  # fmt: skip
    assert uses == [False, False, True, True, False, False]
    assert len(reads) == 1  # once per instruction
    hold.note_held(yes, yes, tcp)
    torch.testing.assert_close(hold.goal_xy(read)[0], base)


def test_goal_beats_the_kept_release_point_where_no_region_was_read():
    place = TargetPlace(width=8, tcp_at=0, tcp_mean=torch.zeros(3), tcp_std=torch.ones(3))
    content, where = torch.randn(3, 8), torch.zeros(3, 2)
    tcp = torch.tensor([[0.5, 0.0, 0.12]]).repeat(3, 1)
    proprio = torch.cat([tcp, torch.zeros(3, 3)], 1)
    held = torch.tensor([True, True, True])
    region = DestinationReading(torch.tensor([[0.3, 0.3, 0.05]]).repeat(3, 1),
                                torch.tensor([False, False, True]))  # fmt: skip
    goal = torch.tensor([[0.6, -0.25]]).repeat(3, 1), torch.tensor([True, False, True])
    with torch.no_grad():
        kept = torch.tensor([[0.5, 0.01, 0.1]])  # the pick point, within HOLD_M of the TCP
        rows = []
        for i in range(3):
            hold = PlaceHold()
            hold.release = kept.clone()
            dest = DestinationReading(region.place[i : i + 1], region.region[i : i + 1])
            rows.append(place(content[i : i + 1], where[i : i + 1], proprio[i : i + 1], None,
                              held[i : i + 1], dest, hold, None,
                              (goal[0][i : i + 1], goal[1][i : i + 1]))[1].place[0])  # fmt: skip
    torch.testing.assert_close(rows[0][:2], goal[0][0])  # carried to the goal, z as kept
    torch.testing.assert_close(rows[0][2], kept[0, 2])
    torch.testing.assert_close(rows[1], kept[0])  # not on an object: the kept release
    torch.testing.assert_close(rows[2], kept[0])  # a region read: no goal, as without one


def test_goal_of_a_stack_is_its_base_of_a_tray_stage_the_tray_and_else_none():
    stack = Task("stack", (Stage("stack", "red block", "blue block", "stack it"),))
    tray = Task("place_tray", (Stage("place_tray", "pink cup", None, "on the tray"),))
    turn = Task("rotate", (Stage("rotate", "red block", "left", "turn it"),))
    assert (goal_of(stack), goal_of(tray), goal_of(turn)) == ("blue block", "tray", None)
    families = [family_of(i) for i in range(2 * len(OTHER_FAMILIES) * len(GOAL_FAMILIES))]
    assert set(families[::2]) == set(GOAL_FAMILIES) and set(families[1::2]) == set(OTHER_FAMILIES)


def test_untrained_goal_query_is_the_held_query():
    delta, named = GoalQuery(8)(torch.randn(2, 5, 16), torch.ones(2, 5, dtype=torch.bool))
    assert torch.equal(delta, torch.zeros(2, 8)) and named.shape == (2,)


def test_training_changes_only_the_goal_query_and_lowers_its_loss(tiny_full_checkpoint, tmp_path):
    model, proc = tiny_full_checkpoint.model, tiny_full_checkpoint.proc
    model.set_pixel_classes(list(PIXEL_CLASSES), proc.tok)
    src = save_checkpoint(tmp_path / "classes", model.eval(), proc)
    args = Namespace(src=str(src), speech_store=tmp_path / "speech.h5", out=str(tmp_path / "out"),
                     scenes=12, val_scenes=6, noise=0.5, spoken=0.0, bare=0.2, steps=60, batch_size=8,
                     lr=3e-3, seed=0, threads=1, eval_every=60, ckpt_every=60)  # fmt: skip
    record = train_goal_query(args)
    assert record["train_rows"] >= 8 and record["val_rows"] >= 4
    assert record["train_loss_all"] < record["before_train_loss_all"]
    before, after = (
        load_file(src / "model.safetensors"),
        load_file(tmp_path / "out" / "model.safetensors"),
    )
    new = set(after) - set(before)
    assert new and all(k.startswith("goal_query.") for k in new)
    assert all(torch.equal(before[k], after[k]) for k in before)
    for name in ("goal_query.json", "goal_query_config.json", "goal_query_loss.png"):
        assert (tmp_path / "out" / name).exists()
    assert json.loads((tmp_path / "out" / "goal_query.json").read_text())["val_rows"] >= 2
    again, proc2 = load_checkpoint(tmp_path / "out")
    assert again.cfg.goal_query
    dest = again.prefill(proc2.prefix("stack the red block on the blue block"))[3]
    assert dest.goal.shape == (1, again.cfg.llm.hidden_size) and dest.goal_named.shape == (1,)
    side, size = again.cfg.vision.token_side, again.cfg.vision.image_size
    tokens, pixels = (
        torch.randn(1, side * side, again.cfg.llm.hidden_size),
        torch.randn(1, 3, size, size),
    )
    for named, objects in ((True, 1.0), (False, 1.0), (True, -1.0)):  # -1: on the tray
        dest.goal_named = torch.tensor([named])
        xy, use = again.pointer.goal_reading(
            dest, tokens, pixels, torch.full((1, side * side), objects)
        )
        assert xy.shape == (1, 2) and use.tolist() == [named and objects > 0]

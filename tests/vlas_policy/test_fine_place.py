"""The fine place: its map from pixel to table, where it may replace the place head's x, y,
its targets, and a short training run on frames of the real sim."""

from __future__ import annotations

import json
from argparse import Namespace

import numpy as np
import pytest
import torch
from sim_bridge.scene import PIXEL_CLASSES
from vlas_policy.model.checkpoint import load_checkpoint, save_checkpoint
from vlas_policy.model.fine_place import FinePlace
from vlas_policy.model.pointer import TargetPlace, poly
from vlas_policy.train import fine_place as fp


def tiny_placed_model():
    """A small random VLAS model of the UR5's proprio with a pointer and its place head."""
    from vlas_description.robots import load_robot
    from vlas_policy.model.checkpoint import build
    from vlas_policy.model.config import LLMConfig, VisionConfig, VLASConfig
    from vlas_policy.model.processor import MARKERS, NormStats
    from vlas_policy.model.tokenizer import TextTokenizer

    tok = TextTokenizer.train(["pick up the red block", *MARKERS], vocab_size=200)
    cfg = VLASConfig(
        llm=LLMConfig(hidden_size=64, num_layers=2, num_heads=2, intermediate_size=128),
        vision=VisionConfig(hidden_size=32, num_layers=1, num_heads=2, intermediate_size=64),
        proprio_joints=list(load_robot("ur5").joint_names), pointer_weight=1.0, place_weight=1.0,
    )  # fmt: skip
    return build(cfg, tok, NormStats.identity(cfg.proprio_dim), seed=4)


def test_calibration_recovers_a_cubic_camera_map():
    head = FinePlace(width=16, image_size=64, token_side=8)
    where = torch.rand(300, 2) * 2 - 1
    r, c = where[:, 0], where[:, 1]
    xy = torch.stack([0.5 + 0.2 * r + 0.03 * r**3, 0.3 * c - 0.05 * r * c], 1)
    assert head.calibrate(where, xy) < 1e-5
    torch.testing.assert_close(head.calib(poly(where)), xy, atol=1e-5, rtol=0)


def test_place_takes_the_fine_xy_only_while_the_jaws_are_open():
    place = TargetPlace(width=8, tcp_at=0, tcp_mean=[0.0] * 3, tcp_std=[1.0] * 3)
    with torch.no_grad():  # the place head reads (0.5, 0.0, 0.1) m wherever it looks
        place.calib.weight.zero_()
        place.calib.bias.copy_(torch.tensor([0.5, 0.0, 0.1]))
    head = FinePlace(width=8, image_size=64, token_side=8, grip_at=3, open_above=0.2)
    proprio = torch.zeros(2, 4)
    proprio[:, 3] = torch.tensor([0.5, -1.0])  # jaws open, then closed on something
    content, where = torch.zeros(2, 8), torch.zeros(2, 2)
    fine = torch.tensor([[0.52, 0.01], [0.3, 0.2]])
    _, reading = place(content, where, proprio, (fine, head.jaws_open(proprio)))
    torch.testing.assert_close(reading.place[0], torch.tensor([0.52, 0.01, 0.1]))
    torch.testing.assert_close(reading.place[1], torch.tensor([0.5, 0.0, 0.1]))  # closed: kept
    torch.testing.assert_close(reading.offset[0], (reading.place[0] - proprio[0, :3]) / 0.02)


def test_grasp_height_is_fitted_to_the_content_and_sets_the_z_while_the_jaws_are_open():
    head = FinePlace(width=8, image_size=64, token_side=8, grip_at=3, open_above=0.2)
    head.add_height(8)
    content = torch.randn(300, 8)
    z = 0.03 + 0.01 * content[:, 0] - 0.005 * content[:, 5]
    assert head.calibrate_height(content, z, ridge=1e-6) < 1e-4
    torch.testing.assert_close(head.grasp_z(content)[:, 0], z, atol=1e-4, rtol=0)
    place = TargetPlace(width=8, tcp_at=0, tcp_mean=[0.0] * 3, tcp_std=[1.0] * 3)
    with torch.no_grad():  # the place head reads (0.5, 0.0, 0.1) m wherever it looks
        place.calib.weight.zero_()
        place.calib.bias.copy_(torch.tensor([0.5, 0.0, 0.1]))
    proprio = torch.zeros(2, 4)
    proprio[:, 3] = torch.tensor([0.5, -1.0])  # jaws open, then closed on something
    fine = torch.tensor([[0.52, 0.01, 0.02], [0.3, 0.2, 0.05]])
    _, reading = place(torch.zeros(2, 8), torch.zeros(2, 2), proprio,
                       (fine, head.jaws_open(proprio)))  # fmt: skip
    torch.testing.assert_close(reading.place[0], fine[0])
    torch.testing.assert_close(reading.place[1], torch.tensor([0.5, 0.0, 0.1]))  # closed: kept
    torch.testing.assert_close(reading.servo[0], (fine[0] - proprio[0, :3]) / 0.02)


def test_held_rows_servo_up_across_then_down_onto_the_release_point():
    from vlas_policy.model.pointer import NEAR_XY_M, OVER_XY_M, carry_waypoint

    place = TargetPlace(width=8, tcp_at=0, tcp_mean=[0.0] * 3, tcp_std=[1.0] * 3, servo=True)
    with torch.no_grad():  # the release point it reads: (0.5, 0.2, 0.06) m
        place.calib.weight.zero_()
        place.calib.bias.copy_(torch.tensor([0.5, 0.2, 0.06]))
    release = torch.tensor([0.5, 0.2, 0.06])
    head = FinePlace(width=8, image_size=64, token_side=8, grip_at=3, open_above=0.2)
    tcp = torch.tensor([
        [0.3, -0.1, 0.05],  # just grasped, far and low: straight up
        [0.35, 0.0, 0.16],  # at the carry height: across to over the release point
        [0.5 + OVER_XY_M / 2, 0.2, 0.16],  # over it: down onto it
        [0.5, 0.2 + NEAR_XY_M / 2, 0.09],  # on the way down, the reading moved: still down
        [0.3, -0.1, 0.05],  # the same as the first, but the jaws open: straight at the place
    ])  # fmt: skip
    proprio = torch.cat([tcp, torch.tensor([[-1.0]] * 4 + [[0.5]])], 1)
    content, where = torch.zeros(5, 8), torch.zeros(5, 2)
    held = ~head.jaws_open(proprio)
    place.carry_z = 0.16
    _, reading = place(content, where, proprio, None, held)
    way = torch.stack([
        torch.tensor([0.3, -0.1, 0.16]), torch.tensor([0.5, 0.2, 0.16]), release, release,
    ])  # fmt: skip
    torch.testing.assert_close(reading.servo[:4], (way - tcp[:4]) / 0.02)
    torch.testing.assert_close(carry_waypoint(reading.place[:4], tcp[:4], 0.16), way)
    torch.testing.assert_close(reading.servo[4], reading.offset[4])  # open: unchanged
    torch.testing.assert_close(reading.offset[:4], (release - tcp[:4]) / 0.02)  # the embedding's
    place.carry_z = 0.0
    torch.testing.assert_close(place(content, where, proprio, None, held)[1].servo, reading.offset)


def test_held_place_map_is_fitted_to_release_points_and_read_on_held_rows_only():
    place = TargetPlace(width=8, tcp_at=0, tcp_mean=[0.0] * 3, tcp_std=[1.0] * 3)
    place.add_held_place(8)
    gen = torch.Generator().manual_seed(3)
    content, where = torch.randn(400, 8, generator=gen), torch.rand(400, 2, generator=gen) * 2 - 1
    truth = torch.randn(3, 9 + 8, generator=gen) * 0.05  # a release point linear in both
    release = place.held_features(content, where) @ truth.T + torch.tensor([0.45, 0.0, 0.08])
    assert place.calibrate_held(content, where, release, ridge=1e-6) < 1e-3
    proprio = torch.zeros(400, 3)
    held = torch.arange(400) % 2 == 0
    _, reading = place(content, where, proprio, None, held)
    torch.testing.assert_close(reading.place[held], release[held], atol=2e-3, rtol=0)
    grasp = place.calib(poly(where)) + place.correct(content)  # the grasps' map elsewhere
    torch.testing.assert_close(reading.place[~held], grasp[~held])


def test_hold_keeps_the_reading_from_afar_until_the_jaws_close():
    from vlas_policy.model.fine_place import HOLD_M, PlaceHold

    hold, obj = PlaceHold(), torch.tensor([[0.5, 0.1]])
    opened, closed = torch.tensor([True]), torch.tensor([False])
    far, near = torch.tensor([[0.5 + 2 * HOLD_M, 0.1, 0.2]]), torch.tensor([[0.51, 0.1, 0.05]])
    assert torch.equal(hold(obj, far, opened), obj)
    moved = torch.tensor([[0.53, 0.12]])  # what shows past the arm over the object
    assert torch.equal(hold(moved, near, opened), obj)  # held
    assert torch.equal(hold(moved, far, opened), moved)  # from afar: refreshed
    assert torch.equal(hold(obj, near, closed), obj)  # a grasp (or a miss) lets it go
    assert torch.equal(hold(moved, near, opened), moved)  # reopened near it: the live reading
    with_z = torch.tensor([[0.5, 0.1, 0.02]])  # with the grasp height: held alike
    assert torch.equal(hold(with_z, far, opened), with_z)
    assert torch.equal(hold(torch.tensor([[0.53, 0.12, 0.05]]), near, opened), with_z)


def test_release_point_is_held_near_it_while_the_jaws_hold_the_object():
    from vlas_policy.model.fine_place import HOLD_M, PlaceHold

    hold, tray = PlaceHold(), torch.tensor([[0.35, 0.09, 0.06]])
    holding, let_go = torch.tensor([True]), torch.tensor([False])
    far, over = torch.tensor([[0.35 + 2 * HOLD_M, 0.09, 0.18]]), torch.tensor([[0.36, 0.1, 0.08]])
    assert torch.equal(hold.release_point(tray, far, holding), tray)
    hidden = torch.tensor([[0.44, 0.09, 0.06]])  # the arm over the tray hides its near part
    assert torch.equal(hold.release_point(hidden, over, holding), tray)  # held: no way back up
    assert torch.equal(hold.release_point(hidden, far, holding), hidden)  # from afar: refreshed
    assert torch.equal(hold.release_point(tray, over, let_go), tray)  # released: the live one
    assert hold.release is None
    assert torch.equal(hold.release_point(hidden, over, holding), hidden)  # grasped again near it


@pytest.mark.parametrize("window", [0, 1])
def test_lifted_attention_leaves_out_the_tokens_around_the_grasp_peak(window, monkeypatch):
    from vlas_policy.model import fine_place

    monkeypatch.setattr(fine_place, "OFF_GRASPED_TOKENS", window)
    hold, side = fine_place.PlaceHold(), 4  # 4 x 4 tokens, the static view rows 0 and 1
    grasp = torch.full((1, 16), -3.0)
    grasp[0, 1], grasp[0, 12] = 2.0, 5.0  # (0, 1) in the static view; (3, 0) in the gripper's
    yes, no = torch.tensor([True]), torch.tensor([False])
    assert hold.off_grasped(grasp, yes, yes, side) is grasp  # nothing grasped yet
    assert torch.equal(hold.off_grasped(grasp, no, no, side), grasp)  # open: as it is
    assert hold.grasped == 1  # its peak within the static view
    held = torch.full((1, 16), -3.0)
    held[0, 1], held[0, 6], held[0, 7] = 4.0, 3.0, 2.0  # (0, 1), (1, 2) beside it, (1, 3)
    held = held.log_softmax(-1)
    assert hold.off_grasped(held, yes, no, side) is held  # held low (a turn): as it is
    off = hold.off_grasped(held, yes, yes, side)
    gone = [0, 1, 2, 4, 5, 6] if window else [1]  # rows 0-1, columns 0-2; or the peak
    assert torch.isinf(off[0, gone]).all() and torch.isfinite(off[0, 8:]).all()
    assert int(off.argmax()) == (7 if window else 6)
    assert float(off.exp().sum()) == pytest.approx(1.0)
    reopened = torch.full((1, 16), -3.0)
    reopened[0, 7] = 6.0
    hold.off_grasped(reopened, no, no, side)
    assert hold.grasped == 7  # a new grasp: its own peak


def test_open_jaws_attention_stays_near_its_first_peak_until_they_close():
    from vlas_policy.model.fine_place import PlaceHold

    hold, side = PlaceHold(), 4  # 4 x 4 tokens, the static view rows 0 and 1
    yes, no = torch.tensor([True]), torch.tensor([False])
    first = torch.full((1, 16), -3.0)
    first[0, 5], first[0, 12] = 2.0, 5.0  # (1, 1) in the static view; (3, 0) in the gripper's
    first = first.log_softmax(-1)
    assert hold.near_first(first, yes, side, 0.5) is first  # peaked on its first: as it is
    assert hold.first == 5
    moved = torch.full((1, 16), -3.0)
    moved[0, 5], moved[0, 6], moved[0, 3] = 1.0, 2.0, 4.0  # the first, beside it, 2 columns off
    moved = moved.log_softmax(-1)
    back = hold.near_first(moved, yes, side, 0.5)
    assert int(back.argmax()) == 5 and float(back.exp().sum()) == pytest.approx(1.0)
    wide = hold.near_first(moved, yes, side, 4.0)  # a wide lock barely weighs
    assert int(wide.argmax()) == 3 and hold.first == 5
    assert torch.equal(hold.near_first(moved, no, side, 0.5), moved)  # shut: as it is
    assert hold.first is None
    hold.near_first(moved, yes, side, 0.5)
    assert hold.first == 3  # opened again (a missed grasp): its own first peak


def test_held_fine_reading_is_the_first_since_the_jaws_closed():
    from vlas_policy.model.fine_place import PlaceHold

    hold, block, strayed = PlaceHold(), torch.tensor([[0.55, 0.25]]), torch.tensor([[0.5, 0.1]])
    yes, no = torch.tensor([True]), torch.tensor([False])
    assert torch.equal(hold.held_xy(strayed, yes, no), strayed)  # the tray: nothing kept
    assert torch.equal(hold.held_xy(block, yes, yes), block)
    assert torch.equal(hold.held_xy(strayed, yes, yes), block)  # carried across: kept
    assert torch.equal(hold.held_xy(strayed, no, no), strayed)  # released: let go
    assert torch.equal(hold.held_xy(strayed, yes, yes), strayed)  # a new grasp, its own


def test_place_head_takes_the_held_fine_x_y_where_no_region_was_read():
    from vlas_policy.model.destination import DestinationReading

    place = TargetPlace(width=8, tcp_at=0, tcp_mean=torch.zeros(3), tcp_std=torch.ones(3))
    content, where = torch.randn(3, 8), torch.zeros(3, 2)
    proprio = torch.cat([torch.tensor([[0.5, 0.0, 0.1]]).repeat(3, 1), torch.zeros(3, 3)], 1)
    held = torch.tensor([True, True, True])
    xy, use = torch.tensor([[0.6, 0.2]]).repeat(3, 1), torch.tensor([True, False, True])
    region = DestinationReading(torch.tensor([[0.3, 0.3, 0.05]]).repeat(3, 1),
                                torch.tensor([False, False, True]))  # fmt: skip
    with torch.no_grad():
        grasp = place.calib(poly(where)) + place.correct(content)
        _, reading = place(content, where, proprio, None, held, region, None, (xy, use))
    torch.testing.assert_close(reading.place[0], torch.tensor([0.6, 0.2, float(grasp[0, 2])]))
    torch.testing.assert_close(reading.place[1], grasp[1])  # not pointing at an object
    torch.testing.assert_close(reading.place[2], region.place[2])  # a region read wins


def test_place_head_holds_the_release_point_of_held_rows_only():
    from vlas_policy.model.fine_place import PlaceHold

    place = TargetPlace(width=8, tcp_at=0, tcp_mean=torch.zeros(3), tcp_std=torch.ones(3))
    place.add_held_place(8)
    content, where = torch.randn(1, 8), torch.zeros(1, 2)
    tcp = torch.tensor([[0.5, 0.0, 0.1]])
    proprio = torch.cat([tcp, torch.zeros(1, 3)], 1)
    hold = PlaceHold()
    hold.release = torch.tensor([[0.45, 0.02, 0.05]])  # read before, within HOLD_M of the TCP
    _, reading = place(content, where, proprio, None, torch.tensor([True]), None, hold)
    torch.testing.assert_close(reading.place, hold.release)
    _, reading = place(content, where, proprio, None, torch.tensor([False]), None, hold)
    assert hold.release is None  # open jaws: the grasp's reading, nothing held
    torch.testing.assert_close(reading.place, place.calib(poly(where)) + place.correct(content))


def test_reading_takes_the_peak_mode_not_the_mean_of_two():
    head = FinePlace(width=8, image_size=64, token_side=8)
    heat = torch.zeros(1, 32, 64)
    heat[0, 10, 20:22] = 0.3  # one object, a little stronger
    heat[0, 25, 50] = 0.4  # another of its kind, across the view
    log_heat = torch.log(heat.flatten(1) / heat.sum() + 1e-12)
    row, col = head.where(log_heat)[0]  # the single strongest pixel
    assert (float(row), float(col)) == pytest.approx((25 / 31 * 2 - 1, 50 / 63 * 2 - 1), abs=1e-4)
    heat[0, 25, 50] = 0.2
    row, col = head.where(torch.log(heat.flatten(1) / heat.sum() + 1e-12))[0]
    # both pixels of the first object, nothing of the other
    assert (float(row), float(col)) == pytest.approx((10 / 31 * 2 - 1, 20.5 / 63 * 2 - 1), abs=1e-4)


def test_masks_shares_and_centroid_say_where_the_object_is():
    labels = np.zeros((1, 64, 64), np.uint8)
    red = PIXEL_CLASSES.index("red block")
    labels[0, 16:20, 40:44] = red  # rows 8..9 of the static half, columns 40..43
    mask = torch.from_numpy(fp.static_masks(labels, 32, 64)[:, red])
    assert mask.shape == (1, 32, 64) and float(mask.sum()) == pytest.approx(16 / 2)
    shares = fp.token_shares(mask, side=8, n_tokens=64)
    assert float(shares[0, 1 * 8 + 5]) == pytest.approx(1.0)  # token row 1, column 5
    head = FinePlace(width=16, image_size=64, token_side=8)
    row, col = fp.centroids(mask, head.coords)[0]
    assert float(row) == pytest.approx(8.5 / 31 * 2 - 1) and float(col) == pytest.approx(
        41.5 / 63 * 2 - 1
    )
    # the token's centre pixel is where the token-level reading puts it
    from vlas_policy.model.config import VisionConfig

    cell = torch.tensor([[1.0, 5.0]]) / 7 * 2 - 1
    px = fp.tokens_to_pixels(cell, VisionConfig(token_pool=1))[0]  # 8 x 8 tokens
    assert float(px[0]) == pytest.approx(11.5 / 31 * 2 - 1) and float(px[1]) == pytest.approx(
        43.5 / 63 * 2 - 1
    )


def test_frames_are_stacked_images_with_label_maps_and_object_places(fine_frames):
    _, d = fine_frames
    n = len(d["image"])
    assert d["image"].shape == (n, 64, 64, 3) and d["labels"].shape == (n, 64, 64)
    assert n == 3 * len(d["xy"]) and d["scene"].max() == len(d["xy"]) - 1
    in_scene = np.isfinite(d["xy"][:, :, 0])
    assert in_scene.sum(1).min() >= 4  # every scene has objects, each with its x, y
    assert not in_scene[:, PIXEL_CLASSES.index("other")].any()
    seen = {int(c) for c in np.unique(d["labels"][0])} - {0, PIXEL_CLASSES.index("tray")}
    assert seen and seen <= set(np.flatnonzero(in_scene[0]))
    assert np.array_equal(np.isfinite(d["grasp_z"]), in_scene)  # the expert's grasp height:
    kind = np.array([name.split()[-1] for name in PIXEL_CLASSES])
    blocks, cups = d["grasp_z"][:, kind == "block"], d["grasp_z"][:, kind == "cup"]
    assert 0.015 < np.nanmin(blocks) and np.nanmax(blocks) < 0.03  # a block at its centre,
    assert np.nanmin(cups) > np.nanmax(blocks) + 0.01  # a cup higher up


def test_training_sharpens_the_heatmap_and_saves_a_checkpoint_that_uses_it(fine_frames, tmp_path):
    path, d = fine_frames
    model, proc = tiny_placed_model()
    save_checkpoint(tmp_path / "src", model.eval(), proc)
    args = Namespace(src=str(tmp_path / "src"), data=path, out=str(tmp_path / "fine"), steps=100,
                     batch_size=16, lr=3e-3, xy_weight=1.0, attn_noise=0.3, seed=0, threads=1,
                     eval_every=100, ckpt_every=50)  # fmt: skip
    last = fp.train_fine_place(args)
    log = json.loads((tmp_path / "fine" / "resume" / "progress.json").read_text())["log"]
    for key, drop in (("heat_loss", 0.85), ("xy_loss", 0.9)):
        first, end = (np.mean([r[key] for r in part]) for part in (log[:10], log[-10:]))
        assert end < drop * first, (key, first, end)
    assert last["train_samples"] > 100
    again, proc2 = load_checkpoint(tmp_path / "fine")
    assert again.cfg.fine_place and again.pointer.fine is not None
    fine = again.pointer.fine  # its map, fitted on the home frames, puts objects on the table
    objs = [c for c in np.unique(d["labels"][0]) if np.isfinite(d["xy"][0, c]).all()]
    mask = torch.from_numpy(fp.static_masks(d["labels"][:1], 32, 64)[0, objs])
    with torch.no_grad():
        got = fine.calib(poly(fp.centroids(mask, fine.coords)))
    assert float((got - torch.from_numpy(d["xy"][0, objs])).norm(dim=1).max()) < 0.03
    # the place head's x, y now comes from the pixels where they agree, else as before
    pix = torch.from_numpy(d["image"][0]).permute(2, 0, 1).float() / 255  # any pixels will do
    prop = proc2.proprio(np.random.default_rng(1).standard_normal(again.cfg.proprio_dim))
    state = again.prefill(proc2.prefix("pick up the red block"))[2]
    tokens = again._modal_tokens(pix[None], None)[0]
    with torch.no_grad():
        _, _, with_fine = again.pointer(state[None], tokens, prop[None], pix[None])
        _, _, without = again.pointer(state[None], tokens, prop[None])
    torch.testing.assert_close(with_fine.place[:, 2], without.place[:, 2])
    assert int(fine.grip_at) == again.cfg.proprio_joints.index("gripper_finger_joint")
    chunk, _ = again.decode_chunk(proc2.suffix(), pix, prop, 5, proc2.status_ids,
                                  prefix=proc2.prefix("pick up the red block"))  # fmt: skip
    assert chunk.shape == (5, 7)
    # resuming a finished run trains nothing more and writes the same weights
    again_last = fp.train_fine_place(args)
    assert again_last["step"] == 100


def test_grasp_height_fit_writes_a_checkpoint_that_reads_the_z_from_the_fine_place(
    fine_frames, tmp_path
):
    path, d = fine_frames
    model, proc = tiny_placed_model()
    model.enable_fine_place(*fp.jaws_reading(model.cfg, proc.stats)[:2])
    save_checkpoint(tmp_path / "src", model.eval(), proc)
    (tmp_path / "src" / "destination.json").write_text("{}")  # a document that goes along
    args = Namespace(src=str(tmp_path / "src"), data=path, out=str(tmp_path / "height"),
                     rows=2000, ridge=1e-2, attn_noise=0.3, seed=0, threads=1)  # fmt: skip
    record = fp.fit_grasp_height(args)
    assert record["fit_rows"] > 100 and record["held_out_rows"] > 0
    assert 0 < record["val_err"] < 0.05 and 0 < record["val_err_constant"] < 0.05
    assert (tmp_path / "height" / "destination.json").exists()
    again, proc2 = load_checkpoint(tmp_path / "height")
    assert again.cfg.grasp_height and again.pointer.fine.height is not None
    pix = torch.from_numpy(d["image"][0]).permute(2, 0, 1).float() / 255
    prop = proc2.proprio(np.zeros(again.cfg.proprio_dim))
    grip = again.cfg.proprio_joints.index("gripper_finger_joint")
    state = again.prefill(proc2.prefix("pick up the red block"))[2]
    tokens = again._modal_tokens(pix[None], None)[0]
    with torch.no_grad():
        for opening, from_fine in ((0.08, True), (0.0, False)):  # jaws open, then closed
            raw = np.zeros(again.cfg.proprio_dim)
            raw[grip] = opening
            prop = proc2.proprio(raw)[None]
            _, log_attn, reading = again.pointer(state[None], tokens, prop, pix[None])
            content = again.pointer.look(tokens, log_attn.exp())[0]
            z = again.pointer.fine.grasp_z(content)[0, 0]
            assert torch.isclose(reading.place[0, 2], z).item() == from_fine


def test_peak_cell_reads_the_window_around_the_static_views_most_attended_token():
    from vlas_policy.model.pointer import TargetPointer, unit_coords

    ptr = TargetPointer(width=8, side=8)
    attn = torch.zeros(1, 64)
    attn[0, 1 * 8 + 2], attn[0, 1 * 8 + 3] = 0.3, 0.1  # the tray, around (row 1, column 2)
    attn[0, 3 * 8 + 7] = 0.2  # a far token of the static view: pulls the mean, not the peak
    attn[0, 6 * 8 + 0] = 0.4  # the gripper view's rows, even the strongest: never the peak
    want = unit_coords(torch.tensor([[1.0, 2.25]]), 8)  # (0.3 * 2 + 0.1 * 3) / 0.4
    torch.testing.assert_close(ptr.peak_cell(attn), want)
    assert (attn @ ptr.coords - want).norm() > 0.5  # the mean over every token is far off

"""Vision grounding: labeled frames from the real sim, patch targets, and a short training run."""

from __future__ import annotations

import json
from argparse import Namespace
from pathlib import Path

import numpy as np
import pytest
from sim_bridge.cell import SimCell
from sim_bridge.scene import BLOCK_COLORS, CUP_COLORS, PIXEL_CLASSES
from vlas_policy.data.loader import DemoDataset
from vlas_policy.model.checkpoint import build, load_checkpoint, save_checkpoint
from vlas_policy.model.config import VisionConfig, VLASConfig
from vlas_policy.model.processor import MARKERS, NormStats
from vlas_policy.model.tokenizer import TextTokenizer
from vlas_policy.train.grounding import build_frames, patch_targets, train_grounding
from vlas_policy.train.pointer_labels import episode_targets, home_label_maps, pointer_target
from vlas_policy.train.relabel import save

FIXTURE = Path(__file__).parent / "fixtures" / "data_demos"
COLORS = {**BLOCK_COLORS, **CUP_COLORS}


def test_label_map_names_what_each_pixel_of_both_cameras_shows():
    cell = SimCell("ur5", camera_size=(64, 64))
    try:
        cell.reset(seed=5)
        for cam in ("static", "gripper"):
            rgb, bodies = cell.world.render_segmented(cam)
            assert np.array_equal(rgb, cell.world.render(cam))
            labels = cell.scene.label_map(bodies)
            seen = {PIXEL_CLASSES[i] for i in np.unique(labels)}
            assert seen <= {"other", "tray", *cell.scene.object_names()}
            assert len(seen & set(cell.scene.object_names())) >= 4  # the views overlook the table
            for name in seen - {"other", "tray"}:  # its pixels have its hue (shading aside)
                mean = rgb[labels == PIXEL_CLASSES.index(name)].mean(0)
                nearest = max(
                    COLORS, key=lambda c: np.dot(COLORS[c], mean) / np.linalg.norm(COLORS[c])
                )
                grays = {"white", "black"}  # one hue: told apart by brightness only
                color = name.split()[0]
                assert nearest == color or {nearest, color} <= grays, (cam, name, mean)
    finally:
        cell.close()


def test_patch_targets_are_pixel_shares_in_token_order():
    static = np.zeros((1, 64, 64), np.uint8)
    gripper = np.zeros((1, 64, 64), np.uint8)
    static[0, :16, 56:] = 3  # top right of the static view: the first row's last patch
    gripper[0, 48:, :8] = 5  # bottom left of the gripper view: the last row's first patch
    t = patch_targets(static, gripper, image_size=64, patch=8, n_classes=len(PIXEL_CLASSES))
    assert t.shape == (1, 64, len(PIXEL_CLASSES))
    np.testing.assert_allclose(t.sum(-1), 1.0)
    assert t[0, 7, 3] == 1.0 and t[0, 56, 5] == 1.0
    assert t[0, 6, 3] == 0.0 and t[0, 15, 3] == 0.0 and t[0, 0, 0] == 1.0


@pytest.fixture(scope="module")
def frames():
    return build_frames(DemoDataset(FIXTURE), "ur5", previews=2, max_steps=6, progress=False)


def test_frames_are_the_stored_home_view_and_previews_with_labels(frames):
    firsts = [m for m in DemoDataset(FIXTURE).metas if m["stage"] == 0]
    assert len(frames["episode"]) == 3 * len(firsts)
    assert frames["static_labels"].shape == frames["static"].shape[:3]
    ds = iter(DemoDataset(FIXTURE))
    ep = next(ds)
    assert np.abs(frames["static"][0].astype(float) - ep.static_rgb[0]).mean() < 2.0
    assert not np.array_equal(frames["gripper"][0], frames["gripper"][1])  # the arm moved


def test_training_lowers_the_patch_loss_and_writes_a_vlas_checkpoint(frames, tmp_path):
    save(frames, tmp_path / "g.npz")
    tok = TextTokenizer.train([*MARKERS, "lift the red block"], vocab_size=200)
    cfg = VLASConfig(proprio_joints=[f"j{i}" for i in range(7)],
                     vision=VisionConfig(hidden_size=32, num_layers=1, num_heads=2,
                                         intermediate_size=64))  # fmt: skip
    model, proc = build(cfg, tok, NormStats.identity(cfg.proprio_dim))
    save_checkpoint(tmp_path / "src", model, proc)
    args = Namespace(src=str(tmp_path / "src"), data=tmp_path / "g.npz", out=str(tmp_path / "g"),
                     token_pool=1, probe=False, steps=40, batch_size=8, lr=3e-3, seed=0, threads=1,
                     eval_every=40, ckpt_every=20)  # fmt: skip
    last = train_grounding(args)
    assert last["loss"] < 0.5 * np.log(len(PIXEL_CLASSES))  # well below the uniform guess
    grounded, _ = load_checkpoint(tmp_path / "g")
    assert grounded.cfg.vision.token_pool == 1 and grounded.cfg.vision.n_tokens == 64
    before = dict(model.vision.encoder.named_parameters())
    after = dict(grounded.vision.encoder.named_parameters())
    assert any(not (before[k] == after[k]).all() for k in before)
    assert (tmp_path / "g" / "grounding_loss.png").exists()


def _ur5_config(**kw) -> VLASConfig:
    from vlas_description.robots import load_robot

    joints = list(load_robot("ur5").joint_names)
    return VLASConfig(proprio_joints=joints, vision=VisionConfig(token_pool=2), **kw)


def test_pointer_targets_cover_the_named_object_until_the_gripper_acts(frames, tmp_path):
    save(frames, tmp_path / "g.npz")
    maps = home_label_maps(tmp_path / "g.npz")
    vcfg = VisionConfig(token_pool=2)
    firsts = [m for m in DemoDataset(FIXTURE).metas if m["stage"] == 0]
    assert sorted(maps) == sorted(m["episode"] for m in firsts)
    for ep in DemoDataset(FIXTURE):
        t = episode_targets(ep, maps, _ur5_config())
        assert t.shape == (ep.n_steps, vcfg.n_tokens)
        if ep.meta["stage"] != 0:
            assert not t.any()  # the objects have moved: no labels
            continue
        grip = np.sign(ep.actions[:, 6])
        event = int(np.flatnonzero(grip[1:] != grip[:-1])[0]) + 1
        np.testing.assert_allclose(t[:event].sum(1), 1.0, rtol=1e-5)
        assert not t[event:].any()
        obj = ep.meta["task"]["stages"][0]["obj"]
        lab = maps[ep.meta["episode"]]
        rows, cols = np.nonzero(lab == PIXEL_CLASSES.index(obj))
        # the stacked image halves the static view's height; tokens are 16 px squares
        token = (int(rows.mean()) // 2 // 16) * 4 + int(cols.mean()) // 16
        assert t[0, token] > 0 and t[0].argmax() // 4 < 2  # on the static (upper) half
    absent = next(c for c in PIXEL_CLASSES[2:] if PIXEL_CLASSES.index(c) not in lab)
    assert not pointer_target(lab, absent, vcfg).any()  # not in the view: no label


def test_held_rows_are_closed_jaws_or_with_held_with_object_jaws_an_object_stops():
    from vlas_description.robots import load_robot
    from vlas_policy.train.pointer_labels import holding

    robot = load_robot("ur5")
    cfg = _ur5_config(pointer_weight=1, place_weight=1, fine_place=True, held_pointer=True)
    proprio = np.zeros((4, len(cfg.proprio_joints)))
    at = cfg.proprio_joints.index(robot.gripper_joint)
    # open, about to close, a block in the jaws (what the demos hold: 0.017-0.024 m), shut
    proprio[:, at] = [robot.gripper_open, robot.jaws_open_above, 0.02, robot.gripper_closed]
    assert holding(proprio, cfg).tolist() == [False, True, True, True]
    cfg.held_with_object = True
    assert holding(proprio, cfg).tolist() == [False, True, True, False]  # a push: on nothing


def test_held_pointer_targets_are_where_the_held_object_is_let_go(frames, tmp_path):
    from sim_bridge.scene import REGIONS
    from vlas_policy.model.pointer import unit_coords
    from vlas_policy.train.batches import gripper_events, pointer_places
    from vlas_policy.train.pointer_labels import holding

    save(frames, tmp_path / "g.npz")
    maps = home_label_maps(tmp_path / "g.npz")
    cfg = _ur5_config(pointer_weight=1, place_weight=1, fine_place=True, held_pointer=True)
    side = cfg.vision.token_side
    rows, cols = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
    cells = unit_coords(np.stack([rows, cols], -1).reshape(-1, 2).astype(float), side)
    seen = set()
    for ep in DemoDataset(FIXTURE):
        t = episode_targets(ep, maps, cfg)
        j = len(cfg.proprio_joints)
        proprio = np.stack([ep.proprio(k) for k in range(ep.n_steps)])
        events = gripper_events(ep.actions[:, 6])
        end = int(events[1]) if len(events) > 1 else ep.n_steps
        held = np.arange(ep.n_steps)
        held = (held >= events[0]) & (held < end) & holding(proprio, cfg)
        assert held.sum() > 5  # the object is carried (or shown, a lift) for a while
        np.testing.assert_allclose(t[held].sum(1), 1.0, rtol=1e-5)
        assert not t[events[0] :][~held[events[0] :]].any()  # jaws still open, or let go
        places = pointer_places(proprio[:, j : j + 3], ep.actions[:, 6], held=True)
        release = proprio[min(end, ep.n_steps - 1), j : j + 3]
        np.testing.assert_allclose(places[held], np.broadcast_to(release, places[held].shape))
        stage = ep.meta["task"]["stages"][ep.meta["stage"]]
        where = t[held][0] @ cells  # the expected cell: one token's extent is 0.67 here
        if stage["primitive"] == "place_tray":  # the tray's own pixels, at home, are there
            lab = maps[ep.meta["episode"]]
            r, c = np.nonzero(lab == PIXEL_CLASSES.index("tray"))
            tray = unit_coords(np.array([r.mean() / 2 / 16 - 0.5, c.mean() / 16 - 0.5]), side)
            assert np.abs(where - tray).max() < 0.15, (where, tray)
        if stage["primitive"] == "place_region":
            x0, y0, x1, y1 = REGIONS[stage["target"]]
            assert x0 <= release[0] <= x1 and y0 <= release[1] <= y1
        seen.add(stage["primitive"])
    assert seen == {"lift", "place_tray", "place_region"}


def test_a_point_target_is_centred_on_the_point_within_the_static_view():
    from vlas_policy.train.pointer_labels import point_target

    vcfg = VisionConfig(token_pool=2)
    side = vcfg.token_side
    rows, cols = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
    cells = np.stack([rows, cols], -1).reshape(-1, 2).astype(float)
    for uv in ([0.3, 0.6], [0.5, 0.5], [0.9, 0.1]):
        t = point_target(np.array(uv), vcfg)
        assert t.sum() == pytest.approx(1.0) and (t >= 0).all()
        want = [uv[1] * side / 2 - 0.5, uv[0] * side - 0.5]  # rows: the static half only
        want = np.clip(want, 0, [side // 2 - 1, side - 1])
        np.testing.assert_allclose(t @ cells, want, atol=1e-6)
    assert not point_target(np.array([0.5, 0.99]), vcfg).reshape(side, side)[side // 2 :].any()


def test_robot_stage_trains_the_pointer_on_demo_steps_and_saves_it(frames, tmp_path):
    from vlas_policy.train.loop import TrainConfig
    from vlas_policy.train.run import Corpus, run

    save(frames, tmp_path / "g.npz")
    cfg = TrainConfig(stage="vla", out_dir=str(tmp_path / "p"), steps=6, batch_size=8, threads=1,
                      ckpt_every=3, eval_every=3, pointer_weight=1.0,
                      pointer_labels=str(tmp_path / "g.npz"))  # fmt: skip
    log = run(cfg, Corpus(list(DemoDataset(FIXTURE)), [], []), progress=False)
    assert all(np.isfinite(r["pointer_loss"]) for r in log if "pointer_loss" in r)
    assert sum("pointer_loss" in r for r in log) >= 3  # most batches hold labeled steps
    model, proc = load_checkpoint(tmp_path / "p")
    assert model.pointer is not None and model.cfg.pointer_weight == 1.0
    assert [p.kind for p in proc.suffix()][2] == "pointer"


def test_held_place_fit_brings_the_held_reading_to_the_release_points(frames, tmp_path):
    from vlas_policy.train.fine_place import jaws_reading
    from vlas_policy.train.held_place import RECORD, fit_held_place

    save(frames, tmp_path / "g.npz")
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "demos").symlink_to(FIXTURE.resolve())
    tok = TextTokenizer.train([*MARKERS, *(m["instruction"] for m in DemoDataset(FIXTURE).metas)],
                              vocab_size=300)  # fmt: skip
    cfg = _ur5_config(pointer_weight=1, place_weight=1)
    model, proc = build(cfg, tok, NormStats.identity(cfg.proprio_dim), seed=2)
    model.enable_fine_place(*jaws_reading(cfg, proc.stats)[:2])  # the jaws read from the gripper
    model.enable_held_pointer()
    save_checkpoint(tmp_path / "src", model, proc)
    args = Namespace(src=str(tmp_path / "src"), data=tmp_path / "data",
                     pointer_labels=str(tmp_path / "g.npz"), dagger=None, speech_store=None,
                     out=str(tmp_path / "held"), ridge=1e-3, speech_fraction=0.5, seed=0,
                     threads=1, with_object=True)  # fmt: skip
    record = fit_held_place(args)
    assert record["fit_rows"] > 20 and record["held_out_rows"] > 5
    # an untrained place head reads nowhere near; the fitted map, on a held-out episode, much
    # nearer (a fixture of a few episodes: far from what 380 give); the attention is as it was
    before, after = record["before"], record["after"]
    assert record["fit_err"] < 0.05 and after["place_err"] < 0.5 * before["place_err"]
    assert after["hit"] == before["hit"]
    fitted, _ = load_checkpoint(tmp_path / "held")
    assert fitted.cfg.held_place and fitted.pointer.place.held_calib is not None
    assert fitted.cfg.held_with_object  # the fixture's jaws all close on an object
    assert json.loads((tmp_path / "held" / RECORD).read_text())["fit_err"] == record["fit_err"]

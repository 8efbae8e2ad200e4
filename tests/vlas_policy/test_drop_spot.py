"""The drop spot: the expert's ranking of release points, the head's place in a region's
release, read once per instruction, and a short training run on frames of the real sim."""

from __future__ import annotations

import json
from argparse import Namespace

import numpy as np
import pytest
import torch
from sim_bridge.scene import OBJECT_RADIUS, REGIONS, TRAY_RADIUS, tray_box
from sim_bridge.tasks import drop_scores
from vlas_policy.model.checkpoint import load_checkpoint, save_checkpoint
from vlas_policy.model.config import VLASConfig
from vlas_policy.model.destination import TRAY, DestinationReading
from vlas_policy.model.fine_place import PlaceHold
from vlas_policy.train import drop_spot as ds
from vlas_policy.train import fine_place as fp


def test_scores_shun_the_objects_and_the_outside_and_prefer_the_middle():
    box = REGIONS["back"]  # x 0.30-0.36, y -0.12-0.12
    ys = np.linspace(-0.15, 0.15, 61)
    points = np.stack([np.full_like(ys, 0.33), ys], 1)
    empty = drop_scores(points, [], box)
    inside = np.abs(ys) < 0.105  # 1 cm or more inside the box's edges (at +-0.12)
    assert np.isinf(empty[np.abs(ys) > 0.115]).all() and np.isfinite(empty[inside]).all()
    assert abs(ys[np.argmax(empty)]) < 1e-9  # an empty region: its middle
    block = [(np.array([0.339, -0.004]), OBJECT_RADIUS)]
    score = drop_scores(points, block, box)
    near = np.abs(ys + 0.004) < OBJECT_RADIUS + 0.075 - 0.03  # too close to the block
    assert np.isinf(score[near]).all()
    best = ys[np.argmax(score)]
    assert abs(best + 0.004) > 0.09  # the far side of the region from the block
    tray = [(np.array([0.33, 0.0]), TRAY_RADIUS)]  # a tray over the middle: none is clear
    assert np.isinf(drop_scores(points[np.abs(ys) < 0.05], tray, box)).all()


def test_the_tray_s_spot_is_its_middle_among_the_objects():
    """The tray's class ranks points of the scene's tray, which is no obstacle to itself."""
    d = {"xy": np.array([[[0.62, 0.30], [np.nan, np.nan]]]), "tray_xy": np.array([[0.45, 0.20]])}
    xs, ys = np.meshgrid(np.linspace(0.30, 0.60, 31), np.linspace(0.05, 0.35, 31))
    points = np.stack([xs.ravel(), ys.ravel()], 1)
    score = ds.spot_scores(points, d, 0, TRAY)
    np.testing.assert_allclose(points[np.argmax(score)], [0.45, 0.20], atol=1e-9)
    x0, y0, x1, y1 = tray_box(d["tray_xy"][0])
    off = (points[:, 0] < x0) | (points[:, 0] > x1) | (points[:, 1] < y0) | (points[:, 1] > y1)
    assert np.isinf(score[off]).all() and np.isfinite(score[~off]).any()
    # a region's ranking shuns the same tray
    near = np.linalg.norm(points - [0.45, 0.20], axis=1) < TRAY_RADIUS
    assert np.isinf(ds.spot_scores(points[near], d, 0, "left")).all()


def test_the_tray_is_a_destination_only_with_the_drop_spot(tiny_full_checkpoint):
    """Its one place says the release height only: without the head to find it the tray
    reads as none, and the held pointer's place stands."""
    model = tiny_full_checkpoint.model
    assert model.cfg.destination_regions == ["right", TRAY]
    logits = torch.tensor([[0.0, 5.0, 0.0], [5.0, 0.0, 0.0]])  # the tray; the region
    got = model.destination_reading(logits)
    assert got.index.tolist() == [1, 0] and got.region.tolist() == [False, True]
    assert not model.reads_tray
    model.enable_drop_spot()
    assert model.reads_tray and model.destination_reading(logits).region.tolist() == [True, True]
    model.enable_destination(["right"])  # other classes: the spot's queries go with the old
    assert model.drop_spot is None and not model.cfg.drop_spot


def test_drop_spot_needs_the_destination_and_the_fine_place():
    from vlas_description.robots import load_robot

    with pytest.raises(ValueError, match="drop_spot"):
        VLASConfig(proprio_joints=list(load_robot("ur5").joint_names), drop_spot=True)


def test_spotted_release_takes_the_head_s_x_y_on_region_rows_read_on_the_first_frame(
    tiny_full_checkpoint,
):
    model = tiny_full_checkpoint.model
    assert model.enable_drop_spot() and not model.enable_drop_spot()
    size = model.cfg.vision.image_size
    first, later = torch.randn(1, 3, size, size), torch.randn(1, 3, size, size)
    fixed = torch.tensor([[0.47, -0.25, 0.04]])
    region = DestinationReading(fixed, torch.tensor([True]), torch.tensor([0]))
    none = DestinationReading(fixed, torch.tensor([False]), torch.tensor([1]))
    with torch.no_grad():
        want = model.drop_spot(first, torch.tensor([0]))[0]
        assert model.spotted(none, first) is none  # no region read: the reading as it was
        hold = PlaceHold()
        got = model.spotted(region, first, hold).place
        torch.testing.assert_close(got[:, :2], want)
        torch.testing.assert_close(got[:, 2], fixed[:, 2])  # the region's height stays
        torch.testing.assert_close(model.spotted(region, later, hold).place, got)  # held
        assert not torch.allclose(model.spotted(region, later).place, got)  # no hold: read


def test_training_lowers_the_loss_and_saves_a_checkpoint_that_reads_clear_spots(
    fine_frames, tiny_full_checkpoint, tmp_path
):
    path, d = fine_frames
    assert d["tray_xy"].shape == (len(d["xy"]), 2)
    model, proc = tiny_full_checkpoint.model, tiny_full_checkpoint.proc
    fine = model.pointer.fine  # a fitted pixel-to-table map, as fine_place train leaves it
    frame, cls, _, _ = fp.object_views(d, 0)
    every = np.ones(len(frame), bool)
    assert fp.fit_pixel_map(fine, d, frame, cls, every, model.cfg.vision)[0] < 0.02
    src = save_checkpoint(tmp_path / "src", model.eval(), proc)
    args = Namespace(src=str(src), data=str(path), out=str(tmp_path / "out"), steps=120,
                     batch_size=16, lr=3e-3, xy_weight=1.0, seed=0, threads=1, eval_every=120,
                     ckpt_every=60)  # fmt: skip
    record = ds.train_drop_spot(args)
    log = json.loads((tmp_path / "out" / "resume" / "progress.json").read_text())["log"]
    first, end = (np.mean([r["heat_loss"] for r in part]) for part in (log[:10], log[-10:]))
    assert end < 0.9 * first
    assert record["train_samples"] > 40
    assert {"val_xy_err_right", "val_xy_err_tray"} <= set(record)  # each class's, held out
    for name in (ds.CONFIG, ds.LOSS, ds.RECORD):
        assert (tmp_path / "out" / name).exists()
    again, _ = load_checkpoint(tmp_path / "out")
    assert again.cfg.drop_spot and again.drop_spot is not None
    torch.testing.assert_close(again.drop_spot.calib.weight, fine.calib.weight)
    assert ds.train_drop_spot(args)["step"] == 120  # a finished run resumes to its end

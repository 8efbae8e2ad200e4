"""The destination reading: its head, the held place it sets, and its training prompts."""

from __future__ import annotations

import json
from argparse import Namespace
from pathlib import Path

import numpy as np
import pytest
import torch
from sim_bridge.scene import region_contains
from sim_bridge.tasks import REGION_PHRASES
from vlas_policy.data.loader import DemoDataset
from vlas_policy.model.destination import TRAY, DestinationHead, DestinationReading
from vlas_policy.model.pointer import TargetPlace
from vlas_policy.train.destination import classes_of, noisy, prompts_of, release_places, variant

FIXTURE = Path(__file__).parent / "fixtures" / "data_demos"
REGIONS = sorted(REGION_PHRASES)
CLASSES = [*REGIONS, TRAY]


def test_head_learns_which_position_names_the_region_and_reads_its_place():
    """A toy prefix: the class is written at one of the positions, the rest is noise."""
    torch.manual_seed(0)
    width, n, t = 8, 512, 6
    feats = torch.randn(n, t, 2 * width) * 0.1
    label = torch.randint(0, 4, (n,))  # 3 regions and none
    at = torch.randint(0, t, (n,))
    feats[torch.arange(n), at, label] += 3.0
    mask = torch.ones(n, t, dtype=torch.bool)
    mask[: n // 2, -1] = False  # padded prompts: nothing read from there
    feats[: n // 2, -1] = 100.0
    head = DestinationHead(width, 3)
    head.places.copy_(torch.tensor([[0.4, 0.2, 0.05], [0.4, -0.2, 0.05], [0.6, 0.0, 0.05]]))
    opt = torch.optim.Adam(head.parameters(), 3e-3)
    for _ in range(300):
        loss = torch.nn.functional.cross_entropy(head(feats, mask), label)
        opt.zero_grad()
        loss.backward()
        opt.step()
    logits = head(feats, mask)
    assert float((logits.argmax(1) == label).float().mean()) > 0.95
    reading = head.reading(logits.detach())
    assert torch.equal(reading.region, logits.argmax(1) < 3)
    assert torch.equal(reading.place[reading.region], head.places[logits.argmax(1)[reading.region]])


def test_the_margin_reads_a_region_only_where_it_is_that_near_none():
    head = DestinationHead(8, 3)
    logits = torch.tensor([[0.0, 1.2, 0.0, 2.0],  # none by 0.8 over region 1
                           [0.0, 0.5, 0.0, 2.0],  # none by 1.5
                           [3.0, 0.0, 0.0, 2.0]])  # region 0 already  # fmt: skip
    assert head.reading(logits).index.tolist() == [3, 3, 0]
    assert head.reading(logits, margin=1.0).index.tolist() == [1, 3, 0]
    assert head.reading(logits, margin=1.0).region.tolist() == [True, False, True]
    assert logits[0, 3] == 2.0  # the logits given are left as they are


def test_the_margin_needs_the_destination_reading_and_refuses_a_negative_one():
    from vlas_description.robots import load_robot
    from vlas_policy.model.config import VLASConfig

    joints = list(load_robot("ur5").joint_names)
    for margin in (1.0, -1.0):  # no destination reading; negative
        with pytest.raises(ValueError, match="destination_margin"):
            VLASConfig(proprio_joints=joints, destination_margin=margin)


def test_a_read_region_sets_the_release_point_of_held_rows_only():
    place = TargetPlace(width=8, tcp_at=0, tcp_mean=[0.0] * 3, tcp_std=[1.0] * 3)
    content, where, proprio = torch.randn(4, 8), torch.zeros(4, 2), torch.zeros(4, 3)
    held = torch.tensor([True, True, False, False])
    region = torch.tensor([True, False, True, False])
    left = torch.tensor([0.47, 0.24, 0.04])
    dest = DestinationReading(left.expand(4, 3), region)
    plain = place(content, where, proprio, None, held)[1].place
    got = place(content, where, proprio, None, held, dest)[1]
    torch.testing.assert_close(got.place[0], left)  # held, a region read
    torch.testing.assert_close(got.place[1:], plain[1:])  # no region, or the jaws open
    torch.testing.assert_close(got.offset[0], (left - proprio[0]) / 0.02)


def test_prompts_name_the_region_their_label_says():
    """Re-rendered stages: an instruction's region (place_region) or the knowledge's (where i
    like), random and independent of the scene; the tray for a tray stage; none elsewhere."""
    metas = DemoDataset(FIXTURE).metas
    assert classes_of(metas) == ["right", TRAY]
    rng = np.random.default_rng(0)
    seen = {m["family"]: set() for m in metas}
    for _ in range(40):
        for m in metas:
            text, know, label, unknown = variant(m, CLASSES, rng, "train", noise=0.0)
            assert not unknown
            stage = m["task"]["stages"][m["stage"]]
            if stage["primitive"] == "place_tray":
                assert label == CLASSES.index(TRAY) and "tray" in text
                assert variant(m, REGIONS, rng, "train", noise=0.0)[2] == len(REGIONS)  # none
                continue
            if stage["primitive"] != "place_region":
                assert label == len(CLASSES)
                continue
            assert f"i like things put on the {REGIONS[label]}" in know
            assert not any(phrase in text for phrase in REGION_PHRASES.values())  # "where i like"
            seen[m["family"]].add(label)
    assert len(seen["two_stage"]) == len(REGIONS)  # every region drawn
    # place_region stages name it in the instruction, whatever the knowledge likes
    meta = dict(metas[0], task={"family": "place_region", "knowledge": {}, "needs": [], "stages": [
        {"instruction": "", "obj": "black cup", "primitive": "place_region", "target": "left"}]},
        knowledge_data={"notes": [], "ownership": [], "preferences": []}, stage=0,
        family="place_region")  # fmt: skip
    for _ in range(20):
        text, know, label, _ = variant(meta, REGIONS, rng, "held_out", noise=0.0, unknown=1.0)
        assert REGION_PHRASES[REGIONS[label]] in text and "black cup" in text


def test_where_i_like_with_no_preference_known_reads_none():
    """A stage that defers to the person's preference, with none stored: nothing says where."""
    metas = [m for m in DemoDataset(FIXTURE).metas
             if "prefers_region" in m["task"]["knowledge"]
             and m["task"]["stages"][m["stage"]]["primitive"] == "place_region"]  # fmt: skip
    assert metas
    rng = np.random.default_rng(2)
    for m in metas:
        for _ in range(10):
            text, know, label, unknown = variant(m, REGIONS, rng, "train", 0.0, unknown=1.0)
            assert unknown and label == len(REGIONS)
            assert "i like things put on the" not in know


def test_the_spoken_share_chooses_only_which_prompts_are_spoken():
    """A text-only VLA's prompts are all typed (--spoken 0), the same prompts as half spoken."""
    metas = DemoDataset(FIXTURE).metas
    half = prompts_of(metas, REGIONS, 6, "train", None, 0.5, seed=3)
    typed = prompts_of(metas, REGIONS, 6, "train", None, 0.5, seed=3, spoken=0.0)
    assert all(p.voice is None for p in typed)
    assert 0 < sum(p.voice is not None for p in half) < len(half)
    assert [(p.text, p.knowledge, p.label) for p in half] == [
        (p.text, p.knowledge, p.label) for p in typed]  # fmt: skip


def test_noise_makes_up_words_but_keeps_the_region_names():
    rng = np.random.default_rng(1)
    words = "put the red block on the left".split()
    for _ in range(20):
        kept = noisy(" ".join(words), {"left"}, rng, swap=0.0).split()
        assert len(kept) in (8, 9)
        assert [w for w in kept if w in words] == words  # in order, one or two put in
        swapped = noisy(" ".join(words), {"left"}, rng, swap=1.0).split()
        assert [w for w in swapped if w in words] == ["left"]


def test_release_places_are_where_the_demonstrations_let_go():
    ds = DemoDataset(FIXTURE, successful_only=True)
    places = release_places(ds, list(range(len(ds.metas))), ["right", TRAY])
    assert places.shape == (2, 3)
    assert region_contains("right", places[0, :2], margin=0.02)
    assert (0.0 < places[:, 2]).all() and (places[:, 2] < 0.2).all()


def test_training_writes_a_checkpoint_that_reads_the_demos_regions(tmp_path):
    """On the fixture (one region, 'right'): real speech for the spoken prompts, the LLM
    frozen, the head's loss falling, and a checkpoint whose reading is used by the policy."""
    from vlas_description.robots import load_robot
    from vlas_policy.model.checkpoint import build, load_checkpoint, save_checkpoint
    from vlas_policy.model.config import VisionConfig, VLASConfig
    from vlas_policy.model.processor import MARKERS, NormStats
    from vlas_policy.model.tokenizer import TextTokenizer
    from vlas_policy.train.destination import CONFIG, LOSS, RECORD, train_destination
    from vlas_policy.train.fine_place import jaws_reading

    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "demos").symlink_to(FIXTURE.resolve())
    metas = DemoDataset(FIXTURE).metas
    tok = TextTokenizer.train([*MARKERS, *(m["instruction"] for m in metas),
                               *(m["knowledge"] for m in metas)], vocab_size=300)  # fmt: skip
    cfg = VLASConfig(proprio_joints=list(load_robot("ur5").joint_names),
                     vision=VisionConfig(token_pool=2), pointer_weight=1, place_weight=1)  # fmt: skip
    model, proc = build(cfg, tok, NormStats.identity(cfg.proprio_dim), seed=3)
    model.enable_fine_place(*jaws_reading(cfg, proc.stats)[:2])
    model.enable_held_pointer()
    save_checkpoint(tmp_path / "src", model.eval(), proc)
    llm = {k: v.clone() for k, v in model.llm.state_dict().items()}
    args = Namespace(src=str(tmp_path / "src"), data=tmp_path / "data",
                     speech_store=tmp_path / "speech.h5", out=str(tmp_path / "dest"), variants=4,
                     val_variants=2, noise=0.5, unknown=0.25, spoken=0.5, steps=40, batch_size=8,
                     lr=3e-3, seed=0, threads=1, eval_every=20, ckpt_every=20, swap=0.2,
                     train_voices=0, source_places=False)  # fmt: skip
    record = train_destination(args)
    assert record["regions"] == ["right"] and record["train_prompts"] == 12  # no tray trained
    assert 0.0 <= record["val_acc_all"] <= 1.0
    log = json.loads((tmp_path / "dest" / "resume" / "progress.json").read_text())["log"]
    assert np.mean([r["loss"] for r in log[-5:]]) < np.mean([r["loss"] for r in log[:5]])
    for name in (CONFIG, LOSS, RECORD):
        assert (tmp_path / "dest" / name).exists()
    trained, _ = load_checkpoint(tmp_path / "dest")
    assert trained.cfg.destination_regions == ["right"]
    assert region_contains("right", trained.destination.places[0, :2].numpy(), margin=0.02)
    for k, v in trained.llm.state_dict().items():
        torch.testing.assert_close(v, llm[k])  # frozen
    assert "before" not in record  # the source read no destination

    # again from that checkpoint, in other voices: its head scored first, its places kept
    args.src, args.out = str(tmp_path / "dest"), str(tmp_path / "again")
    args.train_voices, args.source_places, args.steps = 3, True, 20
    again = train_destination(args)
    assert set(again["before"]) == {k for k in again if k.startswith("val_acc")}
    assert again["before"]["val_acc_all"] == pytest.approx(record["val_acc_all"])
    torch.testing.assert_close(load_checkpoint(tmp_path / "again")[0].destination.places,
                               trained.destination.places)  # fmt: skip

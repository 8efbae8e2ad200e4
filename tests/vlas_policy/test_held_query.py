"""The held pointer's query trained on its own, on DAgger rows and the demos' held steps."""

from __future__ import annotations

from argparse import Namespace
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from vlas_policy.data.loader import DemoDataset
from vlas_policy.model.checkpoint import build, load_checkpoint, save_checkpoint
from vlas_policy.model.config import VisionConfig, VLASConfig
from vlas_policy.model.processor import MARKERS, NormStats
from vlas_policy.model.tokenizer import TextTokenizer
from vlas_policy.train.held_query import concat_inputs, dagger_split, held_hits

FIXTURE = Path(__file__).parent / "fixtures" / "data_demos"
RELEASE = np.array([0.45, 0.1, 0.12], np.float32)  # m: where every fixture row's object goes


def _dagger_rows(path: Path) -> None:
    """A DAgger file of the fixture's held steps (jaws shut), each episode its own, all
    carrying their object to RELEASE."""
    from vlas_policy.train.dagger import to_arrays
    from vlas_policy.train.relabel import save

    rng = np.random.default_rng(0)
    rows = []
    for e, ep in enumerate(DemoDataset(FIXTURE)):
        for t in np.flatnonzero(np.asarray(ep.actions)[:, 6] < 0):
            rows.append({
                "static": ep.static_rgb[t], "gripper": ep.gripper_rgb[t],
                "proprio": ep.proprio(int(t)).astype(np.float32),
                "chunk": rng.uniform(-1, 1, (5, 7)).astype(np.float32), "done": False,
                "place": RELEASE, "static_labels": np.zeros((64, 64), np.uint8),
                "instruction": ep.instruction, "knowledge": ep.knowledge or "",
                "target": "red block", "family": "stack", "phase": "lift", "seed": e,
                "episode": e,
            })  # fmt: skip
    save(to_arrays(rows), path)


@pytest.fixture
def source(tmp_path) -> Path:
    from vlas_description.robots import load_robot
    from vlas_policy.train.fine_place import jaws_reading

    tok = TextTokenizer.train([*MARKERS, *(m["instruction"] for m in DemoDataset(FIXTURE).metas)],
                              vocab_size=300)  # fmt: skip
    cfg = VLASConfig(proprio_joints=list(load_robot("ur5").joint_names), pointer_weight=1,
                     place_weight=1, vision=VisionConfig(token_pool=2))  # fmt: skip
    model, proc = build(cfg, tok, NormStats.identity(cfg.proprio_dim), seed=2)
    model.enable_fine_place(*jaws_reading(cfg, proc.stats)[:2])
    model.enable_held_pointer()
    return save_checkpoint(tmp_path / "src", model, proc)


def test_only_the_held_query_learns_and_reads_the_dagger_release_better(source, tmp_path):
    from vlas_policy.train.held_place import held_rows
    from vlas_policy.train.held_query import CONFIG, LOSS, RECORD, held_inputs, train_held_query
    from vlas_policy.train.relabel import load_table

    _dagger_rows(tmp_path / "d.npz")
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "demos").symlink_to(FIXTURE.resolve())
    args = Namespace(src=str(source), data=tmp_path / "data", dagger=[str(tmp_path / "d.npz")],
                     speech_store=tmp_path / "s.h5", out=str(tmp_path / "hq"), demos=10,
                     dagger_share=0.5, val_share=0.25, spoken=0.5, steps=40, batch_size=16,
                     lr=1e-2, seed=0, threads=1, eval_every=20, ckpt_every=20)  # fmt: skip
    record = train_held_query(args)
    assert min(record[k] for k in ("dagger_rows", "dagger_val_rows", "demo_rows",
                                   "demo_val_rows")) > 0  # fmt: skip
    for k in ("dagger_hit_all", "demo_hit_all"):
        assert 0 <= record[k] <= 1 and 0 <= record["before"][k] <= 1
    before = load_file(str(source / "model.safetensors"))
    after = load_file(str(tmp_path / "hq" / "model.safetensors"))
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert changed and all(k.startswith("pointer.held_q.") for k in changed)
    for name in (CONFIG, LOSS, RECORD):
        assert (tmp_path / "hq" / name).exists()
    # on the rows it trained on (typed), the held attention moved onto the release's tokens
    masses = []
    for ckpt in (source, tmp_path / "hq"):
        model, proc = load_checkpoint(ckpt)
        table = load_table(tmp_path / "d.npz", proc, labels={})
        rows = np.intersect1d(held_rows(table, proc, model),
                              dagger_split(tmp_path / "d.npz", 0.25, 0)[0])  # fmt: skip
        inp = held_inputs(model, proc, table, rows, ["unused"], 0.0, None, None, seed=0)
        masses.append(held_hits(model.pointer, inp)["mass_all"])
    assert masses[1] > masses[0] + 0.1


def test_dagger_episodes_are_held_out_whole(tmp_path):
    from vlas_policy.train.relabel import save

    episode = np.repeat(np.arange(20), 3)
    save({"episode": episode, "scene": np.arange(60)}, tmp_path / "d.npz")
    train, val = dagger_split(tmp_path / "d.npz", 0.2, seed=1)
    assert len(val) == 12 and len(train) == 48
    assert not set(episode[train]) & set(episode[val])
    assert np.array_equal(val, dagger_split(tmp_path / "d.npz", 0.2, seed=1)[1])


def test_hits_count_the_most_attended_token_on_the_label_typed_and_spoken():
    class Fixed:  # a pointer whose attention is the state itself
        def attend(self, state, tokens, proprio):
            return state.log()

    target = torch.tensor([[0.5, 0.5, 0, 0], [0, 0, 1, 0], [1, 0, 0, 0]])
    attn = torch.tensor([[0.1, 0.6, 0.2, 0.1], [0.7, 0.1, 0.1, 0.1], [0.4, 0.2, 0.2, 0.2]])
    inp = {"state": attn, "tokens": torch.zeros(3, 4, 1), "proprio": torch.zeros(3, 2),
           "target": target, "spoken": np.array([False, True, True])}  # fmt: skip
    got = held_hits(Fixed(), inp)
    assert got["hit_all"] == pytest.approx(2 / 3) and got["hit_typed"] == 1.0
    assert got["hit_spoken"] == 0.5
    assert got["mass_typed"] == pytest.approx(0.7) and got["mass_all"] == pytest.approx(0.4)
    both = concat_inputs([inp, inp])
    assert both["state"].shape == (6, 4) and both["spoken"].tolist() == [False, True, True] * 2

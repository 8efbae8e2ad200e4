"""Typed words the tokenizer never saw: which ids train, and that nothing known changes."""

from __future__ import annotations

import json
from argparse import Namespace
from pathlib import Path

import numpy as np
import torch
from sim_bridge.tasks import Task
from vlas_policy.data import paraphrases
from vlas_policy.data.loader import DemoDataset
from vlas_policy.data.record import phrasing_key, stage_phrasing, stage_values
from vlas_policy.model.tokenizer import SPECIAL_TOKENS
from vlas_policy.train.unseen_words import known_texts, unseen_ids

FIXTURE = Path(__file__).parent / "fixtures" / "data_demos"


def test_the_ids_of_known_texts_stay_and_a_new_words_pieces_train(tiny_full_checkpoint):
    metas = DemoDataset(FIXTURE).metas
    tok = tiny_full_checkpoint.tok
    unseen = unseen_ids(tok, known_texts(metas, ["red block"]), tok.n_text)
    for text in (metas[0]["instruction"], "put the red block on the left", "instruction:"):
        assert not unseen[tok.encode(text)].any(), text
    new = tok.encode("zqxj")
    assert len(new) > 1 and unseen[new].any()  # a new word falls apart into unseen letters
    for special in SPECIAL_TOKENS:  # the status tokens are targets: frozen too
        assert not unseen[tok.token_id(special)]


def test_a_stage_is_rephrased_in_the_split_asked_for_with_its_object():
    rng = np.random.default_rng(0)
    for m in DemoDataset(FIXTURE).metas:
        task, i = Task.from_dict(m["task"]), m["stage"]
        own = m["knowledge_data"]["ownership"]
        aliases = {o["object"]: o["alias"] for o in own}
        kinds = {k: aliases.get(o, k) for k, o in task.knowledge.get("owns", {}).items()}
        values = stage_values(task, i, kinds)
        held = {
            t.format(**values) for t in paraphrases.templates(phrasing_key(task, i), "held_out")
        }
        for _ in range(5):
            assert stage_phrasing(task, i, own, rng, "held_out") in held


def test_training_changes_only_unseen_rows_and_keeps_known_prompts_exact(
    tmp_path, tiny_full_checkpoint
):
    """A tiny model with every head the default has: after training, every weight but the
    unseen ids' embedding rows is bit-identical, a prompt of known words gives the same
    logits, and the distillation loss has fallen."""
    from vlas_policy.model.checkpoint import load_checkpoint
    from vlas_policy.train.batches import StepTable, robot_batch
    from vlas_policy.train.distill import with_texts
    from vlas_policy.train.unseen_words import CONFIG, LOSS, RECORD, train_unseen_words

    model, proc, tok, cfg, ds = (tiny_full_checkpoint.model, tiny_full_checkpoint.proc,
                                 tiny_full_checkpoint.tok, tiny_full_checkpoint.cfg,
                                 tiny_full_checkpoint.ds)  # fmt: skip
    before = {k: v.clone() for k, v in model.state_dict().items()}
    table = StepTable.from_episodes(list(ds), cfg.chunk_size, proc, "ur5")
    rng = np.random.default_rng(0)
    clean = robot_batch(table, np.arange(0, len(table), 7)[:6], proc, None, 0.0, rng)
    args = Namespace(src=str(tiny_full_checkpoint.src), data=tiny_full_checkpoint.data,
                     out=str(tmp_path / "uw"), steps=30, batch_size=4, lr=1e-2, val_steps=8, seed=0, threads=1,
                     eval_every=15, ckpt_every=15)  # fmt: skip
    record = train_unseen_words(args)
    assert 0 < record["trainable_ids"] < record["text_ids"]
    for key in ("held_out_action_acc", "held_out_pointer_same", "held_out_destination_same"):
        assert 0.0 <= record[key] <= 1.0 and 0.0 <= record["before"][key] <= 1.0
    log = json.loads((tmp_path / "uw" / "resume" / "progress.json").read_text())["log"]
    assert np.mean([r["loss"] for r in log[-5:]]) < np.mean([r["loss"] for r in log[:5]])
    for name in (CONFIG, LOSS, RECORD):
        assert (tmp_path / "uw" / name).exists()

    trained, _ = load_checkpoint(tmp_path / "uw")
    after = trained.state_dict()
    emb = "llm.model.embed_tokens.weight"
    unseen = unseen_ids(tok, known_texts(ds.metas, cfg.vision.pixel_classes or []), tok.n_text)
    changed = (after[emb] != before[emb]).any(1)
    assert changed.any() and not changed[: tok.n_text][~unseen].any()
    assert not changed[tok.n_text :].any()  # nor the action ids
    for k, v in before.items():
        if k != emb:
            assert torch.equal(after[k], v), k
    with torch.no_grad():
        assert torch.equal(trained.teacher_forced(clean).logits, model.teacher_forced(clean).logits)
        # and a prompt with a made-up word in it does change
        rows = [int(table.episode[j]) for j in np.arange(0, len(table), 7)[:6]]
        texts = [f"zqxj {table.instruction[e]}" for e in rows]
        new = with_texts(clean, proc, texts, [table.knowledge[e] for e in rows])
        assert changed[tok.encode("zqxj")].any()
        assert not torch.equal(trained.teacher_forced(new).logits, model.teacher_forced(new).logits)

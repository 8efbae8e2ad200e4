"""Spoken instructions taught to act as typed: only the speech projector changes."""

from __future__ import annotations

import json
from argparse import Namespace

import numpy as np
import torch
from vlas_speech.voices import sample_voices


def test_utterances_are_phrasings_of_the_stage_in_the_given_voices(tiny_full_checkpoint):
    from vlas_policy.train.speech_distill import utterances

    metas = tiny_full_checkpoint.ds.metas
    voices = sample_voices("train", 5, seed=0)
    said = utterances(metas, "train", voices, 3, 0.0, seed=0)
    assert [len(row) for row in said] == [3] * len(metas)
    keys = {v.key for v in voices}
    assert all(v in keys for row in said for _, v in row)
    again = utterances(metas, "train", voices, 3, 0.0, seed=0)
    assert said == again  # seeded
    words = {w for seed in range(20) for row in utterances(metas, "train", voices, 3, 0.0, seed)
             for text, _ in row for w in text.split()}  # fmt: skip
    for row in utterances(metas, "train", voices, 3, 1.0, seed=0):
        for text, _ in row:
            assert set(text.split()) - words, text  # made-up words put in


def test_training_changes_only_the_speech_projector_and_keeps_typed_prompts_exact(
    tmp_path, tiny_full_checkpoint
):
    """After training every weight but the speech projector's is bit-identical, a typed
    prompt gives the same logits, a spoken one other logits, and the loss has fallen."""
    from vlas_policy.model.checkpoint import load_checkpoint
    from vlas_policy.train.batches import StepTable, robot_batch
    from vlas_policy.train.speech_distill import CONFIG, LOSS, RECORD, spoken, train_speech_distill

    model, proc, cfg = (tiny_full_checkpoint.model, tiny_full_checkpoint.proc,
                        tiny_full_checkpoint.cfg)  # fmt: skip
    before = {k: v.clone() for k, v in model.state_dict().items()}
    store_path = tmp_path / "speech.h5"
    args = Namespace(src=str(tiny_full_checkpoint.src), data=tiny_full_checkpoint.data,
                     speech_store=store_path, out=str(tmp_path / "sd"), variants=2, noise=0.5,
                     steps=30, batch_size=4, lr=3e-3, val_steps=8, seed=0, threads=1,
                     eval_every=15, ckpt_every=15)  # fmt: skip
    record = train_speech_distill(args)
    for key in ("held_out_spoken_action_acc", "held_out_spoken_pointer_same",
                "held_out_spoken_destination_same"):  # fmt: skip
        assert 0.0 <= record[key] <= 1.0 and 0.0 <= record["before"][key] <= 1.0
    assert record["clips"] == 2 * record["train_records"]
    log = json.loads((tmp_path / "sd" / "resume" / "progress.json").read_text())["log"]
    assert np.mean([r["loss"] for r in log[-5:]]) < np.mean([r["loss"] for r in log[:5]])
    for name in (CONFIG, LOSS, RECORD):
        assert (tmp_path / "sd" / name).exists()

    trained, _ = load_checkpoint(tmp_path / "sd")
    after = trained.state_dict()
    changed = {k for k, v in before.items() if not torch.equal(after[k], v)}
    assert changed and all(k.startswith("speech_projector.") for k in changed)
    table = StepTable.from_episodes(list(tiny_full_checkpoint.ds), cfg.chunk_size, proc, "ur5")
    rows = np.arange(0, len(table), 7)[:4]
    typed = robot_batch(table, rows, proc, None, 0.0, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    states = [rng.standard_normal((20, cfg.speech.hidden_size)).astype(np.float32) for _ in rows]
    heard = spoken(typed, proc, states, [table.knowledge[int(table.episode[j])] for j in rows])
    with torch.no_grad():
        assert torch.equal(trained.teacher_forced(typed).logits, model.teacher_forced(typed).logits)
        assert not torch.equal(
            trained.teacher_forced(heard).logits, model.teacher_forced(heard).logits
        )

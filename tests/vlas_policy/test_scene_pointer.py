"""The pointer's query trained on sampled scenes: rows of every family labelled with the first
stage's object, on the home frame and on the way to it; only the query changes."""

from __future__ import annotations

import json
from argparse import Namespace

import numpy as np
import torch
from safetensors.torch import load_file
from vlas_policy.model.checkpoint import load_checkpoint
from vlas_policy.train.scene_frames import ScenePrompt, family_hits, scene_rows
from vlas_policy.train.scene_pointer import families, first_object, train_scene_pointer


def test_scene_rows_label_the_target_at_home_and_on_the_way(tiny_full_checkpoint):
    proc, vcfg = tiny_full_checkpoint.proc, tiny_full_checkpoint.cfg.vision
    fams = families()
    prompts, pixels, labels = scene_rows(proc, vcfg, 6, 1_600_000_000, "train", ["v1"], 0.0, 0.0,
                                         0, lambda i: fams[i % 3], first_object, previews=2,
                                         preview_steps=30)  # fmt: skip
    assert len(prompts) == len(pixels) == len(labels) >= 12
    assert pixels.shape[1:] == (3, vcfg.image_size, vcfg.image_size)
    assert torch.allclose(labels.sum(1), torch.ones(len(labels)), atol=1e-4)
    assert {p.family for p in prompts} <= set(fams[:3]) and all(p.voice is None for p in prompts)
    # a scene's rows share one prompt; the arm moves, so its frames differ
    first = [i for i in range(1, len(prompts)) if prompts[i] is prompts[i - 1]]
    assert first and any(not torch.equal(pixels[i], pixels[i - 1]) for i in first)


def test_family_hits_count_the_peak_on_the_target_per_family_typed_and_spoken():
    side = 4  # 16 tokens, the static view the top 8
    labels = torch.zeros(3, 16)
    labels[:, 5] = 1.0
    log_attn = torch.full((3, 16), -9.0)
    log_attn[0, 5] = log_attn[1, 6] = log_attn[2, 5] = 0.0
    prompts = [ScenePrompt("t", "", voice, "lift", "red block") for voice in (None, None, "v")]
    got = family_hits(log_attn, labels, prompts, side, ("lift", "push"))
    assert got == {"val_hit_lift_typed": 0.5, "val_hit_lift_spoken": 1.0,
                   "val_hit_push_typed": None, "val_hit_push_spoken": None}  # fmt: skip


def test_training_changes_only_the_query_and_lowers_its_loss(tiny_full_checkpoint, tmp_path):
    src = tiny_full_checkpoint.src
    args = Namespace(src=str(src), speech_store=tmp_path / "speech.h5", out=str(tmp_path / "out"),
                     scenes=10, val_scenes=5, previews=1, preview_steps=30, noise=0.3, spoken=0.0,
                     steps=60, batch_size=8, lr=3e-3, seed=0, threads=1, eval_every=60,
                     ckpt_every=60)  # fmt: skip
    record = train_scene_pointer(args)
    assert record["train_rows"] >= 10 and record["val_rows"] >= 5
    assert record["train_loss_all"] < record["before_train_loss_all"]
    before, after = (
        load_file(src / "model.safetensors"),
        load_file(tmp_path / "out" / "model.safetensors"),
    )
    assert set(before) == set(after)
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert changed == {"pointer.q.weight", "pointer.q.bias"}
    for name in ("scene_pointer.json", "scene_pointer_config.json", "scene_pointer_loss.png"):
        assert (tmp_path / "out" / name).exists()
    saved = json.loads((tmp_path / "out" / "scene_pointer.json").read_text())
    assert any(
        np.isfinite(v) for k, v in saved.items() if k.startswith("val_hit_") and v is not None
    )
    load_checkpoint(tmp_path / "out")

"""Teach a VLAS checkpoint's speech projector to make a spoken instruction act as typed.

    python -m vlas_policy.train.speech_distill --from src/vlas_policy/checkpoints/default \\
        --data data --speech-store runs/speech_distill.h5 --out runs/ft/speech_distill

Stage III saw each demonstration's instruction spoken once, in one training voice and one
phrasing, so on the benchmark's held-out voices and phrasings the spoken instruction acted less
well than the typed one (docs/BENCHMARKS.md). This stage trains only the speech projector (the
MLP from the frozen Whisper states into the LLM), by distillation: the model on a demo step's
own typed prompt is the teacher, the same step with the instruction spoken the student, which
should act, point and read the destination as the teacher does (`distill.distill_loss`). The
spoken instructions are new: per training record `--variants` clips, each a random training
phrasing of the record's stage (with made-up words put in, with probability `--noise`), in a
random training voice, encoded once into `--speech-store`. Nothing else changes, so every
typed instruction runs exactly as before. Scored on the held-out demo records spoken in the
held-out phrasings and held-out voices (which training never hears), before and after: the
action tokens' accuracy and how often the pointer's top token and the destination read the
same as the teacher. The checkpoint goes to --out with speech_distill.json beside it.
An option, not in the default: on validation episodes it lost (src/vlas_policy/EXPERIMENTS.md,
*Spoken instructions taught by the typed ones*).
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from vlas_policy.train.distill import (
    PREFIX_PARTS,
    arguments,
    distill_loss,
    finish,
    held_out_scores,
    start,
)

CONFIG, LOSS, RECORD = (
    "speech_distill_config.json",
    "speech_distill_loss.png",
    "speech_distill.json",
)


def spoken(batch, proc, states: list, knowledge: list[str]):
    """`batch` with each prompt's instruction replaced by Whisper `states` (the suffix kept)."""
    prompts = [proc.prefix(None, s, k) + p[PREFIX_PARTS:] for s, k, p in
               zip(states, knowledge, batch.prompts, strict=True)]  # fmt: skip
    return replace(batch, prompts=prompts)


def utterances(metas: list[dict], split: str, voices: list, variants: int, noise: float,
               seed: int) -> list[list[tuple[str, str]]]:  # fmt: skip
    """Per record, `variants` (text, voice key): random `split` phrasings of its stage, made-up
    words put in with probability `noise`, each in a random voice of `voices`."""
    from sim_bridge.tasks import Task

    from vlas_policy.data.record import stage_phrasing
    from vlas_policy.train.destination import noisy

    rng = np.random.default_rng(seed)
    out = []
    for m in metas:
        task, own = Task.from_dict(m["task"]), m["knowledge_data"]["ownership"]
        mine = []
        for _ in range(variants):
            text = stage_phrasing(task, m["stage"], own, rng, split)
            if rng.random() < noise:
                text = noisy(text, set(), rng, swap=0.0)
            mine.append((text, voices[int(rng.integers(len(voices)))].key))
        out.append(mine)
    return out


def fill_store(store, encoder, said: list[list[tuple[str, str]]]) -> list[list[str]]:
    """`speak_into` for each record's row of `said`: per record, its clip ids."""
    from vlas_policy.train.batches import speak_into

    flat = speak_into(store, encoder, [u for row in said for u in row])
    starts = np.cumsum([0] + [len(row) for row in said])
    return [flat[a:b] for a, b in zip(starts[:-1], starts[1:], strict=True)]


def train_speech_distill(args) -> dict:
    from vlas_speech.voices import sample_voices

    from vlas_policy.model.speech_encoder import SpeechEncoder
    from vlas_policy.train.batches import SpeechStore, encoder_tag
    from vlas_policy.train.loop import train_head

    out, model, proc, steps = start(args, CONFIG)
    projector = model.speech_projector
    projector.requires_grad_(True)
    store = SpeechStore(args.speech_store, encoder_tag(model.cfg.speech))
    encoder = SpeechEncoder(model.cfg.speech)
    train_voices = sample_voices("train", None, seed=args.seed)
    held_voices = sample_voices("held_out", None, seed=args.seed)
    said = utterances(steps.metas["train"], "train", train_voices, args.variants, args.noise,
                      args.seed)  # fmt: skip
    clips = fill_store(store, encoder, said)

    def step_loss(step):
        rng = np.random.default_rng([args.seed, step])
        clean, eps = steps.train_batch(args.batch_size, rng)
        states = [store.get(clips[e][int(rng.integers(args.variants))]) for e in eps]
        return distill_loss(
            model, clean, spoken(clean, proc, states, steps.knowledge("train", eps))
        )

    rng = np.random.default_rng([args.seed, 2**32 - 1])
    val_said = utterances(steps.metas["val"], "held_out", held_voices, 1, 0.0, args.seed + 1)
    val_clips = fill_store(store, encoder, val_said)
    val = []
    for clean, eps in steps.val_batches(args.val_steps, args.batch_size, rng):
        states = [store.get(val_clips[e][0]) for e in eps]
        val.append((clean, spoken(clean, proc, states, steps.knowledge("val", eps))))
    # the own typed prompts do not pass the projector: what they read never changes
    evaluate = held_out_scores(model, val, "spoken_", "own_typed_action_acc")

    before = evaluate()
    print(json.dumps({"before": before}))
    params = list(projector.parameters())
    opt = torch.optim.AdamW(params, lr=args.lr, weight_decay=0.0)
    sizes = {"clips": sum(len(c) for c in clips), "train_records": len(said),
             "train_steps": len(steps.tables["train"]),
             "val_steps": sum(len(c.prompts) for c, _ in val), "train_voices": len(train_voices),
             "held_out_voices": len(held_voices)}  # fmt: skip
    last = train_head(out, model, proc, projector, params, opt, args.steps, args.lr, step_loss,
                      evaluate, args.eval_every, args.ckpt_every, (LOSS, "speech distillation"),
                      sizes)  # fmt: skip
    return finish(args.src, out, (CONFIG, LOSS, RECORD), last, before)


def main(argv=None) -> int:
    ap = arguments(__doc__, lr=3e-4)
    ap.add_argument("--speech-store", type=Path, required=True,
                    help="HDF5 store of the clips' Whisper states (made or extended)")  # fmt: skip
    ap.add_argument("--variants", type=int, default=4, help="new clips per training record")
    ap.add_argument("--noise", type=float, default=0.5, help="share with made-up words put in")
    train_speech_distill(ap.parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())

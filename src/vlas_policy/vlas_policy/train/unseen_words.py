"""Teach a VLAS checkpoint to read past typed words its training never showed, LLM frozen.

    python -m vlas_policy.train.unseen_words --from src/vlas_policy/checkpoints/default \\
        --data data --out runs/ft/unseen_words

The tokenizer is made from the project's text, so a new phrasing's words ("could", "relocate")
fall apart into letters and pieces that no training prompt held; typed, such an instruction
moved the arm less well than the same instruction spoken (src/vlas_policy/EXPERIMENTS.md, *Typed
words the tokenizer never saw*). This stage trains only the input embeddings of the text ids
no training prompt uses (`unseen_ids`: every id of the demos' typed instructions and
knowledge, the training phrasings' words and the objects' and regions' names is frozen), by
distillation: the model on a demo step's own prompt is the teacher, the same model on that
prompt with made-up words put in (`destination.noisy`, no word taken out) the student, which
should act, point and read the destination as the teacher does (KL divergences of the action
logits, the pointer's attention and the destination reading, and the place's distance). A
prompt of known ids alone runs exactly as before, whatever this stage learns. Scored on the
held-out demo records typed in the held-out phrasings (which training never sees), before and
after: the action tokens' accuracy and how often the pointer's top token and the destination
read the same as the teacher on the record's own prompt. The checkpoint (the source's weights,
these rows changed) goes to --out with unseen_words.json (the scores) beside it.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import torch

from vlas_policy.model.processor import MARKERS
from vlas_policy.model.tokenizer import SPECIAL_TOKENS
from vlas_policy.train.distill import (
    arguments,
    distill_loss,
    finish,
    held_out_scores,
    start,
    with_texts,
)

CONFIG, LOSS, RECORD = "unseen_words_config.json", "unseen_words_loss.png", "unseen_words.json"


def known_texts(metas: list[dict], names: list[str]) -> list[str]:
    """What training prompts are made of: the demos' typed instructions and knowledge, every
    training phrasing's words, the objects' and regions' names and the prompt markers."""
    from sim_bridge.tasks import REGION_PHRASES

    from vlas_policy.data.paraphrases import TEMPLATES

    texts = [t for m in metas for t in (m["instruction"], m.get("knowledge") or "") if t]
    for train, _ in TEMPLATES.values():
        texts += [t.replace("{", " ").replace("}", " ") for t in train]
    return texts + list(names) + list(REGION_PHRASES.values()) + list(MARKERS)


def unseen_ids(tok, texts: list[str], n_text: int) -> torch.Tensor:
    """(n_text,) bool: the text ids none of `texts` encodes to. The special ids stay frozen
    (the status tokens `<go>` and `<stop>` are the policy's own, never typed)."""
    seen = torch.zeros(n_text, dtype=torch.bool)
    for t in texts:
        seen[torch.as_tensor(tok.encode(t), dtype=torch.long)] = True
    seen[[tok.token_id(t) for t in SPECIAL_TOKENS]] = True
    return ~seen


def train_unseen_words(args) -> dict:
    from sim_bridge.tasks import Task

    from vlas_policy.data.record import stage_phrasing
    from vlas_policy.train.destination import noisy
    from vlas_policy.train.loop import train_head

    out, model, proc, steps = start(args, CONFIG)
    emb = model.llm.get_input_embeddings()
    emb.weight.requires_grad_(True)
    names = [n for n in model.cfg.vision.pixel_classes or () if n != "other"]
    trainable = torch.zeros(len(emb.weight), dtype=torch.bool)
    metas = steps.metas["train"] + steps.metas["val"]
    trainable[: proc.tok.n_text] = unseen_ids(proc.tok, known_texts(metas, names), proc.tok.n_text)
    emb.weight.register_hook(lambda g: g * trainable[:, None].to(g.dtype))

    def step_loss(step):
        rng = np.random.default_rng([args.seed, step])
        clean, eps = steps.train_batch(args.batch_size, rng)
        texts = [noisy(steps.tables["train"].instruction[e], set(), rng, swap=0.0) for e in eps]
        return distill_loss(
            model, clean, with_texts(clean, proc, texts, steps.knowledge("train", eps))
        )

    rng = np.random.default_rng([args.seed, 2**32 - 1])
    val = []
    for clean, eps in steps.val_batches(args.val_steps, args.batch_size, rng):
        texts = []
        for e in eps:
            m = steps.metas["val"][e]
            texts.append(stage_phrasing(Task.from_dict(m["task"]), m["stage"],
                                        m["knowledge_data"]["ownership"], rng, "held_out"))  # fmt: skip
        val.append((clean, with_texts(clean, proc, texts, steps.knowledge("val", eps))))
    # the own prompts hold known ids only: what they read never changes
    evaluate = held_out_scores(model, val, "", "own_phrasing_action_acc")

    before = evaluate()
    print(json.dumps({"before": before, "trainable_ids": int(trainable.sum())}))
    opt = torch.optim.AdamW([emb.weight], lr=args.lr, weight_decay=0.0)
    sizes = {"trainable_ids": int(trainable.sum()), "text_ids": proc.tok.n_text,
             "train_steps": len(steps.tables["train"]),
             "val_steps": sum(len(c.prompts) for c, _ in val)}  # fmt: skip
    last = train_head(out, model, proc, emb, [emb.weight], opt, args.steps, args.lr, step_loss,
                      evaluate, args.eval_every, args.ckpt_every, (LOSS, "unseen words"), sizes)  # fmt: skip
    return finish(args.src, out, (CONFIG, LOSS, RECORD), last, before)


def main(argv=None) -> int:
    train_unseen_words(arguments(__doc__, lr=3e-3).parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())

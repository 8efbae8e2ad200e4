"""Distillation within one checkpoint: the model on a prompt it knows teaches itself on another.

The stages that train one input path with everything else frozen (the unseen words' embedding
rows, the speech projector) share these: the teacher's outputs on the demo step's own typed
prompt, the student's on the same step with another instruction, and the losses and scores
that compare them (action logits, the pointer's attention, the place and the destination).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F


def kl(teacher_logits: torch.Tensor, student_logits: torch.Tensor) -> torch.Tensor:
    """Mean over rows of KL(teacher || student), both (N, C) logits."""
    t = teacher_logits.float().log_softmax(-1)
    return (t.exp() * (t - student_logits.float().log_softmax(-1))).sum(-1).mean()


PREFIX_PARTS = 3  # VLASProcessor.prefix: the marker, the instruction, the knowledge


def with_texts(batch, proc, texts: list[str], knowledge: list[str]):
    """`batch` with each prompt's instruction text replaced (the suffix kept)."""
    prompts = [proc.prefix(t, None, k) + p[PREFIX_PARTS:] for t, k, p in
               zip(texts, knowledge, batch.prompts, strict=True)]  # fmt: skip
    return replace(batch, prompts=prompts)


def destination_logits(model, batch) -> torch.Tensor | None:
    """The destination reading's logits of each prompt's prefix (None without the head)."""
    if model.destination is None:
        return None
    return model.destination(*model.prefix_features([p[:PREFIX_PARTS] for p in batch.prompts]))


def distill_loss(model, clean, noisy) -> tuple[torch.Tensor, dict]:
    """The student (`noisy` batch) against the teacher (`clean`, no gradient)."""
    with torch.no_grad():
        t, t_dest = model.teacher_forced(clean), destination_logits(model, clean)
    s = model.teacher_forced(noisy)
    parts = {"action_kl": kl(t.logits, s.logits)}
    if t.log_attn is not None:
        parts["pointer_kl"] = kl(t.log_attn, s.log_attn)
    if t.reading is not None:  # in cm
        parts["place_l1"] = F.smooth_l1_loss(100 * s.reading.place.float(),
                                             100 * t.reading.place.float())  # fmt: skip
    if t_dest is not None:
        parts["destination_kl"] = kl(t_dest, destination_logits(model, noisy))
    loss = sum(parts.values())
    return loss, {k: float(v.detach()) for k, v in parts.items()}


@torch.no_grad()
def read(model, batch) -> tuple:
    """What the scores compare of a batch: its teacher-forced outputs, destination logits."""
    return model.teacher_forced(batch), destination_logits(model, batch)


def agreement(model, teacher: tuple, student: tuple) -> dict:
    """How `student` (`read` of the same steps with other instruction texts) acts against the
    gold actions, and points and reads the destination against `teacher` (their own prompts)."""
    (t, t_dest), (s, s_dest) = teacher, student
    act = (s.gold >= model.action_lo) & (s.gold <= model.action_hi)
    out = {"action_acc": float((s.logits.argmax(-1)[act] == s.gold[act]).float().mean())}
    if t.log_attn is not None:
        out["pointer_same"] = float((t.log_attn.argmax(-1) == s.log_attn.argmax(-1)).float().mean())
    if t_dest is not None:
        out["destination_same"] = float((t_dest.argmax(-1) == s_dest.argmax(-1)).float().mean())
    return out


@dataclass
class DemoSteps:
    """The demo steps of a distillation stage, split as train.run splits them: per split the
    step table and its records' metas (in the order of the table's episodes)."""

    proc: object
    tables: dict
    metas: dict

    @classmethod
    def load(cls, demos: Path, model, proc) -> DemoSteps:
        from vlas_policy.data.loader import DemoDataset
        from vlas_policy.train.batches import StepTable
        from vlas_policy.train.run import split

        ds = DemoDataset(demos, successful_only=True)
        parts = dict(zip(("train", "val"), split(list(range(len(ds.metas))), 0), strict=True))
        r, robot = model.cfg.chunk_size, model.cfg.robot
        tables = {name: StepTable.from_episodes((ds[i] for i in idx), r, proc, robot)
                  for name, idx in parts.items()}  # fmt: skip
        return cls(proc, tables, {name: [ds.metas[i] for i in idx] for name, idx in parts.items()})

    def batch(self, name: str, idx, rng: np.random.Generator):
        """Steps `idx` of split `name` with their own typed prompts (the teacher's), and the
        episode of each."""
        from vlas_policy.train.batches import robot_batch

        table = self.tables[name]
        eps = [int(table.episode[j]) for j in idx]
        return robot_batch(table, idx, self.proc, None, 0.0, rng), eps

    def train_batch(self, size: int, rng: np.random.Generator):
        return self.batch("train", rng.integers(len(self.tables["train"]), size=size), rng)

    def val_batches(self, n_steps: int, size: int, rng: np.random.Generator) -> list:
        """Up to `n_steps` random held-out steps, in order, as batches of `size`."""
        n = len(self.tables["val"])
        idx = np.sort(rng.choice(n, min(n, n_steps), replace=False))
        return [self.batch("val", idx[i : i + size], rng) for i in range(0, len(idx), size)]

    def knowledge(self, name: str, eps: list[int]) -> list[str]:
        return [self.tables[name].knowledge[e] for e in eps]


def held_out_scores(model, pairs: list, student: str, own_key: str):
    """`evaluate()` for (teacher batch, student batch) `pairs`: `agreement` averaged, its keys
    prefixed `held_out_<student>`, and the action accuracy on the own prompts as `own_key`.
    The own prompts do not pass what the stage trains, so they are read once."""
    own = [read(model, clean) for clean, _ in pairs]
    own_acc = float(np.mean([agreement(model, o, o)["action_acc"] for o in own]))

    def evaluate() -> dict:
        rows = [agreement(model, o, read(model, s)) for o, (_, s) in zip(own, pairs, strict=True)]
        mine = {f"held_out_{student}{k}": float(np.mean([r[k] for r in rows])) for k in rows[0]}
        return {**mine, own_key: own_acc}

    return evaluate


def finish(src, out: Path, own: tuple[str, str, str], last: dict, before: dict) -> dict:
    """The other stages' documents carried from `src`, and this stage's record (`own`: its
    config, loss curve and record names) with the scores `before` training."""
    from vlas_policy.train.loop import finish_head

    return finish_head(src, out, own, {**last, "before": before})


def arguments(doc: str, lr: float) -> argparse.ArgumentParser:
    """The options every distillation stage takes (`lr` its default learning rate)."""
    from vlas_policy.train.loop import head_arguments

    ap = argparse.ArgumentParser(
        description=doc, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--from", dest="src", required=True, help="VLAS checkpoint")
    ap.add_argument("--data", type=Path, required=True, help="directory with demos/")
    ap.add_argument("--out", required=True)
    ap.add_argument("--val-steps", type=int, default=128, help="held-out demo steps scored")
    head_arguments(ap, steps=800, batch_size=16, lr=lr, eval_every=200, ckpt_every=100)
    return ap


def start(args, config_name: str):
    """loop.frozen_start (seeded threads, `<out>` with the command's arguments, the frozen
    checkpoint) and the demo steps: (out, model, proc, steps)."""
    from vlas_policy.train.loop import frozen_start

    out, model, proc = frozen_start(args, config_name)
    return out, model, proc, DemoSteps.load(args.data / "demos", model, proc)

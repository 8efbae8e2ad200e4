"""Distillation within one checkpoint: the model on a prompt it knows teaches itself on another.

The stages that train one input path with everything else frozen (the unseen words' embedding
rows, the speech projector) share these: the teacher's outputs on the demo step's own typed
prompt, the student's on the same step with another instruction, and the losses and scores
that compare them (action logits, the pointer's attention, the place and the destination).
"""

from __future__ import annotations

from dataclasses import replace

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

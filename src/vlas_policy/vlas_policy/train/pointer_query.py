"""Train the target pointer's query (model/pointer.py, `q`) on typed and spoken prompts.

    python -m vlas_policy.train.pointer_query --from src/vlas_policy/checkpoints/default \\
        --data data --speech-store runs/pointer_speech.h5 --out runs/ft/pointer_query

Spoken, the pointer finds the named object less often than typed (src/vlas_policy/
EXPERIMENTS.md, *Speech against text on 600 scenes*). Its query, one linear map of the
prefix's last hidden state, learnt from the demos' own prompts, on one object per scene.
Here everything else stays frozen (the LLM, the vision tower, the keys) and the query learns
from the grounding frames (train/grounding.py, `data/grounding.npz`: each demo scene at home
and on the way to random objects). In each frame up to `--objects` of the objects the static
view shows are named in turn, "lift <object>" or "pick up my <alias>" with knowledge that
says which object that is (as train/relabel.py draws it), each in a random training phrasing,
spoken with probability `--spoken` in a random training voice. The target is the share of
that object's static-view pixels per token (train/pointer_labels.py). Scored on the frames of
the held-out demo episodes (train.run's split) in held-out phrasings, as many spoken, in
held-out voices; a hit is the most attended token showing the object. The held query (the
jaws closed) is left as it is.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

CONFIG, LOSS, RECORD = "pointer_query_config.json", "pointer_query_loss.png", "pointer_query.json"


@dataclass
class Prompt:
    frame: int  # in data/grounding.npz
    target: str
    text: str
    knowledge: str
    voice: str | None  # spoken in this voice (key), else typed


def frame_objects(static_labels: np.ndarray, min_pixels: int = 4) -> list[str]:
    """The objects (PIXEL_CLASSES past the tray) a static label map shows."""
    from sim_bridge.scene import PIXEL_CLASSES

    counts = np.bincount(np.asarray(static_labels).reshape(-1), minlength=len(PIXEL_CLASSES))
    return [PIXEL_CLASSES[c] for c in range(2, len(PIXEL_CLASSES)) if counts[c] >= min_pixels]


def frame_prompts(labels: np.ndarray, frames: list[int], split: str, voices: list[str],
                  spoken: float, objects: int, seed: int) -> list[Prompt]:  # fmt: skip
    """Per frame up to `objects` of the objects it shows, each named in a random `split`
    phrasing of "lift <object>" or of "pick up my <alias>" with its knowledge (half and
    half), spoken with probability `spoken` in one of `voices`."""
    from voice_rag.knowledge import render_knowledge

    from vlas_policy.data import paraphrases
    from vlas_policy.data.record import stage_values, task_knowledge
    from vlas_policy.train.relabel import lift_task, owner_task

    rng = np.random.default_rng(seed)
    out = []
    for f in frames:
        names = frame_objects(labels[f])
        for obj in rng.permutation(names)[:objects].tolist():
            if rng.random() < 0.5:
                key, values, know = "lift", stage_values(lift_task(obj), 0, {}), ""
            else:
                own = owner_task(obj, names, rng)
                knowledge, aliases = task_knowledge(own, rng, names)
                key, values = "ownership", stage_values(own, 0, aliases)
                know = render_knowledge(knowledge)
            text = paraphrases.render(key, values, rng, split)[0]
            voice = voices[int(rng.integers(len(voices)))] if rng.random() < spoken else None
            out.append(Prompt(f, obj, text, know, voice))
    return out


@torch.no_grad()
def prefix_states(model, proc, prompts: list[Prompt], states: list, batch: int = 64):
    """(N, width) the LLM's last hidden state of each prompt's prefix: the pointer's query."""
    from vlas_policy.train.destination import prefixes

    return torch.cat([model.last_states(prefixes(proc, prompts[i : i + batch],
                                                 states[i : i + batch])).float()
                      for i in range(0, len(prompts), batch)])  # fmt: skip


@torch.no_grad()
def frame_tokens(model, proc, d: dict, frames: list[int], batch: int = 64) -> torch.Tensor:
    """(F, T, width) the vision tokens of each frame, as the pointer attends over them."""
    out = []
    for i in range(0, len(frames), batch):
        pixels = torch.stack([proc.pixels(d["static"][f], d["gripper"][f])
                              for f in frames[i : i + batch]])  # fmt: skip
        out.append(model._modal_tokens(pixels, None)[0].float())
    return torch.cat(out)


def hits(pointer, states, tokens, targets, spoken: np.ndarray, proprio=None) -> dict:
    """How often the most attended token shows the object, and the attention mass on it:
    all, typed and spoken (with `proprio`, the held query where the jaws are shut)."""
    with torch.no_grad():
        attn = pointer.attend(states, tokens, proprio).exp()
    hit = (targets.gather(1, attn.argmax(1, keepdim=True))[:, 0] > 0).numpy()
    mass = (attn * (targets > 0)).sum(1).numpy()
    rows = {"all": np.ones_like(spoken), "typed": ~spoken, "spoken": spoken}
    out = {}
    for k, m in rows.items():
        out[f"val_hit_{k}"] = float(hit[m].mean()) if m.any() else float("nan")
        out[f"val_mass_{k}"] = float(mass[m].mean()) if m.any() else float("nan")
    return out


def train_pointer_query(args) -> dict:
    from vlas_speech.voices import sample_voices

    from vlas_policy.model.speech_encoder import SpeechEncoder
    from vlas_policy.train.batches import SpeechStore, encoder_tag
    from vlas_policy.train.destination import spoken_states
    from vlas_policy.train.loop import finish_head, frozen_start, train_head
    from vlas_policy.train.pointer_labels import pointer_target
    from vlas_policy.train.run import held_out_episodes

    out, model, proc = frozen_start(args, CONFIG)
    if model.pointer is None or model.cfg.vision.instruction_gate:
        raise SystemExit(f"{args.src}: needs a target pointer, and vision tokens that do not "
                         "depend on the instruction (no instruction_gate)")  # fmt: skip
    with np.load(args.data / "grounding.npz") as f:
        d = {k: f[k] for k in ("static", "gripper", "static_labels", "episode")}
    held = held_out_episodes(args.data / "demos", 0)
    episodes = sorted(set(d["episode"].tolist()) - held)
    rng = np.random.default_rng(args.seed)
    if args.scenes:
        episodes = rng.choice(episodes, min(args.scenes, len(episodes)), replace=False)
    chosen = {"train": set(np.asarray(episodes).tolist()), "val": held}
    store = SpeechStore(args.speech_store, encoder_tag(model.cfg.speech))
    encoder = SpeechEncoder(model.cfg.speech)
    sets = {}
    for name, split, n_voices in (("train", "train", None), ("val", "held_out", 60)):
        frames = [f for f in range(len(d["episode"])) if int(d["episode"][f]) in chosen[name]]
        voices = [v.key for v in sample_voices(split, n_voices, seed=args.seed)]
        prompts = frame_prompts(d["static_labels"], frames, split, voices, args.spoken,
                                args.objects, args.seed + len(sets))  # fmt: skip
        at = {f: j for j, f in enumerate(frames)}
        target = torch.from_numpy(np.stack([
            pointer_target(d["static_labels"][p.frame], p.target, model.cfg.vision)
            for p in prompts]))  # fmt: skip
        keep = (target.sum(1) > 0).tolist()  # lost in the stacked image's resize: no label
        prompts = [p for p, k in zip(prompts, keep, strict=True) if k]
        states = prefix_states(model, proc, prompts, spoken_states(prompts, store, encoder))
        sets[name] = (prompts, states, frame_tokens(model, proc, d, frames),
                      torch.tensor([at[p.frame] for p in prompts]), target[keep])  # fmt: skip
    (tr_p, tr_x, tr_v, tr_s, tr_t), (va_p, va_x, va_v, va_s, va_t) = sets["train"], sets["val"]
    va_spoken = np.array([p.voice is not None for p in va_p])
    ptr, q = model.pointer, model.pointer.q
    q.requires_grad_(True)
    params = list(q.parameters())
    opt = torch.optim.AdamW(params, lr=args.lr, weight_decay=0.01)

    def step_loss(step):
        idx = torch.from_numpy(np.random.default_rng([args.seed, step]).choice(
            len(tr_p), args.batch_size))  # fmt: skip
        log_attn = ptr.attend(tr_x[idx], tr_v[tr_s[idx]])
        return -(tr_t[idx] * log_attn).sum(1).mean(), {}

    def evaluate():
        return hits(ptr, va_x, va_v[va_s], va_t, va_spoken)

    before = evaluate()
    print(json.dumps({"before": before}))
    sizes = {"train_prompts": len(tr_p), "val_prompts": len(va_p), "train_frames": len(tr_v),
             "val_frames": len(va_v), "before": before}  # fmt: skip
    last = train_head(out, model, proc, q, params, opt, args.steps, args.lr, step_loss,
                      evaluate, args.eval_every, args.ckpt_every, (LOSS, "pointer query"), sizes)  # fmt: skip
    return finish_head(args.src, out, (CONFIG, LOSS, RECORD), last)


def main(argv=None) -> int:
    from vlas_policy.train.loop import head_arguments

    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--from", dest="src", required=True, help="VLAS checkpoint with a pointer")
    ap.add_argument("--data", type=Path, required=True,
                    help="directory with demos/ and grounding.npz")  # fmt: skip
    ap.add_argument("--speech-store", type=Path, required=True,
                    help="HDF5 cache of the spoken prompts' Whisper states")  # fmt: skip
    ap.add_argument("--out", required=True)
    ap.add_argument("--scenes", type=int, default=500,
                    help="training demo scenes drawn at random (0: all)")  # fmt: skip
    ap.add_argument("--objects", type=int, default=2, help="objects named per frame, at most")
    ap.add_argument("--spoken", type=float, default=0.5, help="share of prompts spoken")
    head_arguments(ap, steps=1500, batch_size=64, lr=3e-4)
    train_pointer_query(ap.parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Train the target pointer's query (model/pointer.py, `q`) on sampled scenes of every family.

    python -m vlas_policy.train.scene_pointer --from src/vlas_policy/checkpoints/default \\
        --speech-store runs/scene_pointer_speech.h5 --out runs/ft/scene_pointer

The query, one linear map of the prefix's last hidden state, learnt from the demos' own
prompts and then from "lift <object>" and "pick up my <alias>" prompts (train/
pointer_query.py). Spoken, on the first frame of a preference task ("bring the pink cup to my
preferred place", with knowledge that names other objects) it found the object in 0.77 of
held-out prompts against 0.97 typed (src/vlas_policy/EXPERIMENTS.md, *Pointer query on
sampled scenes*). Here everything else stays frozen and the query learns from scenes sampled
anew, no demonstrations needed (train/scene_frames.py): every family in turn, the first
stage's instruction in a random training phrasing with the task's knowledge (a random
speaker's where the family needs none, as the cell retrieves one for whoever speaks), made-up words put in with probability `--noise`, a share `--spoken` spoken in a
random training voice; per scene the home frame and `--previews` frames on the way to the
object. The label is the object's share of pixels per vision token. Scored on scenes of
other seeds in held-out phrasings and voices: how often the most attended token of the
static view shows the object, per family, typed and spoken. The held query (the jaws
closed) is left as it is.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

CONFIG, LOSS, RECORD = "scene_pointer_config.json", "scene_pointer_loss.png", "scene_pointer.json"
TRAIN_SEED_BASE = 1_600_000_000  # scene seeds of the training rows: below the evaluation's
VAL_SEED_BASE = 3_300_000_000  # and of the scored rows: above the evaluation episodes' seeds


def families() -> tuple[str, ...]:
    from sim_bridge.tasks import CALVIN_FAMILIES, PERSONAL_FAMILIES

    return (*CALVIN_FAMILIES, *PERSONAL_FAMILIES)


def first_object(task) -> str:
    return task.stages[0].obj


def row_inputs(model, proc, prompts, pixels, store, encoder) -> tuple[torch.Tensor, torch.Tensor]:
    """The rows' (N, width) prefix last states (the query's input) and (N, T, width) frozen
    keys of their frames' vision tokens."""
    from vlas_policy.train.destination import spoken_states
    from vlas_policy.train.pointer_query import prefix_states
    from vlas_policy.train.scene_frames import frame_keys

    states = prefix_states(model, proc, prompts, spoken_states(prompts, store, encoder))
    return states, frame_keys(model, pixels)


def log_attention(model, states: torch.Tensor, keys: torch.Tensor) -> torch.Tensor:
    from vlas_policy.model.pointer import key_scores

    return key_scores(keys, model.pointer.q(states)).log_softmax(-1)


def pointer_loss(model, states, keys, labels) -> torch.Tensor:
    return -(labels * log_attention(model, states, keys)).sum(1).mean()


def train_scene_pointer(args) -> dict:
    from vlas_speech.voices import sample_voices

    from vlas_policy.model.speech_encoder import SpeechEncoder
    from vlas_policy.train.batches import SpeechStore, encoder_tag
    from vlas_policy.train.loop import finish_head, frozen_start, train_head
    from vlas_policy.train.scene_frames import family_hits, scene_rows

    out, model, proc = frozen_start(args, CONFIG)
    if model.pointer is None or model.cfg.vision.instruction_gate:
        raise SystemExit(f"{args.src}: needs a target pointer, and vision tokens that do not "
                         "depend on the instruction (no instruction_gate)")  # fmt: skip
    store = SpeechStore(args.speech_store, encoder_tag(model.cfg.speech))
    encoder = SpeechEncoder(model.cfg.speech)
    vcfg, fams = model.cfg.vision, families()
    sets = {}
    for name, base, split, noise in (("train", TRAIN_SEED_BASE, "train", args.noise),
                                     ("val", VAL_SEED_BASE, "held_out", 0.0)):  # fmt: skip
        voices = [v.key for v in sample_voices(split, 60, seed=args.seed)]
        n = args.scenes if name == "train" else args.val_scenes
        prompts, pixels, labels = scene_rows(
            proc, vcfg, n, base, split, voices, args.spoken, noise, args.seed + len(sets),
            lambda i: fams[i % len(fams)], first_object, 0.0, args.previews, args.preview_steps)  # fmt: skip
        sets[name] = prompts, labels, row_inputs(model, proc, prompts, pixels, store, encoder)
    (tr_p, tr_y, tr_x), (va_p, va_y, va_x) = sets["train"], sets["val"]
    q = model.pointer.q
    q.requires_grad_(True)
    params = list(q.parameters())
    opt = torch.optim.AdamW(params, lr=args.lr, weight_decay=0.01)

    def step_loss(step):
        idx = torch.from_numpy(np.random.default_rng([args.seed, step]).choice(
            len(tr_p), args.batch_size))  # fmt: skip
        return pointer_loss(model, *(x[idx] for x in tr_x), tr_y[idx]), {}

    def evaluate():
        with torch.no_grad():
            got = family_hits(log_attention(model, *va_x), va_y, va_p, vcfg.token_side, fams)
            got["val_loss"] = float(pointer_loss(model, *va_x, va_y))
            got["train_loss_all"] = float(pointer_loss(model, *tr_x, tr_y))
        return got

    before = {f"before_{k}": v for k, v in evaluate().items()}
    sizes = {"train_rows": len(tr_p), "val_rows": len(va_p), **before}
    last = train_head(out, model, proc, q, params, opt, args.steps, args.lr, step_loss,
                      evaluate, args.eval_every, args.ckpt_every, (LOSS, "pointer query"), sizes)  # fmt: skip
    return finish_head(args.src, out, (CONFIG, LOSS, RECORD), last)


def main(argv=None) -> int:
    from vlas_policy.train.loop import head_arguments

    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--from", dest="src", required=True, help="VLAS checkpoint with a pointer")
    ap.add_argument("--speech-store", type=Path, required=True,
                    help="HDF5 cache of the spoken instructions' Whisper states")  # fmt: skip
    ap.add_argument("--out", required=True)
    ap.add_argument("--scenes", type=int, default=4000, help="training scenes sampled")
    ap.add_argument("--val-scenes", type=int, default=600, help="scored scenes sampled")
    ap.add_argument("--previews", type=int, default=1,
                    help="frames per scene on the way to the object, past the home frame")  # fmt: skip
    ap.add_argument("--preview-steps", type=int, default=40,
                    help="expert steps of a preview, at most")  # fmt: skip
    ap.add_argument("--noise", type=float, default=0.3,
                    help="share of training prompts with words made up and put in")  # fmt: skip
    ap.add_argument("--spoken", type=float, default=0.5, help="share of instructions spoken")
    head_arguments(ap, steps=2000, batch_size=64, lr=3e-4)
    train_scene_pointer(ap.parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())

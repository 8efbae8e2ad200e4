"""Train the goal query (model/destination.py GoalQuery) of a VLAS checkpoint, the rest frozen.

    python -m vlas_policy.train.goal_query --from src/vlas_policy/checkpoints/default \\
        --speech-store runs/goal_speech.h5 --out runs/ft/goal_query

No demonstrations are needed: the rows are the first frames of freshly sampled scenes, the arm
at home, as the policy sees them when an instruction comes. Every other scene has a task of a
family whose first stage puts its object onto something the camera shows (a stack: the
block to stack on; a tray stage of place_tray or two_stage: the tray), the others one of
the rest (a lift, a push, a turn, a region), which name no object to put it on. Each
instruction is in a random training phrasing (data/paraphrases.py) with the task's knowledge
(a random speaker's where the family needs none: the cell retrieves one for whoever speaks,
and with one a turn was read as naming an object to put it on), none in a share `--bare`,
with probability `--noise` some words made up and put in
(train/destination.py `noisy`, never an object's name), and a share `--spoken` spoken in a
random training voice (encoded by the frozen Whisper into `--speech-store`, once). The
labels: the goal's share of pixels per vision token (the sim's label map, as the target
pointer's), for the cross entropy of the query's attention over the frozen keys, and
whether the goal is an object (a stack), for the binary cross entropy of the query's
logit. Scored on scenes of other seeds in held-out phrasings and held-out voices: how often
the most attended token of the static view shows the goal, and how often the logit is
right, per family, typed and spoken. The checkpoint (the source's weights, the goal query
on) goes to --out with goal_query.json (the scores) and the run's arguments beside it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

CONFIG, LOSS, RECORD = "goal_query_config.json", "goal_query_loss.png", "goal_query.json"
GOAL_FAMILIES = ("stack", "place_tray", "two_stage")  # first stages that put it onto a goal
OTHER_FAMILIES = ("lift", "push", "rotate", "place_region", "ownership", "preference", "compound")
TRAIN_SEED_BASE = 1_500_000_000  # scene seeds of the training rows: below the evaluation's
VAL_SEED_BASE = 3_100_000_000  # and of the scored rows: above the evaluation episodes' seeds


def goal_of(task) -> str | None:
    """The pixel class the first stage puts its object onto; None where it is no object."""
    stage = task.stages[0]
    return {"stack": stage.target, "place_tray": "tray"}.get(stage.primitive)


def family_of(i: int) -> str:
    """Row i's family: every other one of GOAL_FAMILIES, in turn, the others of OTHER_FAMILIES."""
    pool = GOAL_FAMILIES if i % 2 == 0 else OTHER_FAMILIES
    return pool[(i // 2) % len(pool)]


def names_object(prompts) -> torch.Tensor:
    """(N,) bool: each row's first stage puts its object onto another object (a stack)."""
    return torch.tensor([p.target not in (None, "tray") for p in prompts])


@torch.no_grad()
def row_inputs(model, proc, prompts, pixels, store, encoder, batch: int = 64):
    """The rows' (N, T', 2 width) prefix features, (N, T') mask, (N, width) held queries of
    their last states and (N, T, width) frozen keys of their frames' vision tokens."""
    from vlas_policy.train.destination import features, prefixes, spoken_states
    from vlas_policy.train.scene_frames import frame_keys

    states = spoken_states(prompts, store, encoder)
    feats, mask = features(model, proc, prompts, states, batch)
    parts = prefixes(proc, prompts, states)
    held = [model.pointer.held_q(model.last_states(parts[i : i + batch])).float()
            for i in range(0, len(parts), batch)]  # fmt: skip
    return feats, mask, torch.cat(held), frame_keys(model, pixels, batch)


def readings(model, feats, mask, held, keys) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, T) the goal query's log attention over the keys (GoalQuery on the held query) and
    (N,) its logit that an object to put the held one on is named."""
    from vlas_policy.model.pointer import key_scores

    delta, named = model.goal_query(feats, mask)
    return key_scores(keys, held + delta).log_softmax(-1), named


def goal_loss(model, inputs, labels: torch.Tensor, named: torch.Tensor) -> torch.Tensor:
    """The cross entropy of the attention to the labels (on rows with a goal) plus the binary
    cross entropy of the logit to `named`."""
    log_attn, logit = readings(model, *inputs)
    has = labels.sum(1) > 0
    attend = -(labels[has] * log_attn[has]).sum(1).mean() if has.any() else log_attn.sum() * 0
    return attend + F.binary_cross_entropy_with_logits(logit, named.float())


def scores(model, inputs, labels: torch.Tensor, prompts, side: int) -> dict:
    """The loss and, per family, typed and spoken, the share of rows whose most attended
    token of the static view shows the goal (GOAL_FAMILIES) and whose logit is right about
    an object named (all)."""
    from vlas_policy.train.scene_frames import family_hits, per_family

    is_named = names_object(prompts)
    with torch.no_grad():
        loss = goal_loss(model, inputs, labels, is_named)
        log_attn, logit = readings(model, *inputs)
    right = ((logit > 0) == is_named).numpy()
    return {
        "val_loss": float(loss),
        **family_hits(log_attn, labels, prompts, side, GOAL_FAMILIES),
        **per_family(right, prompts, (*GOAL_FAMILIES, *OTHER_FAMILIES), "val_named_right"),
    }


def train_goal_query(args) -> dict:
    from vlas_speech.voices import sample_voices

    from vlas_policy.model.speech_encoder import SpeechEncoder
    from vlas_policy.train.batches import SpeechStore, encoder_tag
    from vlas_policy.train.loop import finish_head, frozen_start, train_head
    from vlas_policy.train.scene_frames import scene_rows

    out, model, proc = frozen_start(args, CONFIG)
    model.enable_goal_query()
    store = SpeechStore(args.speech_store, encoder_tag(model.cfg.speech))
    encoder = SpeechEncoder(model.cfg.speech)
    vcfg = model.cfg.vision
    sets = {}
    for name, base, split, noise in (("train", TRAIN_SEED_BASE, "train", args.noise),
                                     ("val", VAL_SEED_BASE, "held_out", 0.0)):  # fmt: skip
        voices = [v.key for v in sample_voices(split, 60, seed=args.seed)]
        n = args.scenes if name == "train" else args.val_scenes
        prompts, pixels, labels = scene_rows(proc, vcfg, n, base, split, voices, args.spoken,
                                             noise, args.seed + len(sets), family_of, goal_of,
                                             args.bare)  # fmt: skip
        sets[name] = prompts, labels, row_inputs(model, proc, prompts, pixels, store, encoder)
    (tr_p, tr_y, tr_x), (va_p, va_y, va_x) = sets["train"], sets["val"]
    tr_named = names_object(tr_p)
    head = model.goal_query
    head.requires_grad_(True)
    params = list(head.parameters())
    opt = torch.optim.AdamW(params, lr=args.lr, weight_decay=0.01)

    def step_loss(step):
        idx = torch.from_numpy(np.random.default_rng([args.seed, step]).choice(
            len(tr_p), args.batch_size))  # fmt: skip
        return goal_loss(model, [x[idx] for x in tr_x], tr_y[idx], tr_named[idx]), {}

    def evaluate():
        head.eval()
        got = scores(model, va_x, va_y, va_p, vcfg.token_side)
        with torch.no_grad():
            got["train_loss_all"] = float(goal_loss(model, tr_x, tr_y, tr_named))
        head.train()
        return got

    before = {f"before_{k}": v for k, v in evaluate().items()}
    sizes = {"train_rows": len(tr_p), "val_rows": len(va_p), **before}
    last = train_head(out, model, proc, head, params, opt, args.steps, args.lr, step_loss,
                      evaluate, args.eval_every, args.ckpt_every, (LOSS, "goal query"), sizes)  # fmt: skip
    return finish_head(args.src, out, (CONFIG, LOSS, RECORD), last)


def main(argv=None) -> int:
    from vlas_policy.train.loop import head_arguments

    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--from", dest="src", required=True,
                    help="VLAS checkpoint with the destination reading")  # fmt: skip
    ap.add_argument("--speech-store", type=Path, required=True,
                    help="HDF5 cache of the spoken instructions' Whisper states")  # fmt: skip
    ap.add_argument("--out", required=True)
    ap.add_argument("--scenes", type=int, default=6000, help="training scenes sampled")
    ap.add_argument("--val-scenes", type=int, default=800, help="scored scenes sampled")
    ap.add_argument("--noise", type=float, default=0.3,
                    help="share of training prompts with words made up and put in")  # fmt: skip
    ap.add_argument("--spoken", type=float, default=0.5, help="share of instructions spoken")
    ap.add_argument("--bare", type=float, default=0.2,
                    help="share of prompts with no knowledge (the rest have a speaker's)")  # fmt: skip
    head_arguments(ap, steps=3000, batch_size=64, lr=1e-3)
    train_goal_query(ap.parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())

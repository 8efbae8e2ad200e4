"""Train the destination reading (model/destination.py) of a VLAS checkpoint, LLM frozen.

    python -m vlas_policy.train.destination --from src/vlas_policy/checkpoints/default \\
        --data data --speech-store runs/destination_speech.h5 --out runs/ft/destination

The prompts are the demos' own, re-rendered: per training record, `--variants` times a
random training phrasing of its stage (data/paraphrases.py, with the data generator's slot
values), a random region where the stage names one, a random preferred region
in the knowledge (so the region and the scene are independent, and the instruction's
region must beat the knowledge's; for a stage that goes "where i like", with probability
`--unknown` no preferred region at all, labelled `none`: nothing says where, so the head
must not guess one), with probability `--noise` some words (a share `--swap`), never a
class's name, made up anew and a few made-up words put in (a new phrasing's words are ones
the tokenizer has never seen and fall apart into letters), and a share `--spoken` (half) of
them spoken in the record's training voice, or with `--train-voices N` in one of N training
voices drawn at random (encoded by the frozen Whisper into `--speech-store`, once; 0 for a
text-only VLA). The label is the region the stage's object goes to, the tray (a tray
stage's; model/destination.py's TRAY), or `none`. Scored on
the held-out records (train.run's split) in held-out phrasings, as many spoken, in held-out
voices, and the source checkpoint's own head on the same prompts (`before`, where it has the
same classes). Each class's release point is the mean TCP where the training demonstrations
let go in it (`--source-places`: the source head's where it has the class, so that only the
reading changes). The checkpoint
(the source's weights and the head) goes to --out with destination.json (the scores) and
the run's arguments beside it.
"""

from __future__ import annotations

import argparse
import copy
import string
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from vlas_policy.model.destination import TRAY

CONFIG, LOSS, RECORD = "destination_config.json", "destination_loss.png", "destination.json"


@dataclass
class Prompt:
    text: str
    knowledge: str
    label: int  # index into the classes (classes_of); len(classes): none
    voice: str | None  # spoken in this voice (key), else typed
    unknown: bool = False  # "where i like" with no preferred region known: label none


def classes_of(metas: list[dict]) -> list[str]:
    """The head's classes: the regions the demo records' stages name, sorted, then the tray
    where a record's stage puts its object on it."""
    stages = [m["task"]["stages"][m["stage"]] for m in metas]
    regions = sorted({s["target"] for s in stages if s["primitive"] == "place_region"})
    return regions + ([TRAY] if any(s["primitive"] == "place_tray" for s in stages) else [])


def noisy(text: str, keep: set[str], rng: np.random.Generator, swap: float = 0.2) -> str:
    """`text` with each word not in `keep` made up anew with probability `swap`, and one or
    two made-up words put in between its words."""

    def made_up() -> str:
        return "".join(rng.choice(list(string.ascii_lowercase), int(rng.integers(3, 9))))

    words = [w if w in keep or rng.random() >= swap else made_up() for w in text.split()]
    for _ in range(int(rng.integers(1, 3))):
        words.insert(int(rng.integers(len(words) + 1)), made_up())
    return " ".join(words)


def variant(meta: dict, classes: list[str], rng: np.random.Generator, split: str,
            noise: float, unknown: float = 0.0,
            swap: float = 0.2) -> tuple[str, str, int, bool]:  # fmt: skip
    """A re-rendered (instruction, knowledge, label, unknown) of a demo record's stage, the
    label an index into `classes` (len(classes): none)."""
    from sim_bridge.tasks import Task
    from voice_rag.knowledge import Knowledge, render_knowledge

    from vlas_policy.data.record import stage_phrasing

    task, i = copy.deepcopy(meta["task"]), meta["stage"]
    regions = [c for c in classes if c != TRAY]
    know = copy.deepcopy(meta["knowledge_data"])
    prefs = [p for p in know["preferences"] if p["key"] != "place"]
    liked = None
    if len(prefs) < len(know["preferences"]) or rng.random() < 0.5:
        liked = regions[int(rng.integers(len(regions)))]
        prefs.append({"key": "place", "value": liked})
    know["preferences"] = prefs
    stage, label, unknown_place = task["stages"][i], len(classes), False
    if stage["primitive"] == "place_tray" and TRAY in classes:
        label = classes.index(TRAY)
    if stage["primitive"] == "place_region":
        if "prefers_region" in task["knowledge"] and rng.random() < unknown:
            know["preferences"] = [p for p in know["preferences"] if p["key"] != "place"]
            unknown_place = True  # the instruction defers to a preference nobody stated
        elif "prefers_region" in task["knowledge"]:  # "where i like": the knowledge says
            if liked is None:
                liked = regions[int(rng.integers(len(regions)))]
                know["preferences"].append({"key": "place", "value": liked})
            task["knowledge"]["prefers_region"] = stage["target"] = liked
        else:
            stage["target"] = regions[int(rng.integers(len(regions)))]
        label = len(classes) if unknown_place else classes.index(stage["target"])
    text = stage_phrasing(Task.from_dict(task), i, know["ownership"], rng, split)
    if rng.random() < noise:
        text = noisy(text, set(classes), rng, swap)
    return text, render_knowledge(Knowledge.from_dict(know)), label, unknown_place


def prompts_of(metas: list[dict], classes: list[str], variants: int, split: str,
               voices: list[str] | None, noise: float, seed: int,
               unknown: float = 0.0, spoken: float = 0.5,
               swap: float = 0.2) -> list[Prompt]:  # fmt: skip
    """`variants` prompts per record, a share `spoken` of them spoken: in the record's voice,
    or one of `voices`."""
    rng = np.random.default_rng(seed)
    out = []
    for m in metas:
        for _ in range(variants):
            text, know, label, unknown_place = variant(m, classes, rng, split, noise, unknown,
                                                       swap)  # fmt: skip
            voice = None
            if rng.random() < spoken:
                voice = m["voice"] if voices is None else voices[int(rng.integers(len(voices)))]
            out.append(Prompt(text, know, label, voice, unknown_place))
    return out


def spoken_states(prompts: list[Prompt], store, encoder) -> list[np.ndarray | None]:
    """The Whisper states of each spoken prompt (None for typed), through `store` (neither it
    nor `encoder` is touched where no prompt is spoken)."""
    from vlas_policy.train.batches import speak_into

    spoken = [(p.text, p.voice) for p in prompts if p.voice is not None]
    if not spoken:
        return [None] * len(prompts)
    clips = iter(speak_into(store, encoder, spoken))
    return [None if p.voice is None else store.get(next(clips)) for p in prompts]


def prefixes(proc, prompts: list, states: list) -> list:
    """The prefix parts of each prompt (anything with text and knowledge): its Whisper
    states where `states` has them, else its text."""
    return [proc.prefix(None if s is not None else p.text, s, p.knowledge)
            for p, s in zip(prompts, states, strict=True)]  # fmt: skip


@torch.no_grad()
def features(model, proc, prompts: list[Prompt], states: list, batch: int = 64):
    """(N, T, 2 width) padded prefix features and (N, T) mask of the prompts."""
    feats, masks = [], []
    for i in range(0, len(prompts), batch):
        f, m = model.prefix_features(prefixes(proc, prompts[i : i + batch], states[i : i + batch]))
        feats.append(f.float())
        masks.append(m)
    n = max(f.shape[1] for f in feats)
    return (torch.cat([F.pad(f, (0, 0, 0, n - f.shape[1])) for f in feats]),
            torch.cat([F.pad(m, (0, n - m.shape[1])) for m in masks]))  # fmt: skip


def release_places(ds, records: list[int], classes: list[str]) -> np.ndarray:
    """(K, 3) per class (a region or the tray) the mean TCP (m) where the demonstrations'
    jaws open last."""
    sums, counts = np.zeros((len(classes), 3)), np.zeros(len(classes))
    for j in records:
        meta = ds.meta(j)
        stage = meta["task"]["stages"][meta["stage"]]
        name = {"place_region": stage["target"], "place_tray": TRAY}.get(stage["primitive"])
        if name not in classes:
            continue
        arrays = ds.record(j, names=("actions", "tcp_pose")).arrays
        grip = arrays["actions"][:, 6]
        opens = np.flatnonzero((grip[1:] > 0) & (grip[:-1] <= 0)) + 1
        if len(opens):
            k = classes.index(name)
            sums[k] += arrays["tcp_pose"][opens[-1], :3]
            counts[k] += 1
    if (counts == 0).any():
        raise SystemExit(
            f"no release seen in {[r for r, c in zip(classes, counts, strict=True) if not c]}"
        )
    return sums / counts[:, None]


def scores(head, feats, mask, prompts: list[Prompt], classes: list[str]) -> dict:
    """Accuracy of the head on the prompts: all, typed, spoken; on region (the tray's too),
    tray and none rows."""
    with torch.no_grad():
        got = torch.cat([head(feats[i : i + 256], mask[i : i + 256]).argmax(1)
                         for i in range(0, len(feats), 256)]).numpy()  # fmt: skip
    label = np.array([p.label for p in prompts])
    spoken = np.array([p.voice is not None for p in prompts])
    unknown = np.array([p.unknown for p in prompts])
    ok, region = got == label, label < len(classes)
    tray = label == (classes.index(TRAY) if TRAY in classes else -1)
    rows = {"all": ok, "typed": ok[~spoken], "spoken": ok[spoken],
            "region_typed": ok[region & ~spoken], "region_spoken": ok[region & spoken],
            "tray": ok[tray], "none": ok[~region], "unknown_place": ok[unknown]}  # fmt: skip
    return {f"val_acc_{k}": float(v.mean()) if len(v) else float("nan") for k, v in rows.items()}


def train_destination(args) -> dict:
    from vlas_speech.voices import sample_voices

    from vlas_policy.data.loader import DemoDataset
    from vlas_policy.model.speech_encoder import SpeechEncoder
    from vlas_policy.train.batches import SpeechStore, encoder_tag
    from vlas_policy.train.loop import finish_head, frozen_start, train_head
    from vlas_policy.train.run import split

    out, model, proc = frozen_start(args, CONFIG)
    ds = DemoDataset(args.data / "demos", successful_only=True)
    train_i, val_i = split(list(range(len(ds.metas))), 0)  # train.run's split
    classes = classes_of([ds.metas[j] for j in train_i])  # each with releases to learn from
    source_head, source_classes = model.destination, list(model.cfg.destination_regions)
    if args.source_places and source_head is None:
        raise SystemExit(f"--source-places: {args.src} reads no destination")
    model.enable_destination(classes)
    head = model.destination
    kept = {n: source_head.places[source_classes.index(n)].numpy() for n in classes
            if args.source_places and n in source_classes}  # the source's own  # fmt: skip
    new = [n for n in classes if n not in kept]  # the demonstrations' releases read for these
    kept.update(zip(new, release_places(ds, train_i, new), strict=True))
    head.places.copy_(torch.as_tensor(np.stack([kept[n] for n in classes]), dtype=torch.float32))
    if source_classes != classes:  # scored on the same held-out prompts where it reads these
        source_head = None
    store = SpeechStore(args.speech_store, encoder_tag(model.cfg.speech))
    encoder = SpeechEncoder(model.cfg.speech)
    held_voices = [v.key for v in sample_voices("held_out", 60, seed=args.seed)]
    train_voices = None  # each record's own
    if args.train_voices:
        train_voices = [v.key for v in sample_voices("train", args.train_voices, seed=args.seed)]
    sets = {}
    for name, idx, phrasings, voices, n, noise in (
        ("train", train_i, "train", train_voices, args.variants, args.noise),
        ("val", val_i, "held_out", held_voices, args.val_variants, 0.0),
    ):
        prompts = prompts_of([ds.metas[j] for j in idx], classes, n, phrasings, voices, noise,
                             args.seed + len(sets), args.unknown, args.spoken,
                             args.swap)  # fmt: skip
        sets[name] = (
            prompts,
            *features(model, proc, prompts, spoken_states(prompts, store, encoder)),
        )
    (tr_p, tr_x, tr_m), (va_p, va_x, va_m) = sets["train"], sets["val"]
    labels = torch.tensor([p.label for p in tr_p])
    params = list(head.parameters())
    opt = torch.optim.AdamW(params, lr=args.lr, weight_decay=0.01)

    def step_loss(step):
        idx = torch.from_numpy(np.random.default_rng([args.seed, step]).choice(
            len(tr_p), args.batch_size))  # fmt: skip
        return F.cross_entropy(head(tr_x[idx], tr_m[idx]), labels[idx]), {}

    def evaluate():
        head.eval()
        out = scores(head, va_x, va_m, va_p, classes)
        head.train()
        return out

    sizes = {"train_prompts": len(tr_p), "val_prompts": len(va_p), "regions": classes}
    if source_head is not None:
        sizes["before"] = scores(source_head.eval(), va_x, va_m, va_p, classes)
    last = train_head(out, model, proc, head, params, opt, args.steps, args.lr, step_loss,
                      evaluate, args.eval_every, args.ckpt_every, (LOSS, "destination"), sizes)  # fmt: skip
    return finish_head(args.src, out, (CONFIG, LOSS, RECORD),
                       {**last, "places": head.places.tolist()})  # fmt: skip


def main(argv=None) -> int:
    from vlas_policy.train.loop import head_arguments

    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--from", dest="src", required=True, help="VLAS checkpoint, held pointer")
    ap.add_argument("--data", type=Path, required=True, help="directory with demos/")
    ap.add_argument("--speech-store", type=Path, required=True,
                    help="HDF5 cache of the spoken prompts' Whisper states")  # fmt: skip
    ap.add_argument("--out", required=True)
    ap.add_argument("--variants", type=int, default=10, help="prompts per training record")
    ap.add_argument("--val-variants", type=int, default=6, help="prompts per held-out record")
    ap.add_argument("--noise", type=float, default=0.5,
                    help="share of training prompts with words made up and put in")  # fmt: skip
    ap.add_argument("--swap", type=float, default=0.2,
                    help="in those, the share of words (never a region's name) made up anew")  # fmt: skip
    ap.add_argument("--unknown", type=float, default=0.25,
                    help='share of "where i like" prompts with no preferred region (none)')  # fmt: skip
    ap.add_argument("--spoken", type=float, default=0.5,
                    help="share of prompts spoken (0: a text-only VLA)")  # fmt: skip
    ap.add_argument("--train-voices", type=int, default=0,
                    help="speak the training prompts in this many random training voices (0: "
                         "each in its record's voice)")  # fmt: skip
    ap.add_argument("--source-places", action="store_true",
                    help="keep the source head's release points, not those of these demos")  # fmt: skip
    head_arguments(ap, steps=1500, batch_size=64, lr=1e-3)
    train_destination(ap.parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Where the held pointer fails: its rows per family, and whether the prefix names the region.

    python bench/probe_held_pointer.py --vlas runs/ft/held_place [--split train] [--regions]

Per family, on the held rows (jaws closed, a pointer label: train/held_place.held_rows) of the
held-out demo episodes (train.run's split; `--split train`: every 8th training episode), all
spoken and all typed: how often the most attended token is on the release point's label
(`hit`) and the place head's distance to the release point (m). With `--regions`: is the
region a place_region stage names readable from the LLM's last hidden states of the prefix?
A ridge probe (5 classes) from the state at the prefix's end (the pointer's query), from their
mean, and from the state right after the instruction, on typed prefixes whose region was
swapped for each of the five (in the instruction for place_region, in the knowledge's "i
like things put on the ..." for the personal families), fitted on two thirds of the
episodes and scored on the rest.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import numpy as np


def family_scores(model, proc, corpus, episodes: list[int], labels, store) -> dict:
    """family -> {modality: (rows, hit, place error m)} on the held rows of `episodes`."""
    import torch
    from vlas_policy.train.batches import StepTable
    from vlas_policy.train.held_place import held_rows, pointed, row_states, row_views
    from vlas_policy.train.pointer_labels import episode_targets

    cfg = model.cfg
    table = StepTable.from_episodes((corpus.episodes[i] for i in episodes), cfg.chunk_size, proc,
                                    cfg.robot, lambda ep: episode_targets(ep, labels, cfg))  # fmt: skip
    rows = held_rows(table, proc, model)
    fam = np.array([corpus.episodes[i].meta["family"] for i in episodes])[table.episode[rows]]
    out: dict = {}
    views = row_views(table, rows, proc, model)  # the same for both modalities
    for modality, spoken in (("text", 0.0), ("speech", 1.0)):
        inp = {**views, "state": row_states(table, rows, proc, model, store, spoken, 0)}
        attn, _, _, place = pointed(model, inp)
        hit = (inp["target"].gather(1, attn.argmax(1, keepdim=True))[:, 0] > 0).numpy()
        err = torch.linalg.norm(place - inp["place"], dim=1).numpy()
        for f in np.unique(fam):
            m = fam == f
            out.setdefault(f, {})[modality] = (int(m.sum()), hit[m].mean(), np.nanmean(err[m]))
    return out


def region_prefixes(corpus) -> list[tuple[int, str, str, str, str]]:
    """(episode, where the region is named, region, instruction, knowledge), five per stage."""
    from sim_bridge.tasks import REGION_PHRASES

    out = []
    for i, ep in enumerate(corpus.episodes):
        stage = ep.meta["task"]["stages"][ep.meta.get("stage", 0)]
        if stage["primitive"] != "place_region":
            continue
        know, phrase = ep.knowledge or "", REGION_PHRASES[stage["target"]]
        liked = re.search(r"i like things put on the (\w+)", know)
        for region, words in REGION_PHRASES.items():
            if ep.meta["family"] == "place_region" and phrase in ep.instruction:
                out.append((i, "instruction", region, ep.instruction.replace(phrase, words), know))
            elif ep.meta["family"] != "place_region" and liked:
                swapped = know.replace(liked.group(0), f"i like things put on the {region}")
                out.append((i, "knowledge", region, ep.instruction, swapped))
    return out


def region_probe(model, proc, corpus, lam: float = 1.0) -> dict:
    """state -> {where named: held-out accuracy} of the ridge probe (module doc)."""
    import torch
    from sim_bridge.tasks import REGION_PHRASES

    regions = list(REGION_PHRASES)
    rows = region_prefixes(corpus)
    feats: dict[str, list] = {"prefix end": [], "mean": [], "after the instruction": []}
    with torch.no_grad():
        for _, _, _, instruction, know in rows:
            parts = proc.prefix(instruction, None, know)
            emb = model.embed_parts(parts, None, None)[None]
            h = model.llm.model(inputs_embeds=emb).last_hidden_state[0].float().numpy()
            feats["prefix end"].append(h[-1])
            feats["mean"].append(h.mean(0))
            feats["after the instruction"].append(h[sum(len(p.value) for p in parts[:2]) - 1])
    y = np.array([regions.index(r[2]) for r in rows])
    named = np.array([r[1] for r in rows])
    groups = np.unique([r[0] for r in rows])
    held = set(np.random.default_rng(0).choice(groups, len(groups) // 3, replace=False))
    val = np.array([r[0] in held for r in rows])
    onehot = np.eye(len(regions))[y] - 1 / len(regions)
    out = {}
    for name, f in feats.items():
        x = np.stack(f)
        x = (x - x[~val].mean(0)) / (x[~val].std(0) + 1e-6)
        w = np.linalg.solve(
            x[~val].T @ x[~val] + lam * np.eye(x.shape[1]), x[~val].T @ onehot[~val]
        )
        right = np.argmax(x @ w, 1) == y
        out[name] = {
            n: float(right[val & (named == n)].mean()) for n in ("instruction", "knowledge")
        }
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vlas", required=True, help="a VLAS checkpoint with the held pointer")
    ap.add_argument("--data", type=Path, default=Path("data"))
    ap.add_argument("--pointer-labels", type=Path, default=Path("data/grounding.npz"))
    ap.add_argument("--speech-store", type=Path, default=Path("runs/speech_states.h5"))
    ap.add_argument("--split", choices=("held_out", "train"), default="held_out")
    ap.add_argument("--regions", action="store_true", help="also the region word probe")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)

    import torch
    from vlas_policy.model.checkpoint import load_checkpoint
    from vlas_policy.train.batches import SpeechStore, encoder_tag
    from vlas_policy.train.pointer_labels import home_label_maps
    from vlas_policy.train.run import Corpus, split

    torch.set_num_threads(a.threads)
    model, proc = load_checkpoint(a.vlas)
    if not model.cfg.held_pointer:
        raise SystemExit(f"{a.vlas} has no held pointer")
    corpus = Corpus.from_dir(a.data, {"demos"})
    train_i, val_i = split(list(range(len(corpus.episodes))), 0)
    episodes = val_i if a.split == "held_out" else train_i[::8]
    store = SpeechStore(a.speech_store, encoder_tag(model.cfg.speech))
    scores = family_scores(model, proc, corpus, episodes, home_label_maps(a.pointer_labels), store)
    print(f"{a.vlas}: held rows of {len(episodes)} {a.split} episodes")
    print(
        f"{'family':14s}{'rows':>6s}  {'hit text':>9s} {'speech':>7s}  {'err m text':>11s} {'speech':>7s}"
    )
    for f, s in scores.items():
        print(f"{f:14s}{s['text'][0]:6d}  {s['text'][1]:9.2f} {s['speech'][1]:7.2f}  "
              f"{s['text'][2]:11.3f} {s['speech'][2]:7.3f}")  # fmt: skip
    if a.regions:
        print(
            "region word probe, held-out accuracy (chance 0.20), named in the instruction / knowledge:"
        )
        for name, acc in region_probe(model, proc, corpus).items():
            print(f"  {name:24s} {acc['instruction']:.2f} / {acc['knowledge']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

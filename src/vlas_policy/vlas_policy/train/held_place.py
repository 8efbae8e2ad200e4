"""Fit the held place map of a VLAS checkpoint (TargetPlace.add_held_place) to the demos'
release points, and score the held pointer on the held-out episodes.

    python -m vlas_policy.train.held_place --from src/vlas_policy/checkpoints/default \\
        --data data --pointer-labels data/grounding.npz --dagger data/dagger_h.npz \\
        --speech-store runs/speech_states.h5 --out runs/ft/held_place

While the jaws are closed the place head reads where the held object is let go: the TCP over
the destination, up to 0.14 m above the table. Through the map fitted to grasps at table
height it was 0.17 m off on held-out held steps even with the label itself as the pointer's
attention (the prefix read, the pixel known): the view of a point in the air is not where the
table under it shows. The held rows (a pointer label, the jaws closed: demos' held steps
labeled by pointer_labels.episode_targets, DAgger rows by the expert) get their own linear
map from the pointed cell's monomials and the pointed content (the tray, a block, bare
table: how high the release is), fitted by ridge least squares with the pointer's own
attention, half of the rows spoken as in training. Everything else is unchanged. The held
rows of the held-out demo episodes (train.run's split) score it before and after: the
place error to the release point and how often the most attended token is one the label
covers. The checkpoint goes to --out, the scores to held_place.json beside it.

With --with-object only jaws an object stops count as held (VLASConfig.held_with_object), for
the fit, the scores and the policy: a push's jaws, closed on nothing, read the pushed object.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

RECORD = "held_place.json"


def held_rows(table, proc, model) -> np.ndarray:
    """Indices of `table`'s rows with a pointer label whose jaws are closed."""
    labeled = np.flatnonzero(table.pointer.sum(1) > 0)
    prop = torch.stack([proc.proprio(table.proprio[j]) for j in labeled])
    return labeled[model.pointer.held(prop).numpy()]


@torch.no_grad()
def row_states(table, rows: np.ndarray, proc, model, store, speech_fraction: float,
               seed: int) -> torch.Tensor:  # fmt: skip
    """(N, width) prefix states of `rows`, each spoken with prob `speech_fraction` where its
    episode has a clip (one LLM run per episode and modality)."""
    rng = np.random.default_rng(seed)
    text, speech = {}, {}
    for e in np.unique(table.episode[rows]):
        know, cid = table.knowledge[e], table.clip[e]
        text[e] = model.last_states([proc.prefix(table.instruction[e], None, know)])[0]
        if store is not None and cid is not None and cid in store:
            speech[e] = model.last_states([proc.prefix(None, store.get(cid), know)])[0]
    states = []
    for j in rows:
        e = table.episode[j]
        spoken = e in speech and rng.random() < speech_fraction
        states.append(speech[e] if spoken else text[e])
    return torch.stack(states)


@torch.no_grad()
def row_views(table, rows: np.ndarray, proc, model, batch: int = 256) -> dict:
    """What the pointer reads of `rows` besides the prefix: vision tokens and proprio; and
    their label and place."""
    tokens = []
    for i in range(0, len(rows), batch):
        pix = torch.stack([proc.pixels_from_image(table.image[j]) for j in rows[i : i + batch]])
        tokens.append(model._modal_tokens(pix, None)[0])
    return {
        "tokens": torch.cat(tokens),
        "proprio": torch.stack([proc.proprio(table.proprio[j]) for j in rows]),
        "target": torch.from_numpy(table.pointer[rows]),
        "place": torch.from_numpy(table.place[rows]),
    }  # fmt: skip


def row_inputs(table, rows: np.ndarray, proc, model, store, speech_fraction: float,
               seed: int) -> dict:  # fmt: skip
    """Everything the pointer reads on `rows`: row_views and the prefix states."""
    state = row_states(table, rows, proc, model, store, speech_fraction, seed)
    return {"state": state, **row_views(table, rows, proc, model)}


@torch.no_grad()
def pointed(model, inp: dict, label: bool = False) -> tuple:
    """(N, T) attention, (N, width) content, (N, 2) cell (within the static view, as the
    place head reads it) and (N, 3) place of the rows: with the pointer's own attention, or
    with `label` the label as the attention."""
    ptr = model.pointer
    attn = inp["target"] if label else ptr.attend(inp["state"], inp["tokens"], inp["proprio"]).exp()
    content, _, inside = ptr.look(inp["tokens"], attn)
    reading = ptr.read(inp["tokens"], attn, proprio=inp["proprio"])[1]
    return attn, content, inside, reading.place


def score(model, inp: dict) -> dict:
    """The place error (m) to the release point with the pointer's attention and with the
    label's, and the top-token hit rate."""
    attn, _, _, place = pointed(model, inp)
    label_place = pointed(model, inp, label=True)[3]
    ok = torch.isfinite(inp["place"]).all(1)
    hit = inp["target"].gather(1, attn.argmax(1, keepdim=True))[:, 0] > 0
    return {
        "place_err": float((place[ok] - inp["place"][ok]).norm(dim=1).mean()),
        "label_place_err": float((label_place[ok] - inp["place"][ok]).norm(dim=1).mean()),
        "hit": float(hit.float().mean()),
    }


def fit_held_place(args) -> dict:
    from vlas_policy.model.checkpoint import carry_documents, load_checkpoint, save_checkpoint
    from vlas_policy.train.batches import SpeechStore, StepTable, concat_tables, encoder_tag
    from vlas_policy.train.fine_place import jaws_reading
    from vlas_policy.train.pointer_labels import episode_targets, home_label_maps
    from vlas_policy.train.relabel import load_table
    from vlas_policy.train.run import Corpus, split

    torch.set_num_threads(args.threads)
    model, proc = load_checkpoint(args.src)
    cfg = model.cfg
    if not cfg.held_pointer:
        raise SystemExit(f"{args.src} has no held pointer (train.run --held-pointer)")
    if cfg.vision.instruction_gate:
        raise SystemExit("the instruction gate makes the vision tokens per prompt: not supported")
    if args.with_object:  # before the labels: they too are read on the rows that hold
        model.enable_held_with_object(jaws_reading(cfg, proc.stats)[2])
    corpus = Corpus.from_dir(args.data, {"demos"})
    train_i, val_i = split(list(range(len(corpus.episodes))), 0)  # train.run's split
    labels = home_label_maps(Path(args.pointer_labels))

    def table_of(idx):
        eps = (corpus.episodes[i] for i in idx)
        return StepTable.from_episodes(eps, cfg.chunk_size, proc, cfg.robot,
                                       lambda ep: episode_targets(ep, labels, cfg))  # fmt: skip

    table, vt = table_of(train_i), table_of(val_i)
    for path in args.dagger or ():
        table = concat_tables(table, load_table(Path(path), proc, labels=labels))
    store = SpeechStore(args.speech_store, encoder_tag(cfg.speech)) if args.speech_store else None
    fit_in, val_in = (row_inputs(t, held_rows(t, proc, model), proc, model, store,
                                 args.speech_fraction, args.seed + k)
                      for k, t in enumerate((table, vt)))  # fmt: skip
    before = score(model, val_in)
    model.enable_held_place()
    _, content, where, _ = pointed(model, fit_in)
    ok = torch.isfinite(fit_in["place"]).all(1)
    fit_err = model.pointer.place.calibrate_held(content[ok], where[ok], fit_in["place"][ok],
                                                 args.ridge)  # fmt: skip
    record = {"fit_rows": int(ok.sum()), "held_out_rows": len(val_in["place"]),
              "fit_err": fit_err, "before": before, "after": score(model, val_in),
              "args": {k: str(v) for k, v in vars(args).items()}}  # fmt: skip
    out = save_checkpoint(args.out, model, proc)
    carry_documents(args.src, out, (RECORD,))
    (out / RECORD).write_text(json.dumps(record, indent=1) + "\n")
    print(json.dumps(record))
    return record


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--from", dest="src", required=True, help="VLAS checkpoint, held pointer")
    ap.add_argument("--data", type=Path, required=True, help="directory with demos/")
    ap.add_argument("--pointer-labels", required=True, metavar="NPZ",
                    help="the demos' label maps (train/grounding.py's frames)")  # fmt: skip
    ap.add_argument("--dagger", nargs="*", default=None, metavar="NPZ", help="DAgger rows too")
    ap.add_argument("--speech-store", type=Path, default=None, help="HDF5 cache of Whisper states")
    ap.add_argument("--out", required=True)
    ap.add_argument(
        "--with-object",
        action="store_true",
        help="only jaws stopped by an object count as held (held_with_object)",
    )
    ap.add_argument("--ridge", type=float, default=1e-2, help="shrinkage, per row")
    ap.add_argument("--speech-fraction", type=float, default=0.5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    fit_held_place(ap.parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())

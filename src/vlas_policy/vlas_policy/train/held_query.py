"""Train the held pointer's query (model/pointer.py, `held_q`) on DAgger rollouts' held rows.

    python -m vlas_policy.train.held_query --from src/vlas_policy/checkpoints/default \\
        --data data --dagger data/dagger_stack.npz --speech-store runs/held_speech.h5 \\
        --out runs/ft/held_query

On a stack's own rollouts the held pointer reads the block it carries, not the one to stack
it on (src/vlas_policy/EXPERIMENTS.md, *The stack with its destination known*): the full
fine-tune taught the held query on the demonstrations' held steps, which never show the
states the policy reaches. Here only the held query learns (the LLM, the tower, the keys
and the grasp's query stay frozen, so nothing but the held rows' reading can change), from
the held rows (jaws closed, a release target: relabel.load_table) of the `--dagger` files
and of `--demos` training demo episodes, so that the other carries keep what they read;
each batch draws `--dagger-share` of its rows from the DAgger files. Each instruction is
spoken with probability `--spoken` in a random training voice. Scored on a held-out share
of each DAgger file's episodes and on the held rows of the held-out demo episodes (train.run's
split), spoken as often in held-out voices: a hit is the most attended token being one the
label covers. Measured, and not in the default: src/vlas_policy/EXPERIMENTS.md, *Held query
on the policy's own carries*.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

CONFIG, LOSS, RECORD = "held_query_config.json", "held_query_loss.png", "held_query.json"


@torch.no_grad()
def held_inputs(model, proc, table, rows: np.ndarray, voices: list[str], spoken: float,
                store, encoder, seed: int) -> dict:  # fmt: skip
    """What the held pointer reads on `rows` of `table` (held_place.row_views) and the
    prefix state of each row's instruction, one modality per instruction: spoken with
    probability `spoken` in one of `voices`, else typed."""
    from vlas_policy.train.destination import spoken_states
    from vlas_policy.train.held_place import row_views
    from vlas_policy.train.pointer_query import prefix_states

    rng = np.random.default_rng(seed)
    said = sorted({(table.instruction[e], table.knowledge[e]) for e in table.episode[rows]})
    prompts = [SimpleNamespace(text=t, knowledge=k, voice=str(rng.choice(voices))
                               if rng.random() < spoken else None) for t, k in said]  # fmt: skip
    states = prefix_states(model, proc, prompts, spoken_states(prompts, store, encoder))
    at = {key: i for i, key in enumerate(said)}
    pick = [at[table.instruction[e], table.knowledge[e]] for e in table.episode[rows]]
    return {"state": states[pick], **row_views(table, rows, proc, model),
            "spoken": np.array([prompts[i].voice is not None for i in pick])}  # fmt: skip


def held_hits(pointer, inp: dict) -> dict:
    """pointer_query.hits on `inp` (held_inputs), the held query reading the rows: how often
    the most attended token is one the label covers, and the attention mass on the label."""
    from vlas_policy.train.pointer_query import hits

    got = hits(pointer, inp["state"], inp["tokens"], inp["target"], inp["spoken"], inp["proprio"])
    return {k.removeprefix("val_"): v for k, v in got.items()}


def dagger_split(path: Path, share: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The row indices of a DAgger file whose episodes train, and of those held out."""
    with np.load(path) as f:
        episode = f["episode"]
    ids = np.unique(episode)
    val = np.random.default_rng(seed).choice(ids, max(1, int(share * len(ids))), replace=False)
    held_out = np.isin(episode, val)
    return np.flatnonzero(~held_out), np.flatnonzero(held_out)


def concat_inputs(parts: list[dict]) -> dict:
    """Row inputs of several tables as one."""
    cat = {k: torch.cat if isinstance(v, torch.Tensor) else np.concatenate
           for k, v in parts[0].items()}  # fmt: skip
    return {k: f([p[k] for p in parts]) for k, f in cat.items()}


def train_held_query(args) -> dict:
    from vlas_speech.voices import sample_voices

    from vlas_policy.model.speech_encoder import SpeechEncoder
    from vlas_policy.train.batches import SpeechStore, StepTable, encoder_tag
    from vlas_policy.train.held_place import held_rows
    from vlas_policy.train.loop import finish_head, frozen_start, train_head
    from vlas_policy.train.pointer_labels import episode_targets
    from vlas_policy.train.relabel import load_table
    from vlas_policy.train.run import Corpus, split

    out, model, proc = frozen_start(args, CONFIG)
    cfg = model.cfg
    if model.pointer is None or model.pointer.held_q is None or cfg.vision.instruction_gate:
        raise SystemExit(f"{args.src}: needs a held pointer, and vision tokens that do not "
                         "depend on the instruction (no instruction_gate)")  # fmt: skip
    store = SpeechStore(args.speech_store, encoder_tag(cfg.speech))
    encoder = SpeechEncoder(cfg.speech)
    voices = {split_name: [v.key for v in sample_voices(split_name, n, seed=args.seed)]
              for split_name, n in (("train", None), ("held_out", 60))}  # fmt: skip

    def inputs(table, rows, voice_split, k):
        return held_inputs(model, proc, table, rows, voices[voice_split], args.spoken, store,
                           encoder, args.seed + k)  # fmt: skip

    dag_tr, dag_va = [], []
    for k, path in enumerate(args.dagger):
        table = load_table(Path(path), proc, labels={})
        held = held_rows(table, proc, model)
        tr, va = dagger_split(Path(path), args.val_share, args.seed)
        dag_tr.append(inputs(table, np.intersect1d(held, tr), "train", 2 * k))
        dag_va.append(inputs(table, np.intersect1d(held, va), "held_out", 2 * k + 1))
    dag_tr, dag_va = concat_inputs(dag_tr), concat_inputs(dag_va)
    corpus = Corpus.from_dir(args.data, {"demos"})
    train_i, val_i = split(list(range(len(corpus.episodes))), 0)  # train.run's split
    rng = np.random.default_rng(args.seed)
    train_i = rng.choice(train_i, min(args.demos, len(train_i)), replace=False).tolist()

    def demo_inputs(idx, voice_split, k):
        table = StepTable.from_episodes((corpus.episodes[i] for i in idx), cfg.chunk_size, proc,
                                        cfg.robot, lambda ep: episode_targets(ep, {}, cfg))  # fmt: skip
        return inputs(table, held_rows(table, proc, model), voice_split, k)

    demo_tr, demo_va = demo_inputs(train_i, "train", 100), demo_inputs(val_i, "held_out", 101)
    ptr, q = model.pointer, model.pointer.held_q
    q.requires_grad_(True)
    params = list(q.parameters())
    opt = torch.optim.AdamW(params, lr=args.lr, weight_decay=0.01)
    n_dagger = int(round(args.dagger_share * args.batch_size))

    def step_loss(step):
        rng = np.random.default_rng([args.seed, step])
        loss = 0.0
        for inp, n in ((dag_tr, n_dagger), (demo_tr, args.batch_size - n_dagger)):
            if n == 0:
                continue
            idx = torch.from_numpy(rng.choice(len(inp["target"]), n))
            log_attn = ptr.attend(inp["state"][idx], inp["tokens"][idx], inp["proprio"][idx])
            loss = loss + -(inp["target"][idx] * log_attn).sum(1).sum() / args.batch_size
        return loss, {}

    def evaluate():
        return {**{f"dagger_{k}": v for k, v in held_hits(ptr, dag_va).items()},
                **{f"demo_{k}": v for k, v in held_hits(ptr, demo_va).items()}}  # fmt: skip

    before = evaluate()
    print(json.dumps({"before": before}))
    sizes = {"dagger_rows": len(dag_tr["target"]), "dagger_val_rows": len(dag_va["target"]),
             "demo_rows": len(demo_tr["target"]), "demo_val_rows": len(demo_va["target"]),
             "before": before}  # fmt: skip
    last = train_head(out, model, proc, q, params, opt, args.steps, args.lr, step_loss,
                      evaluate, args.eval_every, args.ckpt_every, (LOSS, "held query"), sizes)  # fmt: skip
    return finish_head(args.src, out, (CONFIG, LOSS, RECORD), last)


def main(argv=None) -> int:
    from vlas_policy.train.loop import head_arguments

    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--from", dest="src", required=True, help="VLAS checkpoint, held pointer")
    ap.add_argument("--data", type=Path, required=True, help="directory with demos/")
    ap.add_argument("--dagger", nargs="+", required=True, metavar="NPZ",
                    help="train/dagger.py's rows")  # fmt: skip
    ap.add_argument("--speech-store", type=Path, required=True,
                    help="HDF5 cache of the spoken instructions' Whisper states")  # fmt: skip
    ap.add_argument("--out", required=True)
    ap.add_argument("--demos", type=int, default=600, help="training demo episodes drawn")
    ap.add_argument("--dagger-share", type=float, default=0.5,
                    help="share of each batch drawn from the DAgger rows")  # fmt: skip
    ap.add_argument("--val-share", type=float, default=0.15,
                    help="share of each DAgger file's episodes held out")  # fmt: skip
    ap.add_argument("--spoken", type=float, default=0.5, help="share of instructions spoken")
    head_arguments(ap, steps=1000, batch_size=64, lr=3e-4)
    train_held_query(ap.parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())

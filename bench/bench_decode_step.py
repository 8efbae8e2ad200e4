"""Why the drafted decoding pays: one LLM step's cost, the weights' read rate, the demos' repeats.

    source env.sh && python bench/bench_decode_step.py [--checkpoint DIR] [--demos data/demos]

1. One decoding step (one position after a 60-position cache) of the checkpoint's LLM through
   transformers' LlamaModel forward and through LlamaStepper (model/llama_step.py), and one
   LlamaStepper forward of 8 positions (a drafted one), best and median over --chunks x 36
   steps, 1 torch thread.
2. A matrix-vector product over as many bytes as the LLM's weights and LM head, in GB/s: the
   rate a step that reads every weight once is bound by.
3. From every 10th demonstration episode: the share of action tokens equal to the same axis's
   token one step before (the drafted decoding's guess), and the forwards a chunk of r = 5
   would take with up to 7 guesses checked per forward.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch


def step_times(llm, chunks: int) -> dict:
    from transformers import DynamicCache
    from vlas_policy.model.llama_step import LlamaStepper

    width = llm.config.hidden_size
    x = torch.randn(60, width)
    cache = DynamicCache()
    with torch.no_grad():
        llm.model(inputs_embeds=x[None], past_key_values=cache, use_cache=True)
    times = {"transformers": [], "stepper": [], "stepper, 8 positions": []}
    for _ in range(chunks):
        stepper = LlamaStepper(llm.model, cache, 60, 36 + 8)
        own = DynamicCache()
        with torch.no_grad():
            llm.model(inputs_embeds=x[None], past_key_values=own, use_cache=True)
            for _ in range(36):
                t0 = time.perf_counter()
                stepper(x[:8])  # a drafted forward: the last token and 7 guesses
                times["stepper, 8 positions"].append(time.perf_counter() - t0)
                stepper.length -= 8
                t0 = time.perf_counter()
                stepper(x[:1])
                times["stepper"].append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                llm.model(inputs_embeds=x[None, :1], past_key_values=own, use_cache=True)
                times["transformers"].append(time.perf_counter() - t0)
    return {k: {"best_ms": round(1000 * min(v), 2), "median_ms": round(1000 * statistics.median(v), 2)}
            for k, v in times.items()}  # fmt: skip


def read_rate(n_bytes: int, repeats: int = 20) -> float:
    """GB/s of a float32 matrix-vector product over `n_bytes` of matrix."""
    w = torch.randn(n_bytes // 4 // 256, 256)
    v = torch.randn(256)
    w @ v
    t0 = time.perf_counter()
    for _ in range(repeats):
        w @ v
    return n_bytes / ((time.perf_counter() - t0) / repeats) / 1e9


def forwards(chunk: np.ndarray, before: np.ndarray, draft: int) -> int:
    """Forwards VLASModel._greedy takes for a chunk whose tokens are `chunk` (flat) when each
    guess is `before` (the same axis's token one step before): the suffix's forward picks the
    first token; each later one feeds the last token and up to `draft` guesses, keeps the
    guesses up to the first wrong one and picks one token more; the status comes from the
    forward that fed the last token."""
    n, count, k = len(chunk), 1, 1
    while True:
        j = k
        while j < min(n, k + draft) and before[j] == chunk[j]:
            j += 1
        count += 1
        if j == n:
            return count
        k = j + 1


def repeats(demos: str, vocab_size: int, draft: int = 7, r: int = 5) -> dict:
    from vlas_policy.action_tokens import encode
    from vlas_policy.data.loader import open_dataset

    ds = open_dataset(demos, "demos")
    same, counts, episodes = [], [], 0
    for i in range(0, len(ds), 10):
        tok = encode(ds[i].actions, vocab_size)
        episodes += 1
        for t0 in range(1, len(tok) - r + 1, r):
            chunk, before = tok[t0 : t0 + r].ravel(), tok[t0 - 1 : t0 + r - 1].ravel()
            same.append(chunk == before)
            counts.append(forwards(chunk, before, draft))
    return {"episodes": episodes, "same_share": round(float(np.concatenate(same).mean()), 3),
            "forwards_per_chunk": round(float(np.mean(counts)), 1), "tokens_per_chunk": r * 7}  # fmt: skip


def main(argv=None) -> int:
    from vlas_policy.model.checkpoint import load_checkpoint
    from vlas_policy.policy_node import resolve_checkpoint

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default="", help="default: the shipped checkpoint")
    ap.add_argument("--demos", default="data/demos")
    ap.add_argument("--chunks", type=int, default=30)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    model, _ = load_checkpoint(str(resolve_checkpoint(a.checkpoint)))
    llm = model.llm.eval()
    layers = sum(p.numel() for p in llm.model.layers.parameters())
    head = llm.lm_head.weight.numel()
    print(f"LLM blocks {layers / 1e6:.2f} M parameters, LM head {head / 1e6:.2f} M (float32)")
    for name, t in step_times(llm, a.chunks).items():
        print(f"one step, {name:>20}: best {t['best_ms']:.2f} ms, median {t['median_ms']:.2f} ms")
    n_bytes = 4 * (layers + head)
    print(f"matrix-vector over {n_bytes / 2**20:.1f} MB: {read_rate(n_bytes):.1f} GB/s; "
          f"over 1 MB: {read_rate(2**20):.1f} GB/s")  # fmt: skip
    rep = repeats(a.demos, model.cfg.vocab_size)
    print(f"demos ({rep['episodes']} episodes): {100 * rep['same_share']:.1f} % of action tokens "
          f"equal the same axis's one step before; {rep['forwards_per_chunk']} forwards per "
          f"chunk of {rep['tokens_per_chunk']} tokens with 7 guesses per forward")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

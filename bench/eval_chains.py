#!/usr/bin/env python3
"""CALVIN-style chains of 5 subtasks: success 1..5 in a row and Len, text and speech.

    python bench/eval_chains.py --vlas src/vlas_policy/checkpoints/default --chains 20 \
        --out out/chains [--r 1 5 12 20]

Every modality (and every r) runs the same chains (scene seed, subtasks, phrasings, voice
fixed by the chain index; see vlas_policy.chains). Writes chains.json and chains.png.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from tqdm import tqdm


def plot(rows: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for name, s in rows.items():
        ax.plot(range(1, 6), [100 * v for v in s["success_in_a_row"]], marker="o",
                label=f"{name} (Len {s['len']:.2f})")  # fmt: skip
    ax.set_xlabel("subtasks completed in a row")
    ax.set_ylabel("chains %")
    ax.set_ylim(0, 100)
    ax.set_xticks(range(1, 6))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vlas", required=True, help="VLAS checkpoint directory")
    ap.add_argument("--chains", type=int, default=20)
    ap.add_argument("--modalities", nargs="*", default=["text", "speech"])
    ap.add_argument("--r", type=int, nargs="*", default=[0], help="chunk sizes; 0 = trained r")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("out/chains"))
    a = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", str(a.threads))

    import torch
    from sim_bridge.cell import SimCell
    from vlas_policy.chains import run_chain, summarize_chains
    from vlas_policy.data.record import quiet_native_output
    from vlas_policy.policy import VLASPolicy

    torch.set_num_threads(a.threads)
    a.out.mkdir(parents=True, exist_ok=True)
    rows, chains = {}, []
    base = VLASPolicy.from_checkpoint(a.vlas)
    with quiet_native_output():
        cell = SimCell(base.model.cfg.robot, camera_size=(64, 64))
    t0 = time.monotonic()
    for r in a.r:
        policy = (
            base if r in (0, base.r) else VLASPolicy(base.model, base.proc, base.speech_encoder, r)
        )
        for modality in a.modalities:
            name = modality if len(a.r) == 1 else f"{modality} r={policy.r}"
            results = []
            for i in tqdm(range(a.chains), desc=name):
                results.append(run_chain(cell, policy, i, modality, base.speech_encoder))
            steps_s = sum(sum(c.chunk_ms) for c in results) / 1000
            n_chunks = sum(len(c.chunk_ms) for c in results)
            rows[name] = {**summarize_chains(results), "r": policy.r, "modality": modality,
                          "chunk_ms_mean": round(1000 * steps_s / max(1, n_chunks), 1)}  # fmt: skip
            chains += [{"row": name, **vars(c)} for c in results]
    report = {"vlas": a.vlas, "wall_s": round(time.monotonic() - t0, 1), "rows": rows,
              "chains": chains}  # fmt: skip
    (a.out / "chains.json").write_text(json.dumps(report, indent=1) + "\n")
    plot(rows, a.out / "chains.png")
    print(f"{'row':<16}" + "".join(f"{k:>7}" for k in range(1, 6)) + f"{'Len':>7}{'n':>5}")
    for name, s in rows.items():
        cells = "".join(f"{100 * v:>6.0f}%" for v in s["success_in_a_row"])
        print(f"{name:<16}{cells}{s['len']:>7.2f}{s['n']:>5}")
    print(f"wall {report['wall_s']} s -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

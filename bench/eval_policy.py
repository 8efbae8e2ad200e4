"""Success rates of VLAS and the VLA baseline on the in-process sim, held-out voices, unseen seeds.

    python bench/eval_policy.py --vlas src/vlas_policy/checkpoints/default \
        --vla src/vlas_policy/checkpoints/vla --episodes 10 --out out/eval

Prints one table (basic families: VLAS with text and with speech; personal families: VLAS
with RAG, VLAS without RAG, the VLA with text, the VLA with RAG), why the failed episodes
failed, where the target pointer looked on each stage's first frame (a `wrong_object` failure
misread from the start, or lost on the way: evaluation.pointer_table) and success per
phrasing, and writes results.json (every episode, with the object a `wrong_object` stage
took instead, and the summary) and success.png to --out. See vlas_policy.evaluation for the
protocol. --episodes is per family; every condition of a family runs the same episodes.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from tqdm import tqdm


def main(argv=None) -> int:
    from sim_bridge.tasks import CALVIN_FAMILIES, PERSONAL_FAMILIES
    from vlas_policy.train.servo_gate import SETTINGS, add_setting_flags, apply_flags

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vlas", required=True, help="VLAS checkpoint directory")
    ap.add_argument("--vla", default=None, help="VLA baseline checkpoint (personal rows)")
    ap.add_argument("--episodes", type=int, default=10, help="episodes per family")
    ap.add_argument("--first-episode", type=int, default=0,
                    help="index of the first episode: 0 is the benchmark's; choose settings on "
                         "episodes from 1000 on, whose scenes and speakers it never sees")  # fmt: skip
    ap.add_argument("--chunk-size", type=int, default=None, help="r; default: the checkpoint's")
    ap.add_argument(
        "--servo-gate",
        type=float,
        default=None,
        metavar="B",
        help="set the VLAS servo prior's gate bias to B (VLASModel.set_servo_gate_bias)",
    )
    add_setting_flags(ap, on_off=True, default="default: the VLAS checkpoint's")
    ap.add_argument("--families", nargs="*", default=[*CALVIN_FAMILIES, *PERSONAL_FAMILIES])
    ap.add_argument(
        "--conditions",
        nargs="*",
        default=None,
        help="default: all that apply but the ASR cascade (vla_asr_rag)",
    )
    ap.add_argument("--phrasings", choices=("held_out", "train"), default="held_out")
    ap.add_argument("--needed-knowledge", action="store_true",
                    help="give only the facts the task relies on (evaluation.needed_knowledge), "
                         "not the speaker's whole profile")  # fmt: skip
    ap.add_argument("--stop-patience", type=int, default=None, help="default: policy_node's")
    ap.add_argument("--cap-factor", type=float, default=1.5, help="step cap / expert steps")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("out/eval"))
    a = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", str(a.threads))

    import torch
    from sim_bridge.cell import SimCell
    from vlas_policy.asr import WhisperAsr
    from vlas_policy.data.record import quiet_native_output
    from vlas_policy.policy import STOP_PATIENCE, VLASPolicy

    from vlas_policy import evaluation as ev

    torch.set_num_threads(a.threads)
    a.stop_patience = a.stop_patience or STOP_PATIENCE
    policies = {"vlas": VLASPolicy.from_checkpoint(a.vlas, r=a.chunk_size)}
    vlas = policies["vlas"].model
    apply_flags(vlas, a, ap.error)
    if a.vla:
        policies["vla"] = VLASPolicy.from_checkpoint(a.vla, r=a.chunk_size)
    cfg = vlas.cfg
    with quiet_native_output():
        cell = SimCell(cfg.robot, camera_size=(64, 64))
    a.out.mkdir(parents=True, exist_ok=True)
    results, skipped = [], {}
    asr = None
    t0 = time.monotonic()
    episodes = range(a.first_episode, a.first_episode + a.episodes)
    jobs = [(f, i) for f in a.families for i in episodes]
    for family, i in tqdm(jobs, desc="episodes"):
        conds = [c for c in ev.conditions_for(family)
                 if c.policy in policies and (c.name in a.conditions if a.conditions
                                              else c.modality != "asr")]  # fmt: skip
        if not conds:
            continue
        speech = any(c.modality == "speech" for c in conds)
        encoder = policies["vlas"].speech_encoder if speech else None
        if any(c.modality == "asr" for c in conds) and asr is None:
            asr = WhisperAsr(threads=a.threads)
        spec = ev.make_spec(cell, family, i, a.phrasings, encoder, asr, a.cap_factor)
        if spec is None:
            skipped[family] = skipped.get(family, 0) + 1
            continue
        if a.needed_knowledge:
            spec.knowledge = ev.needed_knowledge(spec)
        for c in conds:
            results.append(ev.run_episode(cell, policies[c.policy], spec, c, a.stop_patience))
    summary = ev.summarize(results)
    report = {
        "vlas": a.vlas, "vla": a.vla, "episodes_per_family": a.episodes,
        "first_episode": a.first_episode, "chunk_size": policies["vlas"].r,
        "servo_gate": a.servo_gate, **{name: getattr(vlas.cfg, name) for name in SETTINGS},
        "phrasings": a.phrasings, "voices": "held_out", "stop_patience": a.stop_patience,
        "needed_knowledge": a.needed_knowledge,
        "cap_factor": a.cap_factor,
        "skipped_expert_failed": skipped, "wall_s": round(time.monotonic() - t0, 1),
        "summary": summary, "averages": ev.averages(summary),
        "episodes": ev.result_dicts(results),
    }  # fmt: skip
    report["text_speech"] = ev.paired(report["episodes"])
    (a.out / "results.json").write_text(json.dumps(report, indent=1) + "\n")
    ev.plot(summary, a.out / "success.png")
    print(ev.table(summary))
    print(ev.failure_table(summary))
    print(ev.pointer_table(summary))
    print(ev.phrasing_table(summary))
    print(json.dumps(report["averages"], indent=1))
    if report["text_speech"]:
        print(ev.paired_text(report["text_speech"]))
    print(f"skipped (expert failed): {skipped}; wall {report['wall_s']} s; -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

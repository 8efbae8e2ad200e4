"""Voice-ID benchmark on HELD-OUT voices: what each scoring step gains, latency, node memory.

    OMP_NUM_THREADS=1 python bench/bench_voice_id.py [--seed 0] [--json out.json] [--no-node]

Three populations of 60 voices each; the first 40 are enrolled with enrollment sentences,
the last 20 are strangers never enrolled:
- held_out: `sample_voices("held_out", 60, seed)`: variants, pitches and speeds the scoring
  model never saw (only 22 held-out variants, so many voices share a timbre, and some differ
  only in accent or speed: near-twins no listener tells apart);
- held_out_people: `sample_voices("held_out", 60, seed, people=True)`: the same held-out
  bank, but 60 different people (pairwise `vlas_speech.voices.distinct`: another variant, or
  a pitch 20 or more apart);
- train: training-bank voices (74 variants) outside the fit and calibration voices: unseen
  voices, but of timbres the projection was fitted on. Probes are robot commands (texts never
used for enrollment): 6 per enrolled voice, 10 per stranger. Held-out voices share no
variant, pitch or speed value with the training voices the projection was fitted on.
Every step's threshold is calibrated on TRAINING voices as the shipped one is
(bench/train_voice_scoring.py: pooled sets of different people, TrainConfig.target_fa false
accepts); the last row is the shipped artifact with its stored threshold. Then, per
population, the shipped model with fewer speakers enrolled: its threshold for that many
against the 40-speaker one.
Latency: VoiceRag.context() per clip (decode 22.05 kHz espeak-ng WAV, features, scoring,
knowledge). Memory: resident set of a real voice_rag_node after it answered 10 clips.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
import voice_data as vd
import voice_eval as ve
from train_voice_scoring import TrainConfig, scoring_config
from vlas_speech.voices import sample_voices, synthesize
from voice_rag.knowledge import Ownership
from voice_rag.scoring import ScoringModel
from voice_rag.service import VoiceRag
from voice_rag.store import ProfileStore

N_ENROLLED, N_STRANGERS = 40, 20
POPULATIONS = ("held_out", "held_out_people", "train")
STEPS = (  # (label, projection, s-norm, speaker offset, enrollment clips)
    ("resemblyzer cosine, 8 enrollment clips", "identity", False, False, 8),
    ("resemblyzer cosine, 20 enrollment clips", "identity", False, False, 20),
    ("+ s-norm against training-voice cohort", "identity", True, False, 20),
    ("LDA(embedding + pitch/spectrum/rhythm cues)", "lda", False, False, 20),
    ("LDA + s-norm", "lda", True, False, 20),
    ("LDA + speaker offset", "lda", False, True, 20),
    ("LDA + speaker offset, 8 enrollment clips", "lda", False, True, 8),
    ("LDA + speaker offset, 3 enrollment clips", "lda", False, True, 3),
)


def trial_set(population: str, seed: int, t: TrainConfig) -> ve.TrialSet:
    n = N_ENROLLED + N_STRANGERS
    if population.startswith("held_out"):
        voices = sample_voices("held_out", n, seed=seed, people=population == "held_out_people")
    else:
        fit = vd.fit_voices(t.per_variant)
        cal = vd.calibration_sets(t.cal_voices, fit, t.cal_draws, t.cal_people)
        voices = vd.unseen_training_voices(n, fit + [v for part in cal for v in part], seed)
    return ve.TrialSet.build(voices[:N_ENROLLED], voices[N_ENROLLED:], 20, 6, 10, 200, population)


def print_rows(population: str, seed: int, rows: list[dict], t: TrainConfig) -> None:
    print(f"\n{population} voices (seed {seed}): {N_ENROLLED} enrolled, {N_STRANGERS} strangers")
    print(f"{'step':46s} {'thr':>6s} {'top1':>6s} {'open':>6s} {'FA':>6s} {'FR':>6s}")
    for r in rows:
        print(
            f"{r['step']:46s} {r['threshold']:6.2f} {r['top1']:6.1%} {r['open_set_correct']:6.1%}"
            f" {r['false_accept']:6.1%} {r['false_reject']:6.1%}"
        )
    n = rows[-1]
    print(
        f"({n['n_genuine']} genuine probes, {n['n_stranger']} stranger probes; thresholds "
        f"calibrated on training voices for {t.target_fa:.0%} false accepts)"
    )


def step_rows(
    t: TrainConfig, held: ve.TrialSet, feats, labels, cal, shipped: ScoringModel
) -> list[dict]:
    """Every step of STEPS fitted on (`feats`, `labels`), calibrated on `cal`, tried on `held`,
    then the shipped model."""
    rows = []
    for label, projection, snorm, offset, n_enroll in STEPS:
        config = scoring_config(t, projection, snorm, int(labels.max()) + 1, offset)
        model, cal_rates = ve.fit_and_calibrate(config, feats, labels, cal, n_enroll)
        rates = ve.evaluate(ve.trial_scores(model, held, n_enroll), model.threshold)
        rows.append({"step": label, "threshold": model.threshold, **rates, "cal": cal_rates})
    rates = ve.evaluate(ve.trial_scores(shipped, held, t.n_enroll), shipped.threshold)
    rows.append(
        {"step": "shipped voice_scoring.safetensors", "threshold": shipped.threshold, **rates}
    )
    return rows


def gallery_rows(t: TrainConfig, held: ve.TrialSet, shipped: ScoringModel) -> list[dict]:
    """The shipped model with fewer speakers enrolled (`gallery_draws` random subsets of
    the enrolled voices per size): its threshold for that many against the largest one."""
    rows = []
    for size, threshold in shipped.config.gallery_thresholds:
        scores = ve.gallery_scores(shipped, held, t.n_enroll, size, t.gallery_draws, size)
        fixed = ve.evaluate(scores, shipped.threshold)
        rows.append({"speakers": size, "threshold": threshold, **ve.evaluate(scores, threshold),
                     "fixed": {"threshold": shipped.threshold, **fixed}})  # fmt: skip
    return rows


def print_gallery(rows: list[dict]) -> None:
    print(f"by number of enrolled speakers (threshold for that many | the {rows[-1]['speakers']}"
          "-speaker one):")  # fmt: skip
    print(f"{'speakers':>8s} {'thr':>7s} {'open':>6s} {'FA':>6s} {'FR':>6s} | {'open':>6s} "
          f"{'FA':>6s} {'FR':>6s}")  # fmt: skip
    for r in rows:
        f = r["fixed"]
        print(f"{r['speakers']:8d} {r['threshold']:7.4f} {r['open_set_correct']:6.1%} "
              f"{r['false_accept']:6.1%} {r['false_reject']:6.1%} | {f['open_set_correct']:6.1%}"
              f" {f['false_accept']:6.1%} {f['false_reject']:6.1%}")  # fmt: skip


def enroll_store(path: Path, model: ScoringModel, held: ve.TrialSet, n_enroll: int) -> None:
    """The enrolled held-out voices in a profile store, each owning a differently named cup."""
    per = held.enroll.reshape(len(held.enrolled), held.max_enroll, -1)[:, :n_enroll]
    with ProfileStore(path) as store:
        for i, f in enumerate(per):
            store.add_features(f"voice{i:02d}", f, model.speaker_model, model.version)
            store.add_knowledge(f"voice{i:02d}", Ownership(f"cup number {i}", "cup"))


def latency(db: Path, held: ve.TrialSet, n_clips: int) -> dict:
    rag = VoiceRag(ProfileStore(db))
    clips = [synthesize(t, v) for v, t in vd.command_clips(held.enrolled, 1, 300)[:n_clips]]
    rag.context(clips[0])  # first call warms torch
    times, right = [], 0
    for i, data in enumerate(clips):
        t0 = time.perf_counter()
        ctx = rag.context(data)
        times.append(time.perf_counter() - t0)
        right += ctx["speaker"] == f"voice{i:02d}"
    t = np.array(times) * 1000
    return {
        "clips": len(t),
        "median_ms": round(float(np.median(t)), 1),
        "p95_ms": round(float(np.percentile(t, 95)), 1),
        "max_ms": round(float(t.max()), 1),
        "accepted_as_right_speaker": right,
    }


def node_memory(db: Path, held: ve.TrialSet, n_clips: int = 10) -> dict:
    """Start voice_rag_node, publish `n_clips` clips, read its VmRSS / VmHWM."""
    from std_msgs.msg import UInt8MultiArray
    from vlas_common.qos import LATCHED_QOS, SPEECH_QOS
    from vlas_common.testing import RosClient, RosGraph

    from vlas_common import topics

    graph = RosGraph()
    try:
        node = graph.start("voice_rag", "voice_rag_node", params={"db_path": str(db)})
        client = RosClient(graph.domain_id, "bench_voice_id")
        try:
            got = client.collect(topics.CONTEXT, LATCHED_QOS)
            pub = client.node.create_publisher(UInt8MultiArray, topics.SPEECH_CMD.name, SPEECH_QOS)
            client.wait_for(lambda: pub.get_subscription_count() > 0, 60, "voice_rag_node")
            for v, t in vd.command_clips(held.enrolled[:n_clips], 1, 400):
                pub.publish(UInt8MultiArray(data=synthesize(t, v)))
                n = len(got)
                client.wait_for(lambda n=n: len(got) > n, 30, "a /vlas/context answer")
            status = Path(f"/proc/{node.proc.pid}/status").read_text()
        finally:
            client.close()
    finally:
        graph.close()
    kb = {line.split(":")[0]: int(line.split()[1]) for line in status.splitlines() if "kB" in line}
    return {"answered": n_clips, "rss_mb": kb["VmRSS"] // 1024, "peak_rss_mb": kb["VmHWM"] // 1024}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seed", type=int, default=0, help="which voices of each population")
    p.add_argument("--population", choices=(*POPULATIONS, "all"), default="all")
    p.add_argument("--json", default="", help="also write the results here")
    p.add_argument("--no-node", action="store_true", help="skip the node memory measurement")
    args = p.parse_args()
    torch.set_num_threads(1)
    t = TrainConfig()
    populations = POPULATIONS if args.population == "all" else (args.population,)
    result, sets = {"seed": args.seed, "calibration": asdict(t)}, {}
    feats, labels = ve.fit_data(t.per_variant, t.n_sentences, t.n_commands)
    cal = ve.calibration_trials(t.per_variant, t.cal_voices, 20, t.cal_draws, t.cal_people)
    shipped = ScoringModel.load()
    for population in populations:
        sets[population] = trial_set(population, args.seed, t)
        rows = step_rows(t, sets[population], feats, labels, cal, shipped)
        print_rows(population, args.seed, rows, t)
        result[population] = rows
        result[f"{population}_gallery"] = gallery_rows(t, sets[population], shipped)
        print_gallery(result[f"{population}_gallery"])
    held = sets[populations[0]]  # latency and memory: the first population's enrolled voices
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "profiles.db"
        enroll_store(db, shipped, held, t.n_enroll)
        result["latency"] = latency(db, held, N_ENROLLED)
        print(f"latency per clip: {result['latency']}")
        if not args.no_node:
            result["node_memory"] = node_memory(db, held)
            print(f"voice_rag_node memory: {result['node_memory']}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()

"""Dataset statistics, written beside the shards as stats.json.

For demos: episodes (a two-stage episode is two records), steps, expert success rate,
counts per task family and robot, the speech/text split, voices and speakers used (each
checked to be a training voice), and the per-dimension action quantiles q01/q99 (with mean,
std, min, max) that normalization and the action tokenizer's range checks read. For ASR and
SQA: samples, voices, and counts per question category.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
from vlas_speech.voices import Voice

from vlas_policy.data.loader import STATS_FILE, open_dataset
from vlas_policy.data.speakers import HeldOutVoiceError


def action_stats(actions: np.ndarray) -> dict:
    """Per-dimension statistics of (N, 7) actions, as lists of 7 floats."""
    a = np.asarray(actions, dtype=np.float64)
    return {
        "q01": np.quantile(a, 0.01, axis=0).tolist(),
        "q99": np.quantile(a, 0.99, axis=0).tolist(),
        "mean": a.mean(axis=0).tolist(),
        "std": a.std(axis=0).tolist(),
        "min": a.min(axis=0).tolist(),
        "max": a.max(axis=0).tolist(),
    }


def check_training_voices(keys, root) -> None:
    """Refuse a dataset holding any voice outside the bank's training split."""
    bad = sorted(k for k in keys if Voice.from_key(k).split != "train")
    if bad:
        raise HeldOutVoiceError(f"{root}: voices outside the training split: {bad[:5]}")


def compute_stats(root: str | Path, kind: str) -> dict:
    """Statistics of the dataset in `root` (reads meta and actions, not images)."""
    ds = open_dataset(root, kind)
    metas = [ds.meta(j) for j in range(len(ds))]
    voices = Counter(m["voice"] for m in metas)
    check_training_voices(voices, root)
    out: dict = {"kind": kind, "records": len(ds), "n_voices": len(voices), "voices": dict(voices)}
    if kind == "demos":
        actions = [ds.actions(j) for j in range(len(ds))]
        episodes = {m["episode"]: m for m in metas}  # a two-stage episode: its last record
        out |= {
            "episodes": len(episodes),
            "steps": int(sum(len(a) for a in actions)),
            "success_rate": float(np.mean([m["episode_success"] for m in episodes.values()])),
            "families": dict(Counter(m["family"] for m in episodes.values())),
            "robots": dict(Counter(m["robot"] for m in episodes.values())),
            "modality": dict(Counter(m["modality"] for m in episodes.values())),
            "records_per_family": dict(Counter(m["family"] for m in metas)),
            "templates_used": len({m["template"] for m in metas}),
            "speakers": len({m["speaker"] for m in metas}),
            "action": action_stats(np.concatenate(actions)),
        }
    elif kind == "sqa":
        out["categories"] = dict(Counter(m["category"] for m in metas))
    return out


def write_stats(root: str | Path, kind: str) -> dict:
    stats = compute_stats(root, kind)
    path = Path(root) / STATS_FILE
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(stats, indent=2, sort_keys=True) + "\n")
    tmp.replace(path)
    return stats

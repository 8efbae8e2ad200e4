"""Open-set speaker identification trials shared by the scoring training and the benchmark.

A trial set is enrolled voices (enrollment sentences), probes of those voices (robot
commands, never used for enrollment) and probes of never-enrolled strangers. The threshold
is calibrated on the strangers' scores against their nearest enrolled speaker: the
false-accept rate is theirs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import voice_data as vd
from vlas_speech.voices import Voice
from voice_rag.scoring import ScoringModel


@dataclass
class TrialSet:
    """Features of one trial set; `n_enroll` caps the enrollment clips used per voice."""

    enrolled: list[Voice]
    strangers: list[Voice]
    enroll: np.ndarray  # (E * max_enroll, D)
    probe: np.ndarray  # (E * n_probe, D)
    stranger: np.ndarray  # (S * n_stranger_probe, D)
    max_enroll: int
    n_probe: int
    n_stranger_probe: int

    @classmethod
    def build(
        cls,
        enrolled: list[Voice],
        strangers: list[Voice],
        max_enroll: int,
        n_probe: int,
        n_stranger_probe: int,
        offset: int,
        desc: str,
    ) -> TrialSet:
        e, p, s = vd.trial_clips(enrolled, strangers, max_enroll, n_probe, n_stranger_probe, offset)
        feats = vd.clip_features(e + p + s, desc=desc)
        ne, npr = len(e), len(p)
        return cls(
            enrolled,
            strangers,
            feats[:ne],
            feats[ne : ne + npr],
            feats[ne + npr :],
            max_enroll,
            n_probe,
            n_stranger_probe,
        )

    def probe_labels(self) -> np.ndarray:
        return np.repeat(np.arange(len(self.enrolled)), self.n_probe)

    def centroids(self, model: ScoringModel, n_enroll: int) -> np.ndarray:
        if n_enroll > self.max_enroll:
            raise ValueError(f"trial set has {self.max_enroll} enrollment clips, asked {n_enroll}")
        per = self.enroll.reshape(len(self.enrolled), self.max_enroll, -1)[:, :n_enroll]
        return np.stack([model.speaker_model(f) for f in per])


def trial_scores(model: ScoringModel, trials: TrialSet, n_enroll: int) -> dict:
    """Per probe of the trial set against all its enrolled speakers: the score of the nearest
    speaker (genuine probes and strangers) and whether it is the right one."""
    return gallery_scores(model, trials, n_enroll, len(trials.enrolled), 1, 0)


def gallery_scores(
    model: ScoringModel, trials: TrialSet, n_enroll: int, size: int, draws: int, seed: int
) -> dict:
    """trial_scores with only `size` of the enrolled speakers enrolled, over `draws` random
    subsets (one, all of them, when `size` is every enrolled speaker): genuine probes are
    those of the subset's speakers."""
    cents = trials.centroids(model, n_enroll)
    probe, stranger = model.project(trials.probe), model.project(trials.stranger)
    labels = trials.probe_labels()
    rng = np.random.default_rng(seed)
    runs = []
    for _ in range(1 if size >= len(cents) else draws):
        idx = np.sort(rng.choice(len(cents), min(size, len(cents)), replace=False))
        mine = np.isin(labels, idx)
        best, score = model.nearest(probe[mine], cents[idx])
        _, strange = model.nearest(stranger, cents[idx])
        hit = idx[best] == labels[mine]
        runs.append({"score": score, "stranger": strange, "top1_hit": hit})
    return {key: np.concatenate([r[key] for r in runs]) for key in runs[0]}


def evaluate(scores: dict, threshold: float) -> dict:
    """Rates at `threshold`: closed-set top-1, open-set correct (right and accepted),
    false accepts of strangers (never-enrolled voices: a known person taken for another is
    a top-1 error, measured as such), false rejects of enrolled speakers."""
    hit = scores["top1_hit"]
    accepted = scores["score"] >= threshold
    return {
        "top1": float(hit.mean()),
        "open_set_correct": float(np.mean(hit & accepted)),
        "false_accept": float(np.mean(scores["stranger"] >= threshold)),
        "false_reject": float(np.mean(~accepted)),
        "n_genuine": int(len(hit)),
        "n_stranger": int(len(scores["stranger"])),
    }


def fit_data(per_variant: int, n_sentences: int, n_commands: int) -> tuple[np.ndarray, np.ndarray]:
    """(features, voice labels) of the projection's training clips: training voices only."""
    voices = vd.fit_voices(per_variant)
    items = vd.enrollment_clips(voices, n_sentences) + vd.command_clips(voices, n_commands)
    index = {v: i for i, v in enumerate(voices)}
    return vd.clip_features(items, desc="fit"), np.array([index[v] for v, _ in items])


def calibration_trials(
    per_variant: int, n_voices: int, max_enroll: int, draws: int = 1, people: bool = False
) -> list[TrialSet]:
    """`draws` sets of `n_voices` training voices outside the fit set (`vd.calibration_sets`),
    each 2/3 enrolled and 1/3 strangers: a deployment-sized population, drawn several times
    so the threshold rests on more than a handful of false accepts."""
    k = 2 * n_voices // 3
    sets = vd.calibration_sets(n_voices, vd.fit_voices(per_variant), draws, people)
    return [
        TrialSet.build(part[:k], part[k:], max_enroll, 6, 10, 100, f"calibration {d}")
        for d, part in enumerate(sets)
    ]


def pooled(each: list[dict]) -> dict:
    """Trial scores of several trial sets, concatenated."""
    return {key: np.concatenate([s[key] for s in each]) for key in each[0]}


def fit_and_calibrate(
    config,
    fit_features: np.ndarray,
    fit_labels: np.ndarray,
    cal: list[TrialSet],
    n_enroll: int,
    gallery: tuple[int, ...] = (),
    draws: int = 20,
    gallery_fa: float = 0.005,
) -> tuple[ScoringModel, dict]:
    """Fit on training voices, then set the threshold for config.target_fa on the pooled
    calibration sets `cal`; with `gallery`, also one per number of enrolled speakers: for
    each size below the sets' own, on `draws` random subsets of every set's enrolled
    speakers, for `gallery_fa` false accepts and never above the threshold for all of them,
    then the sets' own size with that threshold."""
    from voice_rag.scoring import calibrate_threshold

    model = ScoringModel.fit(fit_features, fit_labels, config)
    scores = pooled([trial_scores(model, t, n_enroll) for t in cal])
    threshold = calibrate_threshold(scores["stranger"], config.target_fa)
    enrolled = min(len(t.enrolled) for t in cal)
    table = []
    for size in (n for n in gallery if n < enrolled):
        each = [gallery_scores(model, t, n_enroll, size, draws, i) for i, t in enumerate(cal)]
        fewer = calibrate_threshold(pooled(each)["stranger"], gallery_fa)
        table.append((size, min(fewer, threshold)))
    if gallery:
        table.append((enrolled, threshold))
    return model.with_threshold(threshold, tuple(table)), evaluate(scores, threshold)

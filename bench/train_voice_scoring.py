"""Make the shipped voice scoring model from TRAINING voices of the bank only.

    OMP_NUM_THREADS=1 python bench/train_voice_scoring.py
    # -> src/voice_rag/voice_rag/data/voice_scoring.safetensors (+ .json: config, calibration)

1. Voiceprint features (resemblyzer embedding + pitch/spectrum/rhythm cues) of `per_variant`
   training voices of every training variant, each reading `n_sentences` enrollment
   sentences and `n_commands` robot commands.
2. LDA on those clips (standardized features -> `out_dim`), cosine to centroids less each
   speaker's offset (the mean leave-one-out cosine of its enrollment clips, carried over
   to a centroid of all of them: scoring.centroid_cosine); the per-voice
   centroids of the same clips are the s-norm cohort (s-norm off by default: it lost on the
   calibration voices, see src/voice_rag/README.md).
3. The threshold: on `cal_draws` sets of `cal_voices` other training voices (each 2/3
   enrolled with `n_enroll` clips, 1/3 strangers; with `cal_people` each set is different
   people, as the users of a cell are), the lowest score whose false-accept rate over all
   their stranger probes is <= `target_fa`; and one threshold per number of enrolled
   speakers (1, 2, 3, 5, 10, 20 and the sets' 40), each on `gallery_draws` random subsets
   of every set's enrolled speakers, for `gallery_fa` false accepts and never above the
   40-speaker one: the fewer speakers a stranger is compared with, the lower its best
   score, so a small cell accepts more of its own people.
Held-out voices are never touched here; bench/bench_voice_id.py evaluates on them.
Features are cached (bench/voice_data.py), so a rerun with other settings is fast.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass

import torch
import voice_eval as ve
from voice_rag.scoring import DEFAULT_MODEL, ScoringConfig
from voice_rag.voiceprint import FEATURE_DIM

# Numbers of enrolled speakers given a threshold of their own, below the calibration sets'
# own (which keeps the pooled threshold); fit_and_calibrate adds that one.
GALLERY_SIZES = (1, 2, 3, 5, 10, 20)


@dataclass(frozen=True)
class TrainConfig:
    per_variant: int = 4
    n_sentences: int = 6
    n_commands: int = 6
    cal_voices: int = 60
    cal_draws: int = 5
    cal_people: bool = True
    n_enroll: int = 20
    out_dim: int = 48
    within_reg: float = 1e-3
    snorm: bool = False  # LDA alone beat LDA + s-norm on the calibration voices (README)
    speaker_offset: bool = True  # halved the false rejects on the calibration voices (README)
    cohort_top: int = 100
    target_fa: float = 0.01  # half the 2% target: margin for timbres calibration never saw
    gallery_draws: int = 20  # subsets of each calibration set per number of speakers
    # fewer speakers: at 1%, unseen training-bank voices had 2.2% false accepts at one speaker
    gallery_fa: float = 0.005

    def __post_init__(self):
        for name in (
            "per_variant",
            "n_sentences",
            "n_commands",
            "cal_voices",
            "cal_draws",
            "n_enroll",
            "gallery_draws",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


def scoring_config(
    t: TrainConfig, projection: str, snorm: bool, n_voices: int, speaker_offset: bool
) -> ScoringConfig:
    lda = projection == "lda"
    return ScoringConfig(
        feature_dim=FEATURE_DIM,
        out_dim=t.out_dim if lda else 256,
        projection=projection,
        within_reg=t.within_reg,
        snorm=snorm,
        speaker_offset=speaker_offset,
        cohort_top=t.cohort_top,
        target_fa=t.target_fa,
        n_train_voices=n_voices,
        clips_per_voice=t.n_sentences + t.n_commands,
    )


def _flag(text: str) -> bool:
    return text.lower() in ("1", "true", "yes")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    for name, default in asdict(TrainConfig()).items():
        kind = _flag if isinstance(default, bool) else type(default)
        p.add_argument(f"--{name.replace('_', '-')}", type=kind, default=default)
    p.add_argument("--out", default=str(DEFAULT_MODEL))
    args = vars(p.parse_args())
    out = args.pop("out")
    t = TrainConfig(**args)
    torch.set_num_threads(1)
    feats, labels = ve.fit_data(t.per_variant, t.n_sentences, t.n_commands)
    cal = ve.calibration_trials(t.per_variant, t.cal_voices, t.n_enroll, t.cal_draws, t.cal_people)
    config = scoring_config(t, "lda", t.snorm, int(labels.max()) + 1, t.speaker_offset)
    model, rates = ve.fit_and_calibrate(
        config, feats, labels, cal, t.n_enroll, GALLERY_SIZES, t.gallery_draws, t.gallery_fa
    )
    model.save(out, extra={"train": asdict(t), "calibration_on_training_voices": rates})
    summary = {"threshold": model.threshold, "gallery": model.config.gallery_thresholds}
    print(json.dumps({**summary, "calibration": rates}, indent=1))


if __name__ == "__main__":
    main()

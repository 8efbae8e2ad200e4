"""Synthesized voiceprint data for the voice-ID benchmark and the scoring-model training.

Clips are espeak-ng voices of the bank (vlas_speech.voices) speaking enrollment sentences or
robot commands, decoded by the speech frontend exactly as the node decodes /speech_cmd.
Three caches under VLAS_VOICE_CACHE (default ~/.cache/vlas_cell/voice_clips), keyed by
(voice key, text): the 16 kHz clip as int16, its resemblyzer embedding, and its cue vector
(keyed also by a hash of voiceprint.py, so changed cues never go stale). One process and one
torch thread: the machine is shared.
"""

from __future__ import annotations

import hashlib
import os
import random
from pathlib import Path

import numpy as np
from tqdm import tqdm
from vlas_speech.frontend import decode_audio, encode_wav
from vlas_speech.voices import (
    ENROLLMENT_SENTENCES,
    Voice,
    sample_voices,
    synthesize,
    training_voices,
)

# Robot commands spoken at identification time (never used for enrollment).
_ACTIONS = ("pick up", "push", "lift", "rotate", "put away", "move", "grab", "slide")
_OBJECTS = (
    "my cup",
    "the red block",
    "the blue cup",
    "my block",
    "the green block",
    "the pink cup",
)
_PLACES = ("", " to the left", " to the right", " into the drawer", " onto the plate")
COMMANDS = tuple(
    f"{'please ' if i % 3 == 0 else ''}{a} {o}{p}".strip()
    for i, (a, o, p) in enumerate((a, o, p) for a in _ACTIONS for o in _OBJECTS for p in _PLACES)
)
DEFAULT_CACHE = Path(
    os.environ.get("VLAS_VOICE_CACHE", "~/.cache/vlas_cell/voice_clips")
).expanduser()

_printer = None


def _cue_version() -> str:
    """Changes whenever voiceprint.py changes, so cached cues never go stale."""
    import voice_rag.voiceprint as vp

    return hashlib.sha1(Path(vp.__file__).read_bytes()).hexdigest()[:8]


def _save(path: Path, array: np.ndarray) -> None:
    """Write then rename, so a reader (or a killed run) never sees half a file."""
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        np.save(f, array)
    os.replace(tmp, path)


def _stem(voice: Voice, text: str, cache_dir: Path) -> Path:
    """Keyed by the exact espeak-ng arguments, so a change in how a voice is spoken misses."""
    key = " ".join(voice.espeak_args()) + "|" + text
    return cache_dir / hashlib.sha1(key.encode()).hexdigest()[:20]


def clip_samples(voice: Voice, text: str, cache_dir: Path = DEFAULT_CACHE) -> np.ndarray:
    """The clip as the node sees it: synthesized, decoded to 16 kHz float32 (cached)."""
    path = _stem(voice, text, cache_dir).with_suffix(".pcm.npy")
    if path.exists():
        return np.load(path).astype(np.float32) / 32767.0
    samples, _ = decode_audio(synthesize(text, voice))
    _save(path, np.round(np.clip(samples, -1, 1) * 32767).astype(np.int16))
    return np.round(np.clip(samples, -1, 1) * 32767).astype(np.float32) / 32767.0


def clip_wav(voice: Voice, text: str, cache_dir: Path = DEFAULT_CACHE) -> bytes:
    """The same clip as 16 kHz WAV bytes (what a /speech_cmd message carries)."""
    return encode_wav(clip_samples(voice, text, cache_dir))


def _features(voice: Voice, text: str, cache_dir: Path, cue_version: str) -> np.ndarray:
    global _printer
    from voice_rag.voiceprint import Voiceprinter, cue_features

    stem = _stem(voice, text, cache_dir)
    emb_path = stem.with_suffix(".emb.npy")
    cue_path = stem.with_suffix(f".cue-{cue_version}.npy")
    if emb_path.exists() and cue_path.exists():
        return np.concatenate([np.load(emb_path), np.load(cue_path)])
    wav = Voiceprinter.preprocess(clip_samples(voice, text, cache_dir))
    if emb_path.exists():
        emb = np.load(emb_path)
    else:
        if _printer is None:
            _printer = Voiceprinter(threads=1)
        emb = _printer.embed_wav(wav)
        _save(emb_path, emb)
    cues = cue_features(wav)
    _save(cue_path, cues)
    return np.concatenate([emb, cues])


def clip_features(
    items: list[tuple[Voice, str]], cache_dir: Path = DEFAULT_CACHE, desc: str = "clips"
) -> np.ndarray:
    """(len(items), FEATURE_DIM) voiceprint features of each (voice, text) clip."""
    cache_dir.mkdir(parents=True, exist_ok=True)
    version = _cue_version()
    rows = [
        _features(v, t, cache_dir, version)
        for v, t in tqdm(items, desc=desc, mininterval=10, leave=False)
    ]
    return np.stack(rows).astype(np.float32)


def voice_clips(
    voices: list[Voice], texts: tuple[str, ...], n: int, offset: int = 0
) -> list[tuple[Voice, str]]:
    """`n` clips per voice, each voice reading a different rotation of `texts`."""
    if n > len(texts):
        raise ValueError(f"{n} clips per voice but only {len(texts)} different texts")
    return [
        (v, texts[(offset + j * 7 + k) % len(texts)])
        for j, v in enumerate(voices)
        for k in range(n)
    ]


def enrollment_clips(voices: list[Voice], n: int) -> list[tuple[Voice, str]]:
    return voice_clips(voices, ENROLLMENT_SENTENCES, n)


def command_clips(voices: list[Voice], n: int, offset: int = 0) -> list[tuple[Voice, str]]:
    return voice_clips(voices, COMMANDS, n, offset)


def grouped_training_voices(per_variant: int, seed: int = 0) -> list[Voice]:
    """`per_variant` training voices of every training variant: the projection then sees
    voices that differ only in pitch, speed or accent, the hard cases, not just timbre."""
    by_variant: dict[str, list[Voice]] = {}
    for v in training_voices():
        by_variant.setdefault(v.variant, []).append(v)
    rng = random.Random(f"grouped:{seed}")
    return [v for name in sorted(by_variant) for v in rng.sample(by_variant[name], per_variant)]


def fit_voices(per_variant: int = 4, seed: int = 0) -> list[Voice]:
    """Training voices the projection is fitted on (and whose centroids form the cohort)."""
    return grouped_training_voices(per_variant, seed)


def calibration_sets(n: int, fit: list[Voice], draws: int, people: bool) -> list[list[Voice]]:
    """`draws` sets of `n` other training voices (none in `fit`) on which the threshold is
    calibrated. people=False: disjoint random voices, near-twins included; people=True: each
    set pairwise `distinct` (different people, as in use), sets drawn independently."""
    taken = set(fit)
    if people:
        sets = []
        for d in range(draws):
            drawn = [
                v for v in sample_voices("train", None, 1000 + d, people=True) if v not in taken
            ]
            if len(drawn) < n:
                raise ValueError(
                    f"{n} calibration people asked, {len(drawn)} left after the fit set"
                )
            sets.append(drawn[:n])
        return sets
    pool = [v for v in training_voices() if v not in taken]
    voices = random.Random("calibration:1").sample(pool, n * draws)
    return [voices[d * n : (d + 1) * n] for d in range(draws)]


def unseen_training_voices(n: int, exclude: list[Voice], seed: int = 2) -> list[Voice]:
    """`n` training-bank voices outside `exclude` (the fit and calibration voices)."""
    taken = set(exclude)
    pool = [v for v in training_voices() if v not in taken]
    return random.Random(f"unseen-train:{seed}").sample(pool, n)


def trial_clips(
    enrolled: list[Voice],
    strangers: list[Voice],
    n_enroll: int,
    n_probe: int,
    n_stranger_probe: int,
    offset: int,
) -> tuple[list, list, list]:
    """(enrollment, genuine probe, stranger probe) clips of one identification trial set;
    probes are robot commands, enrollment uses the enrollment sentences (different texts)."""
    return (
        enrollment_clips(enrolled, n_enroll),
        command_clips(enrolled, n_probe, offset),
        command_clips(strangers, n_stranger_probe, offset + 101),
    )

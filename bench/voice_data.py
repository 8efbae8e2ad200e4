"""Synthesized voiceprint data for the voice-ID benchmark and the projection training.

Clips are espeak-ng voices of the bank (vlas_speech.voices) speaking enrollment sentences or
robot commands; each clip is decoded by the speech frontend and turned into voiceprint
features. Features are cached on disk by (voice key, text), so reruns are fast.
"""

from __future__ import annotations

import hashlib
import os
import random
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from tqdm import tqdm
from vlas_speech.frontend import decode_audio
from vlas_speech.voices import ENROLLMENT_SENTENCES, Voice, synthesize, training_voices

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
DEFAULT_CACHE = Path(os.environ.get("VLAS_VOICE_CACHE", "/tmp/vlas_voice_cache"))

_printer = None


def _cue_version() -> str:
    """Changes whenever voiceprint.py changes, so cached cues never go stale."""
    import voice_rag.voiceprint as vp

    return hashlib.sha1(Path(vp.__file__).read_bytes()).hexdigest()[:8]


def _features(item: tuple[str, str, Path]) -> np.ndarray:
    """Features of one clip; the resemblyzer embedding (the slow part) and the cues are
    cached on disk separately."""
    global _printer
    from voice_rag.voiceprint import Voiceprinter, cue_features

    key, text, path = item
    cue_path = path.with_suffix(f".cue-{_cue_version()}.npy")
    if path.exists() and cue_path.exists():
        return np.concatenate([np.load(path), np.load(cue_path)])
    samples, _ = decode_audio(synthesize(text, Voice.from_key(key)))
    wav = Voiceprinter.preprocess(samples)
    if path.exists():
        emb = np.load(path)
    else:
        if _printer is None:
            _printer = Voiceprinter(threads=1)
        emb = _printer.embed_wav(wav)
        np.save(path, emb)
    cues = cue_features(wav)
    np.save(cue_path, cues)
    return np.concatenate([emb, cues])


def clip_features(
    items: list[tuple[Voice, str]], cache_dir: Path = DEFAULT_CACHE, workers: int = 2
) -> np.ndarray:
    """(len(items), FEATURE_DIM) features of each (voice, text) clip."""
    cache_dir.mkdir(parents=True, exist_ok=True)
    work = [
        (v.key, t, cache_dir / (hashlib.sha1(f"{v.key}|{t}".encode()).hexdigest()[:20] + ".npy"))
        for v, t in items
    ]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        results = pool.map(_features, work, chunksize=16)
        return np.stack(list(tqdm(results, total=len(work), desc="clips", mininterval=5)))


def voice_clips(
    voices: list[Voice], texts: tuple[str, ...], n: int, offset: int = 0
) -> list[tuple[Voice, str]]:
    """`n` clips per voice, each voice reading a different rotation of `texts`."""
    items = []
    for j, v in enumerate(voices):
        for k in range(n):
            items.append((v, texts[(offset + j * 7 + k) % len(texts)]))
    return items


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

"""Who speaks a generated sample, and what the cell knows about them.

Every clip is spoken by a random TRAINING voice of the voice bank; `draw_voice` refuses any
other voice, so held-out voices can never reach a training corpus. A speaker's knowledge is
drawn per sample (which objects they own, where they like things put), so only the
knowledge, never a fixed habit, tells a model what "my cup" means.
"""

from __future__ import annotations

import hashlib

import numpy as np
from vlas_speech.frontend import decode_audio, encode_wav
from vlas_speech.voices import Voice, held_out_voices, synthesize, training_voices
from voice_rag.knowledge import Knowledge, Ownership, Preference

# Given names for speakers; a voice keeps its name (hashed from its key) across samples.
NAMES = (
    "alice", "bob", "carol", "dave", "erin", "frank", "grace", "heidi", "ivan", "judy",
    "mallory", "niaj", "olivia", "peggy", "rupert", "sybil", "trent", "ursula", "victor",
    "wendy", "xavier", "yvonne", "zoe", "amir", "bea", "chen", "dmitri", "elena", "farah",
    "goran", "hana", "ines", "jonas", "kofi", "lena", "malik", "nora", "omar", "priya", "quinn",
)  # fmt: skip
# What a speaker may call an object of each kind ("my mug" for a cup).
ALIASES = {"cup": ("cup", "mug"), "block": ("block", "cube")}
# Where a speaker may like things put: region names of the scene, or the tray.
PLACE_PREFERENCES = ("left", "right", "center", "front", "back", "tray")
FAVORITE_COLORS = ("red", "blue", "green", "yellow", "purple", "orange", "pink", "white")


class HeldOutVoiceError(RuntimeError):
    """A held-out voice (or one outside the training split) was about to enter training data."""


def check_training_voice(voice: Voice) -> Voice:
    if voice.split != "train" or voice in _held_out_set():
        raise HeldOutVoiceError(f"voice {voice.key} is not a training voice ({voice.split})")
    return voice


_HELD_OUT: frozenset[Voice] | None = None


def _held_out_set() -> frozenset[Voice]:
    global _HELD_OUT
    if _HELD_OUT is None:
        _HELD_OUT = frozenset(held_out_voices())
    return _HELD_OUT


def draw_voice(rng: np.random.Generator) -> Voice:
    voices = training_voices()
    return check_training_voice(voices[int(rng.integers(len(voices)))])


def speaker_name(voice: Voice) -> str:
    """A readable, stable name for the person with this voice, e.g. 'grace-3f2a'."""
    digest = hashlib.sha256(voice.key.encode()).hexdigest()
    return f"{NAMES[int(digest[:8], 16) % len(NAMES)]}-{digest[8:12]}"


def speak(text: str, voice: Voice) -> bytes:
    """The clip of `text` in a training `voice`: 16 kHz mono 16-bit WAV (what consumers use)."""
    samples, _ = decode_audio(synthesize(text, check_training_voice(voice)))
    return encode_wav(samples)


def random_knowledge(
    rng: np.random.Generator,
    object_names: list[str],
    owned: dict[str, str] | None = None,
    place: str | None = None,
    extra_probability: float = 0.5,
) -> tuple[Knowledge, dict[str, str]]:
    """Knowledge with the required entries plus random distractor entries.

    `owned` maps kind -> object name the speaker must own ("cup" -> "blue cup"); `place` is a
    place preference the speaker must have. Each other kind gets a random owned object and
    a random place / favorite color appear, each with `extra_probability`. Returns the
    knowledge and the alias used for each owned kind.
    """
    owned = dict(owned or {})
    by_kind: dict[str, list[str]] = {}
    for name in object_names:
        by_kind.setdefault(name.split()[-1], []).append(name)
    for kind, names in sorted(by_kind.items()):
        if kind not in owned and kind in ALIASES and rng.random() < extra_probability:
            owned[kind] = names[int(rng.integers(len(names)))]
    aliases = {kind: str(rng.choice(ALIASES[kind])) for kind in sorted(owned)}
    ownership = [Ownership(owned[k], aliases[k]) for k in sorted(owned)]
    prefs = []
    if place is None and rng.random() < extra_probability:
        place = str(rng.choice(PLACE_PREFERENCES))
    if place is not None:
        prefs.append(Preference("place", place))
    if rng.random() < extra_probability / 2:
        prefs.append(Preference("color", str(rng.choice(FAVORITE_COLORS))))
    order = rng.permutation(len(ownership))
    return Knowledge([ownership[i] for i in order], prefs), aliases

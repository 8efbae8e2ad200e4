"""The voice bank: espeak-ng voice configurations (accent x variant x pitch x speed) and the
fixed rule that splits them into voices for training models and held-out voices.

A voice is a person for the cell: data generation draws speakers from `training_voices()`,
benchmarks and tests of generalization enroll and probe `held_out_voices()` only.

The split rule (stable, documented, no randomness):
- a variant is held out iff the first 8 hex digits of sha256("vlas-voice-split:" + variant),
  read as an integer, are divisible by 4 (about a quarter of the variants);
- training voices use the training variants with pitches 20, 30, ..., 80 and speeds
  130, 150, 170, 190 words per minute;
- held-out voices use the held-out variants with pitches 25, 35, ..., 75 and speeds 140, 160,
  180, so no held-out voice shares its variant (timbre), its pitch or its speed value with
  any training voice. All accents appear on both sides.

    v = held_out_voices()[0]            # Voice(accent='en-029', variant='Alex', ...)
    wav = synthesize("pick up my cup", v)   # WAV bytes at espeak-ng's native 22050 Hz
"""

from __future__ import annotations

import hashlib
import random
import shutil
import subprocess
from dataclasses import dataclass
from functools import lru_cache

# espeak-ng English accents (the "language" part of -v) shipped with Debian's espeak-ng-data.
ACCENTS = (
    "en-us",
    "en-gb",
    "en-gb-scotland",
    "en-gb-x-gbclan",
    "en-gb-x-rp",
    "en-gb-x-gbcwmd",
    "en-029",
    "en-us-nyc",
)
# espeak-ng voice variants (voices/!v). Left out: whisper and whisperf (unvoiced, no pitch),
# klatt and klatt6 (same output as caleb) and the one name with a space.
VARIANTS = (
    "Alex", "Alicia", "Andrea", "Andy", "Annie", "AnxiousAndy", "Demonic", "Denis", "Diogo",
    "Gene", "Gene2", "Henrique", "Hugo", "Jacky", "Lee", "Marco", "Mario", "Michael", "Mike",
    "Nguyen", "RicishayMax", "RicishayMax2", "RicishayMax3", "Storm", "Tweaky", "UniRobot",
    "adam", "anika", "anikaRobot", "announcer", "antonio", "aunty", "belinda", "benjamin",
    "boris", "caleb", "croak", "david", "ed", "edward", "edward2", "f1", "f2", "f3", "f4", "f5",
    "fast", "grandma", "grandpa", "gustave", "iven", "iven2", "iven3", "iven4", "john",
    "kaukovalta", "klatt2", "klatt3", "klatt4", "klatt5", "linda", "m1", "m2", "m3", "m4",
    "m5", "m6", "m7", "m8", "marcelo", "max", "michel", "miguel", "norbert", "pablo", "paul",
    "pedro", "quincy", "rob", "robert", "robosoft", "robosoft2", "robosoft3", "robosoft4",
    "robosoft5", "robosoft6", "robosoft7", "robosoft8", "sandro", "shelby", "steph", "steph2",
    "steph3", "travis", "victor", "zac",
)  # fmt: skip
TRAIN_PITCHES = (20, 30, 40, 50, 60, 70, 80)
HELD_OUT_PITCHES = (25, 35, 45, 55, 65, 75)
TRAIN_SPEEDS = (130, 150, 170, 190)
HELD_OUT_SPEEDS = (140, 160, 180)
SPLITS = ("train", "held_out")
DISTINCT_PITCH_GAP = 20  # espeak-ng pitch units between two people of one variant
# espeak-ng 1.51 resolves "en-gb+<variant>" to the mbrola-style "en-uk" entry and silently
# drops the variant (every en-gb voice of one pitch and speed gave the same audio); "en" is
# the same British voice (gmw/en) and honours the variant.
ESPEAK_LANGUAGE = {"en-gb": "en"}

# Phonetically varied sentences for enrolling a voice (not robot commands, so enrollment
# and the commands a person later speaks are different texts).
ENROLLMENT_SENTENCES = (
    "The birch canoe slid on the smooth planks.",
    "Glue the sheet to the dark blue background.",
    "It is easy to tell the depth of a well.",
    "These days a chicken leg is a rare dish.",
    "Rice is often served in round bowls.",
    "The juice of lemons makes fine punch.",
    "The box was thrown beside the parked truck.",
    "Four hours of steady work faced us.",
    "A large size in stockings is hard to sell.",
    "The boy was there when the sun rose.",
    "A rod is used to catch pink salmon.",
    "The source of the huge river is the clear spring.",
    "Kick the ball straight and follow through.",
    "Help the woman get back to her feet.",
    "A pot of tea helps to pass the evening.",
    "Smoky fires lack flame and heat.",
    "The soft cushion broke the man's fall.",
    "The salt breeze came across from the sea.",
    "The girl at the booth sold fifty bonds.",
    "The small pup gnawed a hole in the sock.",
    "The fish twisted and turned on the bent hook.",
    "Press the pants and sew a button on the vest.",
    "The swan dive was far short of perfect.",
    "The beauty of the view stunned the young boy.",
)


class VoiceError(ValueError):
    """A voice key or configuration outside the bank."""


@dataclass(frozen=True, order=True)
class Voice:
    """One espeak-ng voice configuration; `key` is its stable name, e.g. 'en-us+m3:p50:s160'."""

    accent: str
    variant: str
    pitch: int  # espeak-ng -p, 0..99
    speed: int  # espeak-ng -s, words per minute

    def __post_init__(self):
        if self.accent not in ACCENTS:
            raise VoiceError(f"accent {self.accent!r} not in {ACCENTS}")
        if self.variant not in VARIANTS:
            raise VoiceError(f"variant {self.variant!r} is not in the bank's VARIANTS")
        if not 0 <= self.pitch <= 99:
            raise VoiceError(f"pitch must be 0..99, got {self.pitch}")
        if not 80 <= self.speed <= 450:
            raise VoiceError(f"speed must be 80..450 words per minute, got {self.speed}")

    @property
    def key(self) -> str:
        return f"{self.accent}+{self.variant}:p{self.pitch}:s{self.speed}"

    @property
    def split(self) -> str:
        """'train', 'held_out', or 'none' for a valid configuration outside both grids."""
        held = variant_is_held_out(self.variant)
        if not held and self.pitch in TRAIN_PITCHES and self.speed in TRAIN_SPEEDS:
            return "train"
        if held and self.pitch in HELD_OUT_PITCHES and self.speed in HELD_OUT_SPEEDS:
            return "held_out"
        return "none"

    def espeak_args(self) -> list[str]:
        language = ESPEAK_LANGUAGE.get(self.accent, self.accent)
        return ["-v", f"{language}+{self.variant}", "-p", str(self.pitch), "-s", str(self.speed)]

    @classmethod
    def from_key(cls, key: str) -> Voice:
        """Parse 'accent+variant:pPITCH:sSPEED' (the inverse of `key`)."""
        try:
            name, p, s = key.strip().split(":")
            accent, variant = name.split("+", 1)
            if not (p.startswith("p") and s.startswith("s")):
                raise ValueError
            return cls(accent, variant, int(p[1:]), int(s[1:]))
        except ValueError as exc:
            if isinstance(exc, VoiceError):
                raise
            raise VoiceError(f"voice key must look like 'en-us+m3:p50:s160', got {key!r}") from exc


def variant_is_held_out(variant: str) -> bool:
    digest = hashlib.sha256(f"vlas-voice-split:{variant}".encode()).hexdigest()
    return int(digest[:8], 16) % 4 == 0


@lru_cache(maxsize=2)
def _voices(split: str) -> tuple[Voice, ...]:
    if split not in SPLITS:
        raise VoiceError(f"split must be one of {SPLITS}, got {split!r}")
    held = split == "held_out"
    pitches = HELD_OUT_PITCHES if held else TRAIN_PITCHES
    speeds = HELD_OUT_SPEEDS if held else TRAIN_SPEEDS
    variants = [v for v in VARIANTS if variant_is_held_out(v) == held]
    return tuple(
        sorted(
            Voice(a, v, p, s) for a in ACCENTS for v in variants for p in pitches for s in speeds
        )
    )


def training_voices() -> tuple[Voice, ...]:
    """Every training voice, sorted: the only voices data generation may speak with."""
    return _voices("train")


def held_out_voices() -> tuple[Voice, ...]:
    """Every held-out voice, sorted: for benchmarks and generalization tests."""
    return _voices("held_out")


def distinct(a: Voice, b: Voice) -> bool:
    """Two voices that are two people: another variant (timbre), or a pitch at least
    DISTINCT_PITCH_GAP apart. Accent and speed alone do not make another person: espeak-ng
    gives byte-identical audio for en-us and en-us-nyc on many texts, and 20 words per minute
    are not heard in a 2 s command of unknown text."""
    return a.variant != b.variant or abs(a.pitch - b.pitch) >= DISTINCT_PITCH_GAP


def sample_voices(split: str, n: int | None, seed: int = 0, people: bool = False) -> list[Voice]:
    """`n` different voices of `split` (None: as many as there are), drawn at random but the
    same for the same seed.

    people=True: `n` pairwise `distinct` voices, a population of different people: per
    variant one of the two lattices of pitches DISTINCT_PITCH_GAP apart, then random
    (variant, pitch) slots, each with a random accent and speed."""
    pool = list(_voices(split))
    if not people:
        n = len(pool) if n is None else n
        if n > len(pool):
            raise VoiceError(f"asked for {n} voices, split {split!r} has {len(pool)}")
        return random.Random(f"{split}:{seed}").sample(pool, n)
    rng = random.Random(f"{split}:{seed}:people")
    by_slot: dict[tuple[str, int], list[Voice]] = {}
    for v in pool:
        by_slot.setdefault((v.variant, v.pitch), []).append(v)
    pitches = sorted({v.pitch for v in pool})
    step = -(-DISTINCT_PITCH_GAP // (pitches[1] - pitches[0]))
    slots = []
    for variant in sorted({v.variant for v in pool}):
        start = rng.randrange(step)
        slots += [(variant, p) for p in pitches[start::step]]
    n = len(slots) if n is None else n
    if n > len(slots):
        raise VoiceError(f"asked for {n} distinct people, split {split!r} has {len(slots)}")
    return [rng.choice(by_slot[slot]) for slot in rng.sample(slots, n)]


def synthesize(text: str, voice: Voice, timeout_s: float = 30.0) -> bytes:
    """Speak `text` in `voice` with espeak-ng; returns a WAV file (16-bit, 22050 Hz, mono)."""
    if not text.strip():
        raise VoiceError("nothing to say: empty text")
    exe = shutil.which("espeak-ng")
    if exe is None:
        raise RuntimeError("espeak-ng is not installed (scripts/setup_debian.sh installs it)")
    proc = subprocess.run(
        [exe, *voice.espeak_args(), "--stdout", text],
        capture_output=True,
        timeout=timeout_s,
        check=False,
    )
    if proc.returncode != 0 or len(proc.stdout) <= 44:
        err = proc.stderr.decode(errors="replace").strip()
        raise RuntimeError(f"espeak-ng failed for {voice.key}: rc={proc.returncode} {err}")
    return proc.stdout

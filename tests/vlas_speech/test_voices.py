"""The voice bank: a stable, disjoint train/held-out split and real espeak-ng synthesis."""

import hashlib

import pytest
from vlas_speech.frontend import decode_audio
from vlas_speech.voices import (
    ACCENTS,
    HELD_OUT_PITCHES,
    HELD_OUT_SPEEDS,
    SPLITS,
    TRAIN_PITCHES,
    TRAIN_SPEEDS,
    Voice,
    VoiceError,
    distinct,
    held_out_voices,
    sample_voices,
    synthesize,
    training_voices,
    variant_is_held_out,
)


def test_split_is_disjoint_in_variant_pitch_and_speed():
    train, held = training_voices(), held_out_voices()
    assert len(train) > 10000 and len(held) > 2000
    assert not {v.variant for v in train} & {v.variant for v in held}
    assert not {v.pitch for v in train} & {v.pitch for v in held}
    assert not {v.speed for v in train} & {v.speed for v in held}
    assert {v.pitch for v in held} == set(HELD_OUT_PITCHES)
    assert {v.speed for v in train} == set(TRAIN_SPEEDS) and set(TRAIN_PITCHES)
    assert {v.speed for v in held} == set(HELD_OUT_SPEEDS)
    assert all(v.split == "train" for v in train[::97])
    assert all(v.split == "held_out" for v in held[::31])
    assert Voice("en-us", train[0].variant, 55, 160).split == "none"


def test_split_rule_is_the_documented_hash():
    for v in ("m3", "f2", "Annie", "klatt4"):
        digest = hashlib.sha256(f"vlas-voice-split:{v}".encode()).hexdigest()
        assert variant_is_held_out(v) == (int(digest[:8], 16) % 4 == 0)


def test_sampling_is_deterministic_and_distinct():
    a = sample_voices("held_out", 60, seed=3)
    assert a == sample_voices("held_out", 60, seed=3)
    assert a != sample_voices("held_out", 60, seed=4)
    assert len(set(a)) == 60 and all(v.split == "held_out" for v in a)
    with pytest.raises(VoiceError, match="split"):
        sample_voices("test", 1)


@pytest.mark.parametrize("split", SPLITS)
def test_people_sampling_gives_pairwise_distinct_voices(split):
    people = sample_voices(split, 60, seed=1, people=True)
    assert people == sample_voices(split, 60, seed=1, people=True)
    assert all(v.split == split for v in people)
    assert all(distinct(a, b) for i, a in enumerate(people) for b in people[i + 1 :])
    assert len({v.accent for v in people}) > 1 and len({v.speed for v in people}) > 1
    same = sample_voices("held_out", 200, seed=1)  # the plain draw has near-twins
    assert not all(distinct(a, b) for i, a in enumerate(same) for b in same[i + 1 :])
    with pytest.raises(VoiceError, match="distinct people"):
        sample_voices("held_out", 10_000, people=True)
    everyone = sample_voices(split, None, seed=1, people=True)  # None: every person there is
    assert len(everyone) > 60 and len(set(everyone)) == len(everyone)
    assert all(distinct(a, b) for i, a in enumerate(everyone) for b in everyone[i + 1 :])


def test_keys_round_trip_and_bad_voices_are_rejected():
    v = held_out_voices()[5]
    assert Voice.from_key(v.key) == v
    for bad in ("en-us+m3", "xx+m3:p50:s160", "en-us+nope:p50:s160", "en-us+m3:p120:s160"):
        with pytest.raises(VoiceError):
            Voice.from_key(bad)


def test_synthesize_gives_speech_that_differs_by_voice():
    a, b = sample_voices("held_out", 2, seed=0)
    wa, wb = synthesize("pick up my cup", a), synthesize("pick up my cup", b)
    sa, ia = decode_audio(wa)
    assert ia.format == "WAV" and ia.source_rate == 22050 and 0.5 < ia.duration_s < 3
    assert wa != wb
    with pytest.raises(VoiceError, match="empty"):
        synthesize("  ", a)


@pytest.mark.parametrize("accent", ACCENTS)
def test_every_accent_honours_the_variant(accent):
    # espeak-ng drops the variant of "en-gb+<variant>": the bank must not speak it that way
    a, b = (Voice(accent, variant, 45, 160) for variant in ("m3", "f2"))
    assert synthesize("pick up my cup", a) != synthesize("pick up my cup", b)

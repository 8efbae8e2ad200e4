"""Voiceprint features: the numpy mel equals resemblyzer's own, the pitch tracker finds F0,
and a real espeak-ng clip gives finite features of the documented size."""

from pathlib import Path

import numpy as np
import pytest
from vlas_speech.frontend import SAMPLE_RATE, decode_audio
from vlas_speech.voices import held_out_voices, synthesize
from voice_rag.voiceprint import (
    CUE_DIM,
    FEATURE_DIM,
    NoSpeechError,
    Voiceprinter,
    cue_features,
    encoder_mel,
    pitch_track,
)


def tone(f0, seconds=1.0, harmonics=5):
    t = np.arange(int(seconds * SAMPLE_RATE)) / SAMPLE_RATE
    x = sum(np.sin(2 * np.pi * f0 * k * t) / k for k in range(1, harmonics + 1))
    return (0.3 * x / np.abs(x).max()).astype(np.float32)


def test_encoder_mel_matches_resemblyzer_librosa_mel():
    # fixtures/make_encoder_mel.py saved resemblyzer's own mel (librosa compiles for minutes)
    golden = np.load(Path(__file__).parent / "fixtures" / "encoder_mel.npz")
    ours = encoder_mel(golden["signal"])
    assert ours.shape == golden["mel"].shape
    np.testing.assert_allclose(ours, golden["mel"], rtol=2e-3, atol=1e-6)


@pytest.mark.parametrize("f0", [90.0, 150.0, 240.0])
def test_pitch_track_finds_the_fundamental(f0):
    track = pitch_track(tone(f0))
    assert len(track) > 50
    assert abs(np.median(track) - f0) / f0 < 0.01


@pytest.fixture(scope="module")
def printer():
    return Voiceprinter(threads=1)


def test_features_of_a_real_clip(printer):
    voice = held_out_voices()[0]
    samples, _ = decode_audio(synthesize("please pick up my cup", voice))
    f = printer.features(samples)
    assert f.shape == (FEATURE_DIM,) and np.isfinite(f).all()
    assert abs(np.linalg.norm(f[: FEATURE_DIM - CUE_DIM]) - 1) < 1e-5  # the unit embedding
    np.testing.assert_allclose(
        f[FEATURE_DIM - CUE_DIM :], cue_features(printer.preprocess(samples))
    )
    # the same embedding resemblyzer's own API gives
    from resemblyzer import VoiceEncoder

    ref = VoiceEncoder("cpu", verbose=False).embed_utterance(printer.preprocess(samples))
    assert float(ref @ f[: FEATURE_DIM - CUE_DIM]) > 0.999


def test_too_little_speech_is_no_speech(printer):
    with pytest.raises(NoSpeechError, match="speech"):
        printer.features(np.zeros(SAMPLE_RATE, np.float32))

"""The speech frontend: real decoding of many formats, rates and channel counts, clear
errors for bad clips, and a log-mel identical to faster-whisper's FeatureExtractor."""

import io

import numpy as np
import pytest
import soundfile as sf
from vlas_speech.frontend import (
    SAMPLE_RATE,
    AudioDecodeError,
    clip_id,
    decode_audio,
    encode_wav,
    log_mel,
)


def tone(rate: int, seconds: float = 1.0, freq: float = 440.0, amp: float = 0.5) -> np.ndarray:
    t = np.arange(int(rate * seconds)) / rate
    return (amp * np.sin(2 * np.pi * freq * t)).astype(np.float32)


def encode(x: np.ndarray, rate: int, fmt: str, subtype: str | None = None) -> bytes:
    buf = io.BytesIO()
    sf.write(buf, x, rate, format=fmt, subtype=subtype)
    return buf.getvalue()


@pytest.mark.parametrize(
    "fmt,subtype",
    [
        ("WAV", "PCM_U8"),
        ("WAV", "PCM_16"),
        ("WAV", "PCM_24"),
        ("WAV", "PCM_32"),
        ("WAV", "FLOAT"),
        ("FLAC", "PCM_16"),
        ("OGG", "VORBIS"),
    ],
)
@pytest.mark.parametrize("rate", [8000, 16000, 22050, 44100, 48000])
def test_formats_and_rates_decode_to_16k_mono_keeping_the_signal(fmt, subtype, rate):
    data = encode(tone(rate), rate, fmt, subtype)
    samples, info = decode_audio(data)
    assert samples.dtype == np.float32 and samples.ndim == 1
    assert info.source_rate == rate and info.format == fmt
    assert abs(len(samples) - SAMPLE_RATE) <= 2
    # the 440 Hz tone survives resampling: its spectrum peaks at 440 Hz with the right level
    spectrum = np.abs(np.fft.rfft(samples * np.hanning(len(samples))))
    peak_hz = np.argmax(spectrum) * SAMPLE_RATE / len(samples)
    assert abs(peak_hz - 440) < 3
    assert 0.4 < np.abs(samples[1000:-1000]).max() < 0.6


def test_stereo_and_multichannel_are_mixed_to_mono():
    left, right = tone(44100, freq=300), tone(44100, freq=700)
    samples, info = decode_audio(encode(np.stack([left, right], axis=1), 44100, "WAV"))
    assert info.channels == 2
    spectrum = np.abs(np.fft.rfft(samples))
    freqs = np.fft.rfftfreq(len(samples), 1 / SAMPLE_RATE)
    top2 = sorted(freqs[np.argsort(spectrum)[-2:]].round())
    assert top2 == [300, 700]
    six = np.stack([tone(16000, freq=500)] * 6, axis=1)
    samples, info = decode_audio(encode(six, 16000, "WAV"))
    assert info.channels == 6 and np.allclose(samples, tone(16000, freq=500), atol=1e-3)


def test_clipping_is_reported_and_samples_stay_in_range():
    x = np.clip(tone(16000, amp=3.0), -1, 1)
    samples, info = decode_audio(encode(x, 16000, "WAV", "FLOAT"))
    assert info.clipped_fraction > 0.5
    assert np.abs(samples).max() <= 1.0
    hot = tone(16000, amp=2.0)  # float WAV beyond full scale
    samples, info = decode_audio(encode(hot, 16000, "WAV", "FLOAT"))
    assert info.peak > 1.9 and np.abs(samples).max() <= 1.0


@pytest.mark.parametrize(
    "data,match",
    [
        (b"", "empty"),
        (b"this is not audio at all, just some text bytes" * 10, "not a decodable"),
        (bytes(range(256)) * 50, "not a decodable"),
        (b"RIFF\x24\x00\x00\x00WAVEfmt ", "not a decodable"),  # truncated header
    ],
)
def test_non_audio_is_a_clear_error(data, match):
    with pytest.raises(AudioDecodeError, match=match):
        decode_audio(data)


def test_silent_short_long_and_nan_clips_are_errors():
    with pytest.raises(AudioDecodeError, match="silent"):
        decode_audio(encode(np.zeros(16000, np.float32), 16000, "WAV"))
    with pytest.raises(AudioDecodeError, match="shorter"):
        decode_audio(encode(tone(16000, 0.05), 16000, "WAV"))
    with pytest.raises(AudioDecodeError, match="longer than 30"):
        decode_audio(encode(tone(8000, 31.0), 8000, "WAV"))
    with pytest.raises(AudioDecodeError, match="no audio frames|shorter"):
        decode_audio(encode(np.zeros(0, np.float32), 16000, "WAV"))
    bad = tone(16000)
    bad[100] = np.nan
    with pytest.raises(AudioDecodeError, match="non-finite"):
        decode_audio(encode(bad, 16000, "WAV", "FLOAT"))
    with pytest.raises(AudioDecodeError, match="sample rate"):
        decode_audio(encode(tone(1000), 1000, "WAV"))


def test_decode_error_is_a_value_error():
    assert issubclass(AudioDecodeError, ValueError)


def test_encode_wav_round_trips_and_clip_id_is_sha256_prefix():
    import hashlib

    x = tone(16000)
    data = encode_wav(x)
    back, info = decode_audio(data)
    assert info.subtype == "PCM_16" and np.allclose(back, x, atol=1e-4)
    assert clip_id(data) == hashlib.sha256(data).hexdigest()[:16] and len(clip_id(data)) == 16


def test_log_mel_matches_faster_whisper_feature_extractor():
    from faster_whisper.feature_extractor import FeatureExtractor

    fe = FeatureExtractor()
    rng = np.random.default_rng(0)
    for n in (400, 12345, 16000 * 3 + 7):
        x = (rng.standard_normal(n) * 0.1 * np.sin(np.arange(n) / 300)).astype(np.float32)
        ours = log_mel(x)
        theirs = fe(x)
        assert ours.shape == theirs.shape == (80, n // 160 + 1)
        np.testing.assert_allclose(ours, theirs, atol=1e-5)
        # padded to Whisper's 30 s window: zero padding on the waveform, then the transform
        padded = log_mel(x, n_frames=3000)
        ref = fe(np.pad(x, (0, 3000 * 160 - n)))[:, :3000]
        assert padded.shape == (80, 3000)
        np.testing.assert_allclose(padded, ref, atol=1e-5)


def test_log_mel_trims_and_keeps_whisper_ranges():
    x = tone(16000, 5.0)
    mel = log_mel(x, n_frames=200)
    assert mel.shape == (80, 200) and mel.dtype == np.float32
    assert mel.max() - mel.min() <= 2.0 + 1e-6  # 8 decades floor, scaled by 1/4
    with pytest.raises(ValueError, match="n_frames"):
        log_mel(x, n_frames=0)

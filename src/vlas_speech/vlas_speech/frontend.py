"""The one speech frontend: encoded clip bytes -> 16 kHz float32 mono -> Whisper log-mel.

Every consumer of /speech_cmd (voiceprint, policy, data generation) goes through here, so
a clip is decoded, resampled and featurized the same way in training and at run time.

    samples, info = decode_audio(wav_bytes)     # float32 mono at 16 kHz, in [-1, 1]
    mel = log_mel(samples, n_frames=3000)       # (80, 3000), as Whisper's encoder expects

The log-mel matches Whisper (and faster-whisper's FeatureExtractor) exactly: Hann window,
n_fft 400, hop 160, Slaney mel filters, power spectrum, log10 clamped at 1e-10, floored at
max - 8, then (x + 4) / 4. Padding to `n_frames` is done on the waveform with zeros before
the transform, as Whisper's own pipeline pads with 30 s of silence. numpy only, no torch.
"""

from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass
from functools import lru_cache
from math import gcd

import numpy as np
import soundfile as sf
from scipy.signal import resample_poly  # imported here: 1.5-3 s, not on the first clip

SAMPLE_RATE = 16000
N_FFT = 400
HOP_LENGTH = 160
N_MELS = 80
MAX_SECONDS = 30.0
MIN_SECONDS = 0.1
# Input rates we resample from; outside this the bytes are almost surely not a real clip.
MIN_RATE, MAX_RATE = 4000, 192000
# Below this peak (about -70 dBFS) a clip holds no usable speech.
SILENCE_PEAK = 3e-4
# A sample at or beyond this magnitude counts as clipped.
CLIP_LEVEL = 0.999


class AudioDecodeError(ValueError):
    """The bytes are not a usable speech clip; the message says why."""


@dataclass(frozen=True)
class AudioInfo:
    """What the clip was before conversion, and level facts a node may warn about."""

    format: str  # soundfile container: WAV, FLAC, OGG, ...
    subtype: str  # PCM_16, FLOAT, VORBIS, ...
    source_rate: int
    channels: int
    duration_s: float
    peak: float  # max |x| after mixing to mono, before clipping to [-1, 1]
    clipped_fraction: float  # share of samples at full scale


def clip_id(data: bytes) -> str:
    """First 16 hex chars of the sha256 of the clip bytes (the /vlas/context key)."""
    return hashlib.sha256(bytes(data)).hexdigest()[:16]


def decode_audio(data: bytes, max_seconds: float = MAX_SECONDS) -> tuple[np.ndarray, AudioInfo]:
    """Decode WAV (8/16/24/32-bit PCM or float), FLAC or OGG bytes to float32 mono 16 kHz.

    Raises AudioDecodeError for empty or non-audio bytes, no frames, a rate outside
    4..192 kHz, non-finite samples, a clip shorter than 0.1 s or longer than `max_seconds`,
    and a silent clip.
    """
    data = bytes(data)
    if not data:
        raise AudioDecodeError("empty clip: 0 bytes")
    try:
        with sf.SoundFile(io.BytesIO(data)) as f:
            rate, channels, fmt, subtype, n = (
                f.samplerate,
                f.channels,
                f.format,
                f.subtype,
                f.frames,
            )
            if not MIN_RATE <= rate <= MAX_RATE:
                raise AudioDecodeError(f"sample rate {rate} Hz outside {MIN_RATE}..{MAX_RATE}")
            if n > max_seconds * rate + 1:  # check before reading a huge clip
                raise AudioDecodeError(f"clip is {n / rate:.1f} s, longer than {max_seconds} s")
            audio = f.read(dtype="float32", always_2d=True)
    except AudioDecodeError:
        raise
    except (sf.LibsndfileError, RuntimeError, TypeError, ValueError) as exc:
        raise AudioDecodeError(f"not a decodable audio file ({len(data)} bytes): {exc}") from exc
    if audio.shape[0] == 0:
        raise AudioDecodeError("clip has no audio frames")
    duration = audio.shape[0] / rate
    if duration > max_seconds:
        raise AudioDecodeError(f"clip is {duration:.1f} s, longer than {max_seconds} s")
    if duration < MIN_SECONDS:
        raise AudioDecodeError(f"clip is {duration:.3f} s, shorter than {MIN_SECONDS} s")
    if not np.isfinite(audio).all():
        raise AudioDecodeError("clip holds non-finite samples")
    mono = audio.mean(axis=1) if channels > 1 else audio[:, 0]
    peak = float(np.abs(mono).max())
    if peak < SILENCE_PEAK:
        raise AudioDecodeError(f"clip is silent (peak {peak:.2e} below {SILENCE_PEAK:.0e})")
    clipped = float(np.mean(np.abs(mono) >= CLIP_LEVEL))
    mono = np.clip(mono, -1.0, 1.0)
    samples = resample(mono, rate, SAMPLE_RATE)
    info = AudioInfo(fmt, subtype, rate, channels, duration, peak, clipped)
    return samples, info


def resample(samples: np.ndarray, rate: int, target: int = SAMPLE_RATE) -> np.ndarray:
    """Polyphase resampling (Kaiser window), float32 out; identity when rates match."""
    samples = np.asarray(samples, dtype=np.float32)
    if rate == target:
        return samples
    g = gcd(int(rate), int(target))
    out = resample_poly(samples, target // g, int(rate) // g)
    return np.clip(out, -1.0, 1.0).astype(np.float32)


def encode_wav(samples: np.ndarray, rate: int = SAMPLE_RATE) -> bytes:
    """float samples in [-1, 1] (mono, or (n, channels)) -> 16-bit PCM WAV bytes."""
    buf = io.BytesIO()
    data = np.clip(np.asarray(samples, dtype=np.float32), -1.0, 1.0)
    sf.write(buf, data, int(rate), format="WAV", subtype="PCM_16")
    return buf.getvalue()


@lru_cache(maxsize=4)
def mel_filters(n_mels: int = N_MELS) -> np.ndarray:
    """(n_mels, 201) Slaney-style mel filterbank, as librosa.filters.mel(sr=16000, n_fft=400)."""
    fftfreqs = np.fft.rfftfreq(n=N_FFT, d=1.0 / SAMPLE_RATE)
    mels = np.linspace(0.0, 45.245640471924965, n_mels + 2)  # mel(0 Hz) .. mel(8 kHz)
    f_sp = 200.0 / 3
    freqs = f_sp * mels
    min_log_hz, min_log_mel, logstep = 1000.0, 1000.0 / f_sp, np.log(6.4) / 27.0
    log_t = mels >= min_log_mel
    freqs[log_t] = min_log_hz * np.exp(logstep * (mels[log_t] - min_log_mel))
    fdiff = np.diff(freqs)
    ramps = freqs[:, None] - fftfreqs[None, :]
    lower = -ramps[:-2] / fdiff[:-1, None]
    upper = ramps[2:] / fdiff[1:, None]
    weights = np.maximum(0.0, np.minimum(lower, upper))
    weights *= (2.0 / (freqs[2 : n_mels + 2] - freqs[:n_mels]))[:, None]
    return weights.astype(np.float32)


def power_spectrogram(samples: np.ndarray, pad_mode: str = "reflect") -> np.ndarray:
    """(T, 201) |STFT|^2 with a periodic Hann window, n_fft 400, hop 160, centred frames."""
    x = np.asarray(samples, dtype=np.float32).reshape(-1)
    if pad_mode == "reflect" and len(x) <= N_FFT // 2:
        pad_mode = "constant"
    x = np.pad(x, (N_FFT // 2, N_FFT // 2), mode=pad_mode)
    n = 1 + (len(x) - N_FFT) // HOP_LENGTH
    frames = np.lib.stride_tricks.as_strided(
        x, (n, N_FFT), (HOP_LENGTH * x.strides[0], x.strides[0]), writeable=False
    )
    window = np.hanning(N_FFT + 1)[:-1].astype(np.float32)
    spec = np.fft.rfft(frames * window, n=N_FFT, axis=-1).astype(np.complex64)
    return np.abs(spec) ** 2


def log_mel(samples: np.ndarray, n_frames: int | None = None) -> np.ndarray:
    """Whisper 80-bin log-mel of 16 kHz samples: (80, T) float32.

    T = len(samples) // 160 + 1 when `n_frames` is None (faster-whisper's FeatureExtractor
    with its default 160-sample padding); otherwise the waveform is zero-padded or cut so
    that exactly `n_frames` frames come out (3000 = Whisper's 30 s window).
    """
    x = np.asarray(samples, dtype=np.float32).reshape(-1)
    if n_frames is not None:
        if n_frames <= 0:
            raise ValueError(f"n_frames must be positive, got {n_frames}")
        want = n_frames * HOP_LENGTH
        x = np.pad(x, (0, want - len(x))) if len(x) < want else x[:want]
    power = power_spectrogram(np.pad(x, (0, HOP_LENGTH)))[:-1]  # Whisper drops the last frame
    mel = mel_filters() @ power.T  # (80, T)
    log_spec = np.log10(np.clip(mel, 1e-10, None))
    log_spec = np.maximum(log_spec, log_spec.max() - 8.0)
    out = ((log_spec + 4.0) / 4.0).astype(np.float32)
    if n_frames is not None:
        out = out[:, :n_frames]
    return out

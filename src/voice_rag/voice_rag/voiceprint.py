"""Voiceprint features of one clip: resemblyzer's pretrained speaker embedding plus pitch and
long-term spectrum statistics.

resemblyzer (weights ship in the wheel) is the base. On espeak-ng voices, which differ mostly
in pitch, speed and formant settings, its embedding alone separates voices poorly (DESIGN.md
section 4), so each clip also yields cues the synthetic voices do differ in: F0 statistics
and the long-term average mel spectrum shape. `scoring.py` projects the concatenation with a
projection trained on training voices only.

    vp = Voiceprinter()
    feats = vp.features(samples_16k)     # (FEATURE_DIM,) float32

The mel spectrogram the encoder takes is computed here with numpy (identical to resemblyzer's
librosa call, see tests), which keeps librosa's first-call compile and memory out of the node.
"""

from __future__ import annotations

import numpy as np
from vlas_speech.frontend import SAMPLE_RATE, mel_filters, power_spectrogram

EMBED_DIM = 256
N_MELS_ENC = 40
PITCH_PERCENTILES = (5, 25, 50, 75, 95)
N_PITCH = len(PITCH_PERCENTILES) + 2  # log2 F0 percentiles, std, voiced fraction
N_MOD = 8  # energy-envelope modulation spectrum bands, 1..16 Hz (speaking rate)
N_RHYTHM = 3  # spectral flux, voiced run length, voiced runs per second
CUE_DIM = N_PITCH + 2 * N_MELS_ENC + N_MOD + N_RHYTHM
FEATURE_DIM = EMBED_DIM + CUE_DIM
MIN_SPEECH_S = 0.3
F0_MIN, F0_MAX = 60.0, 500.0
FRAME_RATE = 100  # 10 ms frames


class NoSpeechError(ValueError):
    """The clip holds too little voiced audio to identify a speaker."""


def encoder_mel(samples: np.ndarray) -> np.ndarray:
    """(T, 40) mel power frames exactly as resemblyzer.audio.wav_to_mel_spectrogram."""
    power = power_spectrogram(samples, pad_mode="constant")  # (T, 201)
    return (power @ mel_filters(N_MELS_ENC).T).astype(np.float32)


def pitch_track(samples: np.ndarray, frame: int = 640, hop: int = 160) -> np.ndarray:
    """F0 in Hz of voiced frames (normalized autocorrelation peak > 0.5), numpy only."""
    x = np.asarray(samples, dtype=np.float32)
    if len(x) < frame:
        return np.zeros(0, dtype=np.float32)
    n = 1 + (len(x) - frame) // hop
    frames = np.lib.stride_tricks.as_strided(x, (n, frame), (hop * x.strides[0], x.strides[0]))
    rms = np.sqrt(np.mean(frames**2, axis=1))
    loud = rms > 0.1 * rms.max()
    frames = frames[loud] * np.hanning(frame).astype(np.float32)
    if len(frames) == 0:
        return np.zeros(0, dtype=np.float32)
    spec = np.fft.rfft(frames, n=2 * frame, axis=1)
    ac = np.fft.irfft(np.abs(spec) ** 2, axis=1)[:, :frame]
    # Unbias for the shrinking overlap, then normalize by the zero lag.
    ac = ac / np.maximum(ac[:, :1], 1e-12) / np.maximum(1 - np.arange(frame) / frame, 0.5)
    lo, hi = int(SAMPLE_RATE / F0_MAX), int(SAMPLE_RATE / F0_MIN)
    seg = ac[:, lo:hi]
    k = np.argmax(seg, axis=1)
    peak = seg[np.arange(len(seg)), k]
    # Parabolic interpolation around the peak for sub-sample lag.
    km, kp = np.clip(k - 1, 0, seg.shape[1] - 1), np.clip(k + 1, 0, seg.shape[1] - 1)
    a, b, c = seg[np.arange(len(seg)), km], peak, seg[np.arange(len(seg)), kp]
    denom = a - 2 * b + c
    shift = np.where(np.abs(denom) > 1e-9, 0.5 * (a - c) / np.where(denom == 0, 1, denom), 0.0)
    lag = lo + k + np.clip(shift, -0.5, 0.5)
    voiced = peak > 0.5
    return (SAMPLE_RATE / lag[voiced]).astype(np.float32)


def pitch_stats(f0: np.ndarray, n_frames: int) -> np.ndarray:
    """log2 F0 percentiles, their std and the voiced fraction (the pitch of a voice)."""
    if len(f0) < 5:
        return np.array([7.0] * len(PITCH_PERCENTILES) + [0.0, 0.0], dtype=np.float32)
    lf = np.log2(f0)
    pct = np.percentile(lf, PITCH_PERCENTILES)
    return np.array([*pct, lf.std(), len(f0) / max(1, n_frames)], dtype=np.float32)


def spectrum_stats(mel: np.ndarray) -> np.ndarray:
    """Long-term mean (shape only, level removed) and std of log-mel over loud frames."""
    energy = mel.sum(axis=1)
    loud = mel[energy > 0.05 * energy.max()]
    logm = np.log10(loud + 1e-10)
    mean = logm.mean(axis=0)
    return np.concatenate([mean - mean.mean(), logm.std(axis=0)]).astype(np.float32)


def rhythm_stats(mel: np.ndarray) -> np.ndarray:
    """Speaking-rate cues: envelope modulation spectrum, spectral flux, voiced run lengths."""
    env = np.log10(mel.sum(axis=1) + 1e-10)
    env = env - env.mean()
    n = max(len(env), 4 * FRAME_RATE)
    power = np.abs(np.fft.rfft(env * np.hanning(len(env)), n=n)) ** 2
    freqs = np.fft.rfftfreq(n, d=1.0 / FRAME_RATE)
    edges = np.geomspace(1.0, 16.0, N_MOD + 1)
    bands = np.array(
        [
            power[(freqs >= lo) & (freqs < hi)].sum()
            for lo, hi in zip(edges[:-1], edges[1:], strict=True)
        ]
    )
    bands = bands / max(bands.sum(), 1e-12)
    logm = np.log10(mel + 1e-10)
    flux = np.abs(np.diff(logm, axis=0)).mean() if len(logm) > 1 else 0.0
    loud = env > np.percentile(env, 30)
    edges_on = np.flatnonzero(np.diff(loud.astype(np.int8)) == 1)
    runs = max(1, len(edges_on))
    run_len = loud.sum() / runs / FRAME_RATE
    rate = runs / (len(env) / FRAME_RATE)
    return np.concatenate([bands, [flux, run_len, rate]]).astype(np.float32)


def cue_features(wav: np.ndarray) -> np.ndarray:
    """(CUE_DIM,) pitch, spectrum and rhythm cues of a preprocessed 16 kHz waveform."""
    mel = encoder_mel(wav)
    return np.concatenate(
        [pitch_stats(pitch_track(wav), len(mel)), spectrum_stats(mel), rhythm_stats(mel)]
    ).astype(np.float32)


class Voiceprinter:
    """resemblyzer's pretrained VoiceEncoder (CPU) plus the pitch and spectrum cues."""

    def __init__(self, threads: int = 1):
        import torch
        from resemblyzer.voice_encoder import VoiceEncoder

        torch.set_num_threads(max(1, int(threads)))
        self._torch = torch
        self._encoder = VoiceEncoder("cpu", verbose=False)
        self._encoder.eval()

    @staticmethod
    def preprocess(samples: np.ndarray) -> np.ndarray:
        """resemblyzer's own preprocessing: volume to -30 dBFS (raise only), long silences cut."""
        from resemblyzer.audio import normalize_volume, trim_long_silences

        wav = normalize_volume(np.asarray(samples, dtype=np.float32), -30, increase_only=True)
        wav = trim_long_silences(np.clip(wav, -1.0, 1.0))
        if len(wav) < MIN_SPEECH_S * SAMPLE_RATE:
            raise NoSpeechError(
                f"only {len(wav) / SAMPLE_RATE:.2f} s of speech after silence removal, "
                f"need {MIN_SPEECH_S} s"
            )
        return wav.astype(np.float32)

    def embed_wav(self, wav: np.ndarray) -> np.ndarray:
        """(256,) L2-normed embedding of a preprocessed waveform, as embed_utterance gives."""
        wav_slices, mel_slices = self._encoder.compute_partial_slices(len(wav), 1.3, 0.75)
        if wav_slices[-1].stop >= len(wav):
            wav = np.pad(wav, (0, wav_slices[-1].stop - len(wav)))
        mel = encoder_mel(wav)
        batch = np.stack([mel[s] for s in mel_slices])
        with self._torch.no_grad():
            partials = self._encoder(self._torch.from_numpy(batch)).numpy()
        emb = partials.mean(axis=0)
        return (emb / np.linalg.norm(emb)).astype(np.float32)

    def features(self, samples: np.ndarray) -> np.ndarray:
        """(FEATURE_DIM,) [resemblyzer embedding, cues] of a 16 kHz clip."""
        wav = self.preprocess(samples)
        return np.concatenate([self.embed_wav(wav), cue_features(wav)]).astype(np.float32)

"""Voice activity segmentation: a stream of 16 kHz samples in, whole utterances out.

A plain state machine over fixed frames, so it is tested on synthetic audio without a
microphone:

- idle: frames go into a pre-roll ring; when `start_ratio` of the ring is speech, an
  utterance starts and keeps the ring (the onset is not clipped);
- speaking: every frame is kept; when at most `end_ratio` of the last `hangover_s` is
  speech (isolated false detections in noise do not hold it open), it ends; reaching
  `max_utterance_s` cuts it there (the next one starts fresh);
- an utterance shorter than `min_utterance_s` of audio is dropped as a click or a cough.

    seg = Segmenter(SegmenterConfig())
    for utt in seg.feed(chunk):      # any chunk size
        publish(utt.samples)
    tail = seg.flush()               # end of stream: the open utterance, if long enough
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from vlas_speech.frontend import SAMPLE_RATE


@dataclass(frozen=True)
class SegmenterConfig:
    aggressiveness: int = 3  # webrtcvad mode 0 (lenient) .. 3 (strict); 2 holds open on hiss
    frame_ms: int = 30  # webrtcvad takes 10, 20 or 30 ms frames
    pre_roll_s: float = 0.3  # audio kept from before the onset
    start_ratio: float = 0.6  # share of the pre-roll ring that must be speech to start
    hangover_s: float = 0.6  # this much (mostly) non-speech ends an utterance
    end_ratio: float = 0.15  # "mostly": at most this share of the hangover window is speech
    min_utterance_s: float = 0.4
    max_utterance_s: float = 15.0

    def __post_init__(self):
        if self.aggressiveness not in (0, 1, 2, 3):
            raise ValueError(f"aggressiveness must be 0..3, got {self.aggressiveness}")
        if self.frame_ms not in (10, 20, 30):
            raise ValueError(f"frame_ms must be 10, 20 or 30, got {self.frame_ms}")
        for name in ("pre_roll_s", "hangover_s", "min_utterance_s", "max_utterance_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0 < self.start_ratio <= 1:
            raise ValueError(f"start_ratio must be in (0, 1], got {self.start_ratio}")
        if not 0 <= self.end_ratio < self.start_ratio:
            raise ValueError(f"end_ratio must be in [0, start_ratio), got {self.end_ratio}")
        if self.max_utterance_s <= self.min_utterance_s:
            raise ValueError(
                f"max_utterance_s ({self.max_utterance_s}) must exceed min_utterance_s "
                f"({self.min_utterance_s})"
            )

    @property
    def frame_len(self) -> int:
        return SAMPLE_RATE * self.frame_ms // 1000

    def frames(self, seconds: float) -> int:
        return max(1, round(seconds * 1000 / self.frame_ms))


@dataclass(frozen=True)
class Utterance:
    samples: np.ndarray  # float32, 16 kHz mono
    start_s: float  # stream time of the first kept sample
    end_reason: str  # "silence", "max_length" or "flush"

    @property
    def duration_s(self) -> float:
        return len(self.samples) / SAMPLE_RATE


def webrtc_detector(aggressiveness: int) -> Callable[[bytes], bool]:
    import webrtcvad

    vad = webrtcvad.Vad(aggressiveness)
    return lambda pcm: vad.is_speech(pcm, SAMPLE_RATE)


class Segmenter:
    """Feed samples, get utterances; `is_speech` defaults to webrtcvad on 16-bit PCM frames."""

    def __init__(self, config: SegmenterConfig, is_speech: Callable[[bytes], bool] | None = None):
        self.config = config
        self._is_speech = is_speech or webrtc_detector(config.aggressiveness)
        self._pending = np.zeros(0, dtype=np.float32)
        self._ring: deque[tuple[np.ndarray, bool]] = deque(maxlen=config.frames(config.pre_roll_s))
        self._frames: list[np.ndarray] = []
        self._recent: deque[bool] = deque(maxlen=config.frames(config.hangover_s))
        self._last_speech = 0  # frames kept up to and including the last speech frame
        self._frame_index = 0  # frames seen since the stream started
        self._start_frame = 0
        self.speaking = False

    def feed(self, samples: np.ndarray) -> Iterator[Utterance]:
        """Consume any number of float samples in [-1, 1]; yield each utterance that ended."""
        x = np.concatenate([self._pending, np.asarray(samples, dtype=np.float32).reshape(-1)])
        n = self.config.frame_len
        whole = len(x) // n * n
        self._pending = x[whole:]
        for i in range(0, whole, n):
            utt = self._step(x[i : i + n])
            if utt is not None:
                yield utt

    def flush(self) -> Utterance | None:
        """End of stream: return the open utterance if it is long enough."""
        utt = self._finish("flush") if self.speaking else None
        self._ring.clear()
        self._pending = np.zeros(0, dtype=np.float32)
        return utt

    def _step(self, frame: np.ndarray) -> Utterance | None:
        cfg = self.config
        pcm = (np.clip(frame, -1, 1) * 32767).astype("<i2").tobytes()
        speech = bool(self._is_speech(pcm))
        self._frame_index += 1
        if not self.speaking:
            self._ring.append((frame, speech))
            voiced = sum(s for _, s in self._ring)
            if len(self._ring) == self._ring.maxlen and voiced >= cfg.start_ratio * len(self._ring):
                self.speaking = True
                self._frames = [f for f, _ in self._ring]
                self._start_frame = self._frame_index - len(self._ring)
                self._last_speech = len(self._frames)
                self._ring.clear()
                self._recent.clear()
            return None
        self._frames.append(frame)
        self._recent.append(speech)
        if speech:
            self._last_speech = len(self._frames)
        recent = self._recent
        if len(recent) == recent.maxlen and sum(recent) <= cfg.end_ratio * len(recent):
            return self._finish("silence")
        if len(self._frames) >= cfg.frames(cfg.max_utterance_s):
            return self._finish("max_length")
        return None

    def _finish(self, reason: str) -> Utterance | None:
        cfg = self.config
        frames = self._frames
        if reason == "silence":  # drop the trailing non-speech beyond a short tail
            frames = frames[: self._last_speech + cfg.frames(0.2)]
        self.speaking = False
        self._frames = []
        self._recent.clear()
        start_s = self._start_frame * cfg.frame_len / SAMPLE_RATE
        if not frames:
            return None
        samples = np.concatenate(frames)
        if len(samples) < cfg.min_utterance_s * SAMPLE_RATE:
            return None
        return Utterance(samples, start_s, reason)

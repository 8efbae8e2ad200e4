"""Where utterances come from: audio files, a directory of them, stdin, or a live stream
(microphone or raw PCM on stdin) cut into utterances by the voice activity segmenter.

Each source yields whole encoded audio files (bytes), exactly what one /speech_cmd message
carries. No rclpy here.
"""

from __future__ import annotations

import queue
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from vlas_speech.frontend import SAMPLE_RATE, decode_audio, encode_wav
from vlas_speech.vad import Segmenter, SegmenterConfig

AUDIO_SUFFIXES = (".wav", ".flac", ".ogg", ".oga")
RAW_CHUNK = 1600  # 100 ms of 16-bit samples per stdin read


def file_clips(paths: Iterable[str | Path], segmenter: Segmenter | None = None) -> Iterator[bytes]:
    """Each file as one clip, or, with a segmenter, each utterance found in it."""
    for path in paths:
        data = Path(path).read_bytes()
        if segmenter is None:
            yield data
            continue
        samples, _ = decode_audio(data, max_seconds=3600.0)
        yield from segment_stream([samples], segmenter)


def directory_files(directory: str | Path) -> list[Path]:
    """Audio files of a directory (not recursive), sorted by name."""
    d = Path(directory)
    if not d.is_dir():
        raise NotADirectoryError(f"{d} is not a directory")
    return sorted(p for p in d.iterdir() if p.is_file() and p.suffix.lower() in AUDIO_SUFFIXES)


def stdin_clip() -> bytes:
    """One whole audio file read from stdin (e.g. `speak ... --out - | audio_capture`)."""
    return sys.stdin.buffer.read()


def raw_stdin_chunks(stream=None) -> Iterator[np.ndarray]:
    """16 kHz mono signed 16-bit little-endian PCM from stdin (e.g. from arecord or sox)."""
    stream = stream or sys.stdin.buffer
    while True:
        data = stream.read(RAW_CHUNK * 2)
        if not data:
            return
        data = data[: len(data) // 2 * 2]
        yield np.frombuffer(data, dtype="<i2").astype(np.float32) / 32768.0


def segment_stream(chunks: Iterable[np.ndarray], segmenter: Segmenter) -> Iterator[bytes]:
    """Cut a stream of 16 kHz sample chunks into utterances, each encoded as a WAV file."""
    for chunk in chunks:
        for utt in segmenter.feed(chunk):
            yield encode_wav(utt.samples, SAMPLE_RATE)
    tail = segmenter.flush()
    if tail is not None:
        yield encode_wav(tail.samples, SAMPLE_RATE)


class Microphone:
    """sounddevice (PortAudio) input at 16 kHz mono; chunks queue up for the segmenter."""

    def __init__(self, device: str = "", block_s: float = 0.03):
        import sounddevice as sd

        self.chunks: queue.Queue[np.ndarray] = queue.Queue(maxsize=1000)
        self.overflows = 0
        dev = int(device) if device.isdigit() else (device or None)
        self._stream = sd.InputStream(
            samplerate=SAMPLE_RATE,
            channels=1,
            dtype="float32",
            blocksize=int(block_s * SAMPLE_RATE),
            device=dev,
            callback=self._callback,
        )
        self._stream.start()

    def _callback(self, indata, frames, time_info, status) -> None:
        if status.input_overflow:
            self.overflows += 1
        try:
            self.chunks.put_nowait(indata[:, 0].copy())
        except queue.Full:
            self.overflows += 1

    def drain(self) -> list[np.ndarray]:
        out = []
        while True:
            try:
                out.append(self.chunks.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        self._stream.stop()
        self._stream.close()


def make_segmenter(**overrides) -> Segmenter:
    return Segmenter(SegmenterConfig(**overrides))

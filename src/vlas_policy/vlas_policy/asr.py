"""The ASR cascade baseline: faster-whisper on the same Whisper-base weights, speech -> text.

The paper's "VLA with ASR" row: transcribe the instruction, then give the text to the
text-only VLA. VLAS itself never transcribes; this exists to be measured against it.

    asr = WhisperAsr(threads=2)
    asr.transcribe(samples_16k)   # "lift the red block"
"""

from __future__ import annotations

import re

import numpy as np

from vlas_policy.model.speech_encoder import whisper_base_dir

PAD_S = 0.5  # silence around the clip, as a VAD pre-roll gives: Whisper then keeps word one


def normalize(text: str) -> str:
    """Lower case words without punctuation, as the project's instructions are written."""
    return " ".join(re.sub(r"[^a-z0-9' ]+", " ", text.lower()).split())


def word_error_rate(reference: str, hypothesis: str) -> float:
    """Word-level edit distance over the reference length (both normalized first)."""
    ref, hyp = normalize(reference).split(), normalize(hypothesis).split()
    row = list(range(len(hyp) + 1))
    for i, r in enumerate(ref, 1):
        prev, row[0] = row[0], i
        for j, h in enumerate(hyp, 1):
            prev, row[j] = row[j], min(row[j] + 1, row[j - 1] + 1, prev + (r != h))
    return row[-1] / max(1, len(ref))


class WhisperAsr:
    """Greedy English transcription with faster-whisper (CTranslate2), offline."""

    def __init__(self, device: str = "cpu", threads: int = 0, beam_size: int = 1):
        from faster_whisper import WhisperModel

        self.model = WhisperModel(
            str(whisper_base_dir()), device=device, compute_type="float32", cpu_threads=threads
        )
        self.beam_size = beam_size

    def transcribe(self, samples: np.ndarray) -> str:
        """(n,) float32 16 kHz mono -> normalized transcript."""
        pad = np.zeros(int(PAD_S * 16000), np.float32)
        audio = np.concatenate([pad, np.asarray(samples, dtype=np.float32).reshape(-1), pad])
        segments, _ = self.model.transcribe(
            audio,
            language="en",
            beam_size=self.beam_size,
            vad_filter=False,
            condition_on_previous_text=False,
        )
        return normalize(" ".join(s.text for s in segments))

"""The ASR cascade baseline transcribes a synthesized instruction offline."""

from vlas_policy.asr import WhisperAsr, normalize, word_error_rate
from vlas_speech.frontend import decode_audio
from vlas_speech.voices import Voice, synthesize


def test_normalize_and_word_error_rate():
    assert normalize(" Lift the RED block. ") == "lift the red block"
    assert word_error_rate("lift the red block", "Lift the red block!") == 0.0
    assert word_error_rate("lift the red block", "the red lock") == 0.5  # one deletion, one sub
    assert word_error_rate("pick up", "please pick it up") == 1.0  # two insertions


def test_whisper_base_transcribes_a_clear_voice():
    samples, _ = decode_audio(synthesize("lift the red block", Voice("en-us", "m3", 50, 160)))
    hyp = WhisperAsr(threads=1).transcribe(samples)
    assert word_error_rate("lift the red block", hyp) <= 0.25, hyp

"""Clip sources (files, a directory, stdin, raw PCM cut by VAD) and the speak CLI."""

import io

import numpy as np
import pytest
from vlas_speech.frontend import SAMPLE_RATE, decode_audio, encode_wav
from vlas_speech.speak import main as speak
from vlas_speech.vad import Segmenter, SegmenterConfig
from vlas_speech.voices import Voice, synthesize

from vlas_speech import sources

VOICE = Voice("en-us", "m3", 50, 160)


@pytest.fixture(scope="module")
def two_utterances():
    """One 16 kHz stream: silence, utterance, 1 s silence, utterance, silence."""
    parts = [decode_audio(synthesize(t, VOICE))[0] for t in ("pick up my cup", "lift the block")]
    gap = np.zeros(SAMPLE_RATE, np.float32)
    return np.concatenate([gap, parts[0], gap, parts[1], gap])


def test_files_and_directories(tmp_path, two_utterances):
    (tmp_path / "b.wav").write_bytes(encode_wav(two_utterances))
    (tmp_path / "a.flac").write_bytes(b"x")
    (tmp_path / "notes.txt").write_text("not audio")
    (tmp_path / "sub.wav").mkdir()
    files = sources.directory_files(tmp_path)
    assert [f.name for f in files] == ["a.flac", "b.wav"]
    whole = list(sources.file_clips([tmp_path / "b.wav"]))
    assert whole == [(tmp_path / "b.wav").read_bytes()]
    cut = list(sources.file_clips([tmp_path / "b.wav"], Segmenter(SegmenterConfig())))
    assert len(cut) == 2 and all(0.5 < decode_audio(c)[1].duration_s < 2.5 for c in cut)
    with pytest.raises(NotADirectoryError):
        sources.directory_files(tmp_path / "b.wav")


def test_raw_pcm_stream_is_cut_into_utterances(two_utterances):
    pcm = (two_utterances * 32767).astype("<i2").tobytes() + b"\x01"  # odd trailing byte
    chunks = list(sources.raw_stdin_chunks(io.BytesIO(pcm)))
    assert sum(len(c) for c in chunks) == len(two_utterances)
    clips = list(sources.segment_stream(chunks, Segmenter(SegmenterConfig())))
    assert len(clips) == 2


def test_speak_writes_the_voice_to_a_file_or_stdout(tmp_path, capsysbinary):
    out = tmp_path / "cmd.wav"
    assert speak(["speak", "push the red block", "--voice", VOICE.key, "--out", str(out)]) == 0
    assert out.read_bytes() == synthesize("push the red block", VOICE)
    argv = ["speak", "hello", "--accent", "en-029", "--variant", "f2", "--pitch", "35"]
    assert speak([*argv, "--speed", "140", "--out", "-"]) == 0
    data = capsysbinary.readouterr().out
    assert data == synthesize("hello", Voice("en-029", "f2", 35, 140))
    assert speak(["speak", "hi", "--voice", "en-us+nobody:p50:s160", "--out", "-"]) == 1
    assert speak(["speak", "   ", "--out", "-"]) == 1

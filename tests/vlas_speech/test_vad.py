"""Voice activity segmentation on synthetic streams: real espeak-ng speech between
silences and noise, fed in odd chunk sizes through webrtcvad."""

import numpy as np
import pytest
from vlas_speech.frontend import SAMPLE_RATE, decode_audio
from vlas_speech.sources import segment_stream
from vlas_speech.vad import Segmenter, SegmenterConfig
from vlas_speech.voices import Voice, synthesize


@pytest.fixture(scope="module")
def speech():
    v = Voice("en-us", "m3", 50, 160)
    return [
        decode_audio(synthesize(t, v))[0] for t in ("pick up my cup", "push the red block left")
    ]


def silence(seconds, rng, level=1e-3):
    return (rng.standard_normal(int(seconds * SAMPLE_RATE)) * level).astype(np.float32)


def feed_all(seg, stream, chunk):
    out = []
    for i in range(0, len(stream), chunk):
        out.extend(seg.feed(stream[i : i + chunk]))
    tail = seg.flush()
    return out + ([tail] if tail else [])


@pytest.mark.parametrize("chunk", [160, 480, 1111, 16000])
def test_two_utterances_between_silences_come_out_whole(speech, chunk):
    rng = np.random.default_rng(0)
    a, b = speech
    stream = np.concatenate([silence(1.0, rng), a, silence(1.5, rng), b, silence(1.0, rng)])
    utts = feed_all(Segmenter(SegmenterConfig()), stream, chunk)
    assert len(utts) == 2
    assert [u.end_reason for u in utts] == ["silence", "silence"]
    for u, ref, start in zip(utts, (a, b), (1.0, 1.0 + len(a) / SAMPLE_RATE + 1.5), strict=True):
        # onset kept thanks to the pre-roll, ends soon after the speech
        assert u.start_s <= start + 0.05
        assert len(ref) / SAMPLE_RATE - 0.1 <= u.duration_s <= len(ref) / SAMPLE_RATE + 1.2


def test_pre_roll_keeps_audio_before_the_onset(speech):
    rng = np.random.default_rng(1)
    a = speech[0]
    stream = np.concatenate([silence(1.0, rng), a, silence(1.0, rng)])
    short = feed_all(Segmenter(SegmenterConfig(pre_roll_s=0.09, start_ratio=0.6)), stream, 480)
    long = feed_all(Segmenter(SegmenterConfig(pre_roll_s=0.6, start_ratio=0.3)), stream, 480)
    assert len(short) == len(long) == 1
    assert long[0].start_s < short[0].start_s


def test_a_short_click_is_dropped_and_a_pause_within_hangover_does_not_split(speech):
    rng = np.random.default_rng(2)
    a, b = speech
    click = a[: int(0.2 * SAMPLE_RATE)]
    stream = np.concatenate([silence(1.0, rng), click, silence(1.0, rng)])
    assert feed_all(Segmenter(SegmenterConfig(min_utterance_s=0.6)), stream, 480) == []
    joined = np.concatenate([silence(0.5, rng), a, silence(0.25, rng), b, silence(1.0, rng)])
    # espeak-ng pads each clip with silence: the real pause here is about 0.6 s
    utts = feed_all(Segmenter(SegmenterConfig(hangover_s=1.2)), joined, 480)
    assert len(utts) == 1


def test_max_length_cuts_a_long_utterance(speech):
    rng = np.random.default_rng(3)
    long = np.concatenate([speech[0], speech[1]] * 4)  # about 12 s of talk
    stream = np.concatenate([silence(0.5, rng), long, silence(1.0, rng)])
    utts = feed_all(Segmenter(SegmenterConfig(max_utterance_s=3.0, hangover_s=1.5)), stream, 480)
    assert len(utts) >= 3
    assert all(u.duration_s <= 3.0 + 1e-6 for u in utts)
    assert utts[0].end_reason == "max_length"


def test_stream_ending_mid_utterance_is_flushed(speech):
    rng = np.random.default_rng(4)
    stream = np.concatenate([silence(0.5, rng), speech[1]])
    utts = feed_all(Segmenter(SegmenterConfig()), stream, 480)
    assert len(utts) == 1 and utts[0].end_reason == "flush"


def test_segment_stream_yields_decodable_wavs(speech):
    rng = np.random.default_rng(5)
    stream = np.concatenate([silence(0.5, rng), speech[0], silence(1.0, rng)])
    clips = list(segment_stream([stream[:7000], stream[7000:]], Segmenter(SegmenterConfig())))
    assert len(clips) == 1
    samples, info = decode_audio(clips[0])
    assert info.source_rate == SAMPLE_RATE and samples.size > 0.5 * len(speech[0])


def test_bad_configs_name_the_field():
    with pytest.raises(ValueError, match="frame_ms"):
        SegmenterConfig(frame_ms=25)
    with pytest.raises(ValueError, match="aggressiveness"):
        SegmenterConfig(aggressiveness=5)
    with pytest.raises(ValueError, match="max_utterance_s"):
        SegmenterConfig(min_utterance_s=2.0, max_utterance_s=1.0)

"""VoiceRag on real espeak-ng clips of held-out voices: the enrolled speaker and only their
knowledge, "unknown" and no knowledge for a stranger, every bad clip a named error, and a
second process's enrollment seen without a restart."""

import numpy as np
import pytest
from vlas_speech.frontend import clip_id, decode_audio, encode_wav
from vlas_speech.voices import ENROLLMENT_SENTENCES, Voice, synthesize
from voice_rag.knowledge import Knowledge, Ownership, Preference
from voice_rag.scoring import ScoringModel
from voice_rag.service import UNKNOWN, ClipError, VoiceRag
from voice_rag.store import ProfileStore
from voice_rag.voiceprint import Voiceprinter

ALICE = Voice.from_key("en-us+f2:p65:s160")
BOB = Voice.from_key("en-029+boris:p35:s140")
STRANGER = Voice.from_key("en-gb-scotland+m4:p45:s180")
N_ENROLL = 8
# The shipped threshold is calibrated for 1% false accepts and rejects a share of genuine
# clips (about one in five, bench/bench_voice_id.py); these tests check the plumbing at a
# lower one, and the stranger stays unknown at both.
THRESHOLD = -0.3


@pytest.fixture(scope="module")
def parts():
    return ScoringModel.load().with_threshold(THRESHOLD), Voiceprinter(threads=1)


def enroll_clips(voice, n=N_ENROLL):
    return [synthesize(t, voice) for t in ENROLLMENT_SENTENCES[:n]]


@pytest.fixture(scope="module")
def rag(parts, tmp_path_factory):
    model, printer = parts
    rag = VoiceRag(ProfileStore(tmp_path_factory.mktemp("rag") / "p.db"), model, printer)
    assert rag.enroll("alice", enroll_clips(ALICE)) == N_ENROLL
    assert rag.enroll("bob", enroll_clips(BOB)) == N_ENROLL
    rag.store.add_knowledge("alice", Ownership("blue cup"))
    rag.store.add_knowledge("bob", Preference("place", "left"))
    return rag


@pytest.mark.parametrize(
    "voice,speaker,knowledge",
    [
        (ALICE, "alice", "my cup is the blue cup."),
        (BOB, "bob", "i like things put on the left."),
        (STRANGER, UNKNOWN, ""),
    ],
)
def test_context_names_the_speaker_and_only_their_knowledge(rag, voice, speaker, knowledge):
    for text in ("please pick up my cup", "push the red block to the left"):
        data = synthesize(text, voice)
        ctx = rag.context(data)
        assert ctx["clip_id"] == clip_id(data)
        assert (ctx["speaker"], ctx["knowledge"]) == (speaker, knowledge), ctx
        assert (ctx["score"] >= ctx["threshold"]) == (speaker != UNKNOWN)
        assert 0 < ctx["latency_s"] < 5 and ctx["candidates"]


def test_the_shipped_threshold_keeps_the_stranger_out(rag):
    shipped = ScoringModel.load()
    assert shipped.threshold > THRESHOLD
    feats, _, _ = rag.clip_features(synthesize("please pick up my cup", STRANGER))
    rag.refresh()
    assert not shipped.identify(feats, rag.centroids).accepted


def test_other_rates_stereo_and_clipping_are_converted(rag):
    samples, _ = decode_audio(synthesize("lift my block", ALICE))
    from scipy.signal import resample_poly

    stereo = np.stack([resample_poly(samples, 11, 4)] * 2, axis=1)  # 44 kHz, 2 channels
    ctx = rag.context(encode_wav(stereo, 44000))
    assert ctx["speaker"] == "alice"
    loud = rag.context(encode_wav(np.clip(samples * 6, -1, 1)))
    assert loud["clipped_fraction"] > 0.01  # reported, the node warns on /vlas/status


@pytest.mark.parametrize(
    "data,reason,match",
    [
        (b"", "bad_audio", "empty"),
        (b"RIFF\x00\x00 this is not audio" * 20, "bad_audio", "not a decodable"),
        (encode_wav(np.zeros(16000)), "bad_audio", "silent"),
        (encode_wav(np.full(31 * 8000, 0.1), 8000), "bad_audio", "longer than 30"),
        (encode_wav(np.full(1000, 0.1), 2000), "bad_audio", "sample rate"),
        (encode_wav(0.5 * np.sin(np.arange(4000) / 3.0)), "no_speech", "speech"),
    ],
)
def test_bad_clips_are_named_errors(rag, data, reason, match):
    with pytest.raises(ClipError, match=match) as err:
        rag.context(data)
    assert err.value.reason == reason and err.value.clip_id == clip_id(data)


def test_a_bad_clip_mid_enrollment_keeps_the_clips_before_it(parts, tmp_path):
    model, printer = parts
    rag = VoiceRag(ProfileStore(tmp_path / "p.db"), model, printer)
    clips = enroll_clips(BOB, 2)
    with pytest.raises(ClipError):
        rag.enroll("bob", [*clips, b"junk"])
    assert len(rag.store.features("bob")) == 2
    assert rag.enroll("bob", clips) == 2  # the same clips again: no duplicates


def test_enrollment_by_another_connection_is_seen_without_restart(parts, tmp_path):
    model, printer = parts
    reader = VoiceRag(ProfileStore(tmp_path / "p.db"), model, printer)
    probe = synthesize("grab the pink cup", ALICE)
    assert reader.context(probe)["speaker"] == UNKNOWN
    writer = VoiceRag(ProfileStore(tmp_path / "p.db"), model, printer)
    writer.enroll("alice", enroll_clips(ALICE))
    writer.store.add_knowledge("alice", Ownership("pink cup"))
    ctx = reader.context(probe)
    assert (ctx["speaker"], ctx["knowledge"]) == ("alice", "my cup is the pink cup.")
    writer.store.delete_speaker("alice")
    assert reader.context(probe)["speaker"] == UNKNOWN


def test_telling_knowledge_adds_or_replaces_it_whole(parts, tmp_path):
    model, printer = parts
    rag = VoiceRag(ProfileStore(tmp_path / "p.db"), model, printer)
    rag.enroll("carol", enroll_clips(ALICE, 2))
    first = Knowledge(ownership=[Ownership("red block")])
    assert rag.tell("carol", first) == "my block is the red block."
    both = rag.tell("carol", Knowledge(preferences=[Preference("place", "left")]))
    assert both == "my block is the red block. i like things put on the left."
    assert rag.tell("carol", first, replace=True) == "my block is the red block."
    with pytest.raises(ValueError):  # a bad item rolls the whole replace back
        rag.tell("carol", Knowledge(notes=["fine", ""]), replace=True)
    assert rag.knowledge_text("carol") == "my block is the red block."


def test_a_store_made_by_another_scoring_model_is_rebuilt_from_its_clips(parts, tmp_path):
    """A profile file from an earlier release keeps bare centroids under another model
    version: opening it rebuilds every speaker model (centroid and offset) from the clips."""
    model, printer = parts
    clips = enroll_clips(ALICE)
    with ProfileStore(tmp_path / "p.db") as old:
        for data in clips:
            feats = printer.features(decode_audio(data)[0])[None]
            old.add_features("alice", feats, lambda f: f.mean(axis=0)[:32], "voice-scoring-2:old")
    rag = VoiceRag(ProfileStore(tmp_path / "p.db"), model, printer)
    speaker = rag.centroids["alice"]
    np.testing.assert_allclose(speaker, model.speaker_model(rag.store.features("alice")))
    assert speaker.shape == (model.config.out_dim + 1,) and 0.5 < speaker[-1] < 1
    assert rag.context(synthesize("please pick up my cup", ALICE))["speaker"] == "alice"

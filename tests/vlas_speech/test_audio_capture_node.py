"""audio_capture as a process: a directory of clips and a VAD-cut file arrive on /speech_cmd
as whole audio files, reported on /vlas/status, and the node exits when its source is done."""

import numpy as np
import pytest
from vlas_common.qos import SPEECH_QOS, STATUS_QOS
from vlas_common.status import decode_event
from vlas_speech.frontend import SAMPLE_RATE, clip_id, decode_audio, encode_wav
from vlas_speech.voices import Voice, synthesize

from vlas_common import topics

pytestmark = pytest.mark.ros
VOICE = Voice("en-us", "m3", 50, 160)


def test_dir_and_segmented_file_sources(tmp_path, ros_graph, ros_client):
    clips = [synthesize(t, VOICE) for t in ("pick up my cup", "push the red block")]
    for i, c in enumerate(clips):
        (tmp_path / f"{i}.wav").write_bytes(c)
    gap = np.zeros(SAMPLE_RATE, np.float32)
    speech = [decode_audio(c)[0] for c in clips]
    (tmp_path / "both.flac.src").write_bytes(
        encode_wav(np.concatenate([gap, speech[0], gap, speech[1], gap]))
    )
    got = ros_client.collect(topics.SPEECH_CMD, SPEECH_QOS)
    status = ros_client.collect(topics.STATUS, STATUS_QOS)
    d = ros_graph.start("vlas_speech", "audio_capture",
                        params={"source": "dir", "path": str(tmp_path), "interval_s": 0.1})  # fmt: skip
    ros_client.wait_for(lambda: len(got) >= 2, 30.0, "2 clips from the dir source")
    assert [bytes(m.data) for m in got] == clips
    ros_client.wait_for(lambda: not d.alive(), 15.0, "audio_capture to exit after the dir")
    events = [decode_event(m.data) for m in status]
    assert [e["clip_id"] for e in events if e["event"] == "utterance"] == list(map(clip_id, clips))
    assert any(e["event"] == "source_done" for e in events)

    f = ros_graph.start("vlas_speech", "audio_capture", params={
        "source": "file", "path": str(tmp_path / "both.flac.src"), "segment": True,
        "interval_s": 0.1})  # fmt: skip
    ros_client.wait_for(lambda: len(got) >= 4, 30.0, "2 VAD utterances from the file source")
    for m, ref in zip(got[2:], speech, strict=True):
        samples, info = decode_audio(bytes(m.data))
        assert info.source_rate == SAMPLE_RATE and abs(len(samples) - len(ref)) < 0.6 * SAMPLE_RATE
    ros_client.wait_for(lambda: not f.alive(), 15.0, "audio_capture to exit after the file")
    assert f.proc.returncode == 0

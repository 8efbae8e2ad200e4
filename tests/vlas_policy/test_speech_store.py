"""The Whisper-state store survives a kill: what was flushed stays, an unreadable file is set
aside and the store starts anew instead of failing every later stage."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
from vlas_policy.train.batches import SpeechStore

KILL_AT = 150  # the fake encoder's call that kills its own process


def test_a_fill_killed_midway_keeps_the_clips_flushed_before(tmp_path):
    path = tmp_path / "states.h5"
    child = textwrap.dedent(f"""
        import os, signal, sys
        import numpy as np
        from vlas_speech.frontend import encode_wav
        from vlas_policy.train.batches import SpeechStore

        class Encoder:  # stands in for Whisper: a clip's states, then a kill mid-fill
            calls = 0
            def encode(self, samples):
                Encoder.calls += 1
                if Encoder.calls == {KILL_AT}:
                    os.kill(os.getpid(), signal.SIGKILL)
                return np.full((3, 8), Encoder.calls, np.float32)

        rng = np.random.default_rng(0)
        wavs = [encode_wav(rng.uniform(-0.5, 0.5, 1600).astype(np.float32)) for _ in range(300)]
        SpeechStore({str(path)!r}, "fake").fill(wavs, Encoder(), progress=False)
    """)  # fmt: skip
    r = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True)
    assert r.returncode == -9, r.stderr
    store = SpeechStore(path, "fake")
    flushed = (KILL_AT - 1) // SpeechStore.FLUSH_EVERY * SpeechStore.FLUSH_EVERY
    assert flushed <= len(store) < KILL_AT
    values = sorted(float(store.get(c)[0, 0]) for c in store._mem)
    assert values[:flushed] == list(range(1, flushed + 1))  # the first clips, intact


def test_an_unreadable_store_is_set_aside_and_started_anew(tmp_path, capsys):
    path = tmp_path / "states.h5"
    path.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(64))  # a header and nothing readable after it
    store = SpeechStore(path, "fake")
    assert len(store) == 0 and not path.exists()
    assert (tmp_path / "states.h5.unreadable").read_bytes().startswith(b"\x89HDF")
    assert "unreadable" in capsys.readouterr().err

    class Encoder:
        def encode(self, samples):
            return np.zeros((2, 4), np.float32)

    from vlas_speech.frontend import encode_wav

    wav = encode_wav(np.random.default_rng(0).uniform(-0.5, 0.5, 1600).astype(np.float32))
    assert store.fill([wav], Encoder(), progress=False) == 1
    assert len(SpeechStore(path, "fake")) == 1

"""The joined Whisper-base weights: processes that start together all get a whole copy."""

import hashlib
import os
import subprocess
import sys
import time

import pytest
from vlas_policy.model import speech_encoder
from vlas_policy.model.speech_encoder import WHISPER_BASE_SHA256

JOIN = """
import sys, time
from pathlib import Path
from vlas_policy.model.speech_encoder import whisper_base_dir
ready, go = Path(sys.argv[1]), Path(sys.argv[2])
ready.touch()
while not go.exists():  # start together
    time.sleep(0.001)
print(whisper_base_dir())
"""


def test_processes_joining_the_weights_at_once_all_succeed(tmp_path):
    cache, go = tmp_path / "cache", tmp_path / "go"
    env = {**os.environ, "VLAS_CACHE": str(cache)}
    ready = [tmp_path / f"ready{i}" for i in range(3)]
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", JOIN, str(r), str(go)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for r in ready
    ]
    deadline = time.monotonic() + 60
    while not all(r.exists() for r in ready) and time.monotonic() < deadline:
        time.sleep(0.01)
    go.touch()
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], [err[-400:] for _, err in outs]
    out = cache / "whisper-base-ct2"
    assert {o.strip() for o, _ in outs} == {str(out)}
    assert hashlib.sha256((out / "model.bin").read_bytes()).hexdigest() == WHISPER_BASE_SHA256
    names = sorted(p.name for p in out.iterdir())
    assert names == [".sha256-ok", "config.json", "model.bin", "tokenizer.json", "vocabulary.txt"]


def test_weights_of_another_digest_leave_no_file_behind(tmp_path, monkeypatch):
    monkeypatch.setenv("VLAS_CACHE", str(tmp_path))
    monkeypatch.setattr(speech_encoder, "WHISPER_BASE_SHA256", "0" * 64)
    with pytest.raises(RuntimeError, match="reinstall"):
        speech_encoder.whisper_base_dir()
    assert list((tmp_path / "whisper-base-ct2").iterdir()) == []

"""The joined Whisper-base weights: processes that start together all get a whole copy."""

import hashlib
import os
import subprocess
import sys
import time

from vlas_policy.model.speech_encoder import WHISPER_BASE_SHA256

JOIN = """
import os, sys, time
from pathlib import Path
go = Path(sys.argv[1])
while not go.exists():  # start together
    time.sleep(0.001)
from vlas_policy.model.speech_encoder import whisper_base_dir
print(whisper_base_dir())
"""


def test_processes_joining_the_weights_at_once_all_succeed(tmp_path):
    cache, go = tmp_path / "cache", tmp_path / "go"
    env = {**os.environ, "VLAS_CACHE": str(cache)}
    procs = [
        subprocess.Popen([sys.executable, "-c", JOIN, str(go)], env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)  # fmt: skip
        for _ in range(3)
    ]
    time.sleep(3.0)  # every process imported and waiting
    go.touch()
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], [err[-400:] for _, err in outs]
    out = cache / "whisper-base-ct2"
    assert {o.strip() for o, _ in outs} == {str(out)}
    assert hashlib.sha256((out / "model.bin").read_bytes()).hexdigest() == WHISPER_BASE_SHA256
    names = sorted(p.name for p in out.iterdir())
    assert names == [".sha256-ok", "config.json", "model.bin", "tokenizer.json", "vocabulary.txt"]

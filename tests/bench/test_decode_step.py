"""The forward count bench/bench_decode_step.py estimates from the demos is the decoder's own."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def test_forward_count_goes_from_six_for_a_repeated_chunk_to_one_per_token():
    spec = importlib.util.spec_from_file_location("step", ROOT / "bench" / "bench_decode_step.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    chunk = np.arange(35) % 7
    assert bench.forwards(chunk, chunk.copy(), 7) == 6  # 1 + 7 guesses and a pick, x4, + 2 guesses
    assert bench.forwards(chunk, chunk + 1, 7) == 36  # every guess wrong: one token per forward
    wrong_once = chunk.copy()
    wrong_once[1] += 1  # the first guess fails: the pick replaces it, guessing resumes
    assert bench.forwards(chunk, wrong_once, 7) == 7
    wrong_once[1], wrong_once[8] = chunk[1], chunk[8] + 1  # 8 is a pick, never a guess
    assert bench.forwards(chunk, wrong_once, 7) == 6

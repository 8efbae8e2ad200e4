"""CALVIN-style chains on the sim: fixed by their index, stopped at the first failure."""

from __future__ import annotations

import pytest
from sim_bridge.cell import SimCell
from vlas_policy.chains import CHAIN_LENGTH, ChainResult, run_chain, summarize_chains
from vlas_policy.model.checkpoint import tiny_checkpoint
from vlas_policy.policy import VLASPolicy


def test_summary_counts_subtasks_in_a_row():
    done = [0, 1, 5, 2]
    s = summarize_chains([ChainResult(i, "text", "v", completed=c) for i, c in enumerate(done)])
    assert s["n"] == 4
    assert s["success_in_a_row"] == [0.75, 0.5, 0.25, 0.25, 0.25]
    assert s["len"] == pytest.approx(2.0)


def test_an_untrained_policy_runs_a_chain_and_fails_it(tmp_path, monkeypatch):
    import vlas_policy.chains as chains

    monkeypatch.setattr(chains, "SUBTASK_STEPS", 10)
    policy = VLASPolicy.from_checkpoint(tiny_checkpoint(tmp_path / "tiny", robot="ur5", seed=0))
    cell = SimCell("ur5", camera_size=(64, 64))
    try:
        a = run_chain(cell, policy, index=3, modality="text")
        b = run_chain(cell, policy, index=3, modality="text")
    finally:
        cell.close()
    assert a.completed == 0 and len(a.instructions) == 1  # stopped at the first failure
    assert a.instructions == b.instructions and a.voice == b.voice  # fixed by the index
    assert 0 < len(a.chunk_ms) <= 10 and CHAIN_LENGTH == 5

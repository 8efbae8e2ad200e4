"""The stall check: an arm that stood still for chunks in a row is stalled; one that moves,
turns its wrist, closes its jaws or has not been watched long enough is not. A stalled
policy's chunk is drawn, not greedy, and the same draws repeat for the same instruction."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from vlas_policy.model.checkpoint import tiny_checkpoint
from vlas_policy.policy import Observation, VLASPolicy
from vlas_policy.stall_check import STILL_CHUNKS, STILL_JAWS_M, STILL_M, STILL_RAD, StallCheck

OPENING = 0.08  # m
CHECKPOINTS = Path(__file__).resolve().parents[2] / "src" / "vlas_policy" / "checkpoints"


def run(tcps, yaws=None, openings=None) -> list[bool]:
    """Each reading: the jaws' opening, then the TCP's x, y, z, roll, pitch, yaw."""
    check = StallCheck(grip_at=0, tcp_at=1, yaw_at=6)
    yaws = yaws or [0.0] * len(tcps)
    openings = openings or [OPENING] * len(tcps)
    return [check(np.array([o, *tcp, 0.0, 0.0, y])) for tcp, y, o in zip(tcps, yaws, openings,
                                                                          strict=True)]  # fmt: skip


def test_a_tcp_still_for_the_chunks_in_a_row_is_stalled():
    still = [(0.4, 0.1, 0.2)] * (STILL_CHUNKS + 2)
    assert run(still) == [False] * STILL_CHUNKS + [True, True]


def test_a_moving_tcp_or_a_still_one_that_moved_within_the_window_is_not():
    step = 2 * STILL_M
    moving = [(0.4 + k * step, 0.1, 0.2) for k in range(5)]
    assert run(moving) == [False] * 5
    creeping = [(0.4, 0.1, 0.2 + k * 0.6 * STILL_M) for k in range(5)]  # each step small,
    assert not any(run(creeping))  # the window's first reading farther than STILL_M


def test_a_wrist_turning_or_jaws_closing_over_a_still_tcp_is_not_stalled():
    n = STILL_CHUNKS + 3
    still = [(0.4, 0.1, 0.02)] * n
    assert not any(run(still, yaws=[k * 2 * STILL_RAD for k in range(n)]))  # a rotate's turn
    assert not any(run(still, openings=[OPENING - k * 2 * STILL_JAWS_M for k in range(n)]))
    assert run(still, yaws=[3.13, -3.13, 3.13, -3.13, 3.13])[-1]  # +-pi is one yaw


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    ck = tiny_checkpoint(tmp_path_factory.mktemp("tiny") / "tiny", robot="ur5", seed=0)
    return VLASPolicy.from_checkpoint(ck)


def chunks(policy, n: int) -> list[np.ndarray]:
    joints = policy.model.cfg.proprio_joints
    img = np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)
    q = np.zeros(len(joints) + 6, dtype=np.float32)
    q[len(joints) : len(joints) + 3] = (0.4, 0.1, 0.2)  # the arm never moves
    policy.set_instruction(text="lift the red block")
    return [policy.predict_chunk(Observation(img, img, q)).tokens for _ in range(n)]


def test_a_stalled_policy_draws_its_chunk_and_the_same_draws_repeat(policy):
    before = policy.model.set_stall_temperature(5.0)
    try:
        assert before == 0.0
        first = chunks(policy, STILL_CHUNKS + 1)
        assert policy.stalled_chunks == 1  # the chunk after STILL_CHUNKS still ones
        assert (first[-1] != first[0]).any()  # a greedy chunk of the same observation repeats
        again = chunks(policy, STILL_CHUNKS + 1)
        assert all((a == b).all() for a, b in zip(first, again, strict=True))
    finally:
        policy.model.set_stall_temperature(before)
    greedy = chunks(policy, STILL_CHUNKS + 1)
    assert policy.stalled_chunks == 0
    assert all((g == greedy[0]).all() for g in greedy)


@pytest.mark.parametrize("name", ["default", "vla"])
def test_the_shipped_checkpoints_draw_their_stalled_chunks(name):
    config = json.loads((CHECKPOINTS / name / "config.json").read_text())
    assert config["stall_temperature"] > 0
